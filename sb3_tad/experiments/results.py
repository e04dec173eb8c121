"""The results of an evaluation (:mod:`sb3_tad.experiments.evaluation`): per task, per split, and as a table.

A :class:`TaskResult` holds the returns of every trial on one task (zero-shot first, then the few-shot episodes);
a :class:`SplitResult` aggregates a split as the mean over tasks of the per-task means (each task weighs the same),
with the std over all zero-shot episodes; :func:`format_results` renders them as Markdown.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tad_envs.core import jsonable


# ----------------------------------------------------------------------------- results
@dataclass
class TaskResult:
    """Returns of one task.

    :param task_id: index of the task in its split
    :param name: the task's name
    :param params: the task's parameters
    :param returns: shape ``(n_episodes, 1 + few_shot_episodes)``: trial x episode-in-trial;
        column 0 is zero-shot
    :param lengths: episode lengths, same shape
    """

    task_id: int
    name: str
    params: dict[str, Any]
    returns: np.ndarray
    lengths: np.ndarray

    @property
    def zero_shot(self) -> np.ndarray:
        return self.returns[:, 0]

    @property
    def mean(self) -> float:
        """Mean zero-shot return."""
        return float(np.mean(self.zero_shot))

    @property
    def std(self) -> float:
        """Std of the zero-shot return over trials."""
        return float(np.std(self.zero_shot))

    @property
    def few_shot_means(self) -> list[float]:
        """Mean return of the 2nd, 3rd... episode of a trial (state carried over)."""
        return [float(np.mean(self.returns[:, j])) for j in range(1, self.returns.shape[1])]

    def __str__(self) -> str:
        """One line: the task and its zero-shot return (mean ± std over trials, ``n=1`` for one trial)."""
        return f"task {self.task_id} ({self.name}): zero-shot return {_pm(self.mean, self.std, len(self.zero_shot))}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "task_id": self.task_id,
            "name": self.name,
            "params": jsonable(self.params),
            "mean": self.mean,
            "std": self.std,
            "few_shot_means": self.few_shot_means,
            "returns": self.returns.tolist(),
            "lengths": self.lengths.tolist(),
        }


@dataclass
class SplitResult:
    """Evaluation of one model on one split.

    :param env_id: environment id (or a description of the env factory)
    :param split: ``"train"`` or ``"test"``
    :param tasks: one result per evaluated task
    :param deterministic: whether actions were deterministic
    """

    env_id: str
    split: str
    tasks: list[TaskResult] = field(default_factory=list)
    deterministic: bool = True

    @property
    def mean(self) -> float:
        """Mean over tasks of the per-task mean zero-shot return."""
        return float(np.mean([t.mean for t in self.tasks]))

    @property
    def std(self) -> float:
        """Std over all zero-shot episodes of the split."""
        return float(np.std(np.concatenate([t.zero_shot for t in self.tasks])))

    @property
    def few_shot_means(self) -> list[float]:
        """Split aggregate of each few-shot episode index (mean over tasks)."""
        if not self.tasks:
            return []
        return [float(np.mean(col)) for col in zip(*(t.few_shot_means for t in self.tasks))]

    def __str__(self) -> str:
        """The :func:`format_results` table of this split, under a line naming the env and the split."""
        kind = "deterministic" if self.deterministic else "stochastic"
        return f"{self.env_id}, {self.split} split ({kind} actions)\n{format_results([self])}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "split": self.split,
            "deterministic": self.deterministic,
            "mean": self.mean,
            "std": self.std,
            "few_shot_means": self.few_shot_means,
            "tasks": [t.to_dict() for t in self.tasks],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SplitResult:
        tasks = [
            TaskResult(
                task_id=int(t["task_id"]),
                name=str(t["name"]),
                params=dict(t["params"]),
                returns=np.asarray(t["returns"], dtype=np.float64),
                lengths=np.asarray(t["lengths"], dtype=np.int64),
            )
            for t in data["tasks"]
        ]
        return cls(env_id=data["env_id"], split=data["split"], tasks=tasks, deterministic=bool(data["deterministic"]))


# ----------------------------------------------------------------------------- tables
def _pm(mean: float, std: float, n: int | None = None) -> str:
    """``mean ± std``; ``mean (n=1)`` for a single sample, whose std of 0 says nothing about spread."""
    return f"{mean:.1f} (n=1)" if n == 1 else f"{mean:.1f} ± {std:.1f}"


def format_results(results: Sequence[SplitResult]) -> str:
    """A Markdown table: one row per task and split, then each split's aggregate (zero-shot first).

    Few-shot columns ("ep 2", "ep 3"...) appear when the evaluation ran them.
    """
    if not results:
        raise ValueError("no results to format")
    n_few = max(len(t.few_shot_means) for r in results for t in r.tasks)
    header = ["split", "task", "zero-shot (mean ± std)"] + [f"ep {j + 2} (few-shot)" for j in range(n_few)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in results:
        for t in r.tasks:
            few = [f"{v:.1f}" for v in t.few_shot_means] + [""] * (n_few - len(t.few_shot_means))
            lines.append("| " + " | ".join([r.split, f"{t.task_id}: {t.name}", _pm(t.mean, t.std, len(t.zero_shot)), *few]) + " |")
    for r in results:
        few = [f"{v:.1f}" for v in r.few_shot_means] + [""] * (n_few - len(r.few_shot_means))
        n_split = sum(len(t.zero_shot) for t in r.tasks)
        lines.append("| " + " | ".join([f"**{r.split}**", f"**all {len(r.tasks)} tasks**", f"**{_pm(r.mean, r.std, n_split)}**", *few]) + " |")
    return "\n".join(lines)


