"""The statistics and results of a TDR estimate (:mod:`sb3_tad.tdr.estimate`): TDR from Q-values, bootstrap
confidence intervals, :class:`TDREstimate` (per-state TDR, its normalisations and a JSON-ready summary) and the
histogram plot."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np


# ----------------------------------------------------------------------------- statistics
def tdr_from_q_values(q: np.ndarray, probs: Optional[np.ndarray] = None) -> np.ndarray:
    """Per-state TDR from Q-values on a shared action set.

    :param q: ``Q_M(s_n, a_{n,k})``, shape ``(M, N, K)``: tasks, states, candidate actions
    :param probs: task probabilities ``(M,)``, uniform by default
    :return: ``sum_M p_M max_k q[M, n, k] - max_k sum_M p_M q[M, n, k]``, shape ``(N,)``, ``>= 0``
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 3 or 0 in q.shape:
        raise ValueError(f"q must have shape (n_tasks, n_states, n_actions) with no empty axis, got {q.shape}")
    n_tasks = q.shape[0]
    p = np.full(n_tasks, 1.0 / n_tasks) if probs is None else np.asarray(probs, dtype=np.float64)
    if p.shape != (n_tasks,) or np.any(p < 0) or abs(p.sum() - 1.0) > 1e-8:
        raise ValueError(f"probs must be {n_tasks} non-negative numbers summing to 1, got {p}")
    mean_of_max = np.einsum("m,mn->n", p, q.max(axis=2))
    max_of_mean = np.einsum("m,mnk->nk", p, q).max(axis=1)
    return np.maximum(mean_of_max - max_of_mean, 0.0)


def bootstrap_mean_ci(
    x: np.ndarray,
    denominator: Optional[np.ndarray] = None,
    n_boot: int = 2000,
    confidence: float = 0.95,
    rng: Optional[np.random.Generator] = None,
) -> tuple[float, float, float]:
    """Percentile bootstrap CI of ``mean(x)`` (or of ``mean(x) / mean(denominator)``, paired).

    :param x: samples, shape ``(N,)``
    :param denominator: optional paired samples ``(N,)`` for a ratio of means
    :param n_boot: bootstrap resamples
    :param confidence: CI level in ``(0, 1)``
    :param rng: random generator (a fixed default keeps results reproducible)
    :return: ``(estimate, low, high)``
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"x must be a non-empty 1-D array, got shape {x.shape}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    rng = np.random.default_rng(0) if rng is None else rng
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    if denominator is None:
        point, boots = x.mean(), x[idx].mean(axis=1)
    else:
        den = np.asarray(denominator, dtype=np.float64)
        if den.shape != x.shape:
            raise ValueError(f"denominator must have the shape of x {x.shape}, got {den.shape}")
        point, boots = x.mean() / den.mean(), x[idx].mean(axis=1) / den[idx].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(boots, [alpha, 1.0 - alpha])
    return float(point), float(low), float(high)


# ---------------------------------------------------------------------------- results
@dataclass
class TDREstimate:
    """Per-state estimated TDR of one task distribution and its summary statistics.

    :param env_id: the distribution's id (or a label)
    :param tdr: per-state TDR ``(N,)`` in return units
    :param max_q: ``max_k Q_M(s_n, a_k)`` per task and state ``(M, N)``
    :param state_task: the task whose rollout each state came from ``(N,)``
    :param task_returns: mean episode return of each task's trained actor in its own task
    :param action_spread: ``A(s) = E_M[max_a Q_M - mean_{a~U} Q_M]`` per state ``(N,)`` (optional)
    :param config: the estimator's settings
    """

    env_id: str
    tdr: np.ndarray
    max_q: np.ndarray
    state_task: np.ndarray
    task_returns: list[float]
    action_spread: Optional[np.ndarray] = None
    config: dict[str, Any] = field(default_factory=dict)
    confidence: float = 0.95

    def __post_init__(self) -> None:
        n = self.tdr.shape[0]
        if self.tdr.ndim != 1 or self.max_q.ndim != 2 or self.max_q.shape[1] != n or self.state_task.shape != (n,):
            raise ValueError(
                f"inconsistent shapes: tdr {self.tdr.shape}, max_q {self.max_q.shape}, state_task {self.state_task.shape}"
            )
        abs_max = np.abs(self.max_q).mean(axis=0)  # (N,): mean over tasks of |max_a Q_M(s, a)|
        self.mean, self.ci_low, self.ci_high = bootstrap_mean_ci(self.tdr, confidence=self.confidence)
        self.normaliser = float(abs_max.mean())
        if self.normaliser > 0:
            self.normalised_mean, self.normalised_ci_low, self.normalised_ci_high = bootstrap_mean_ci(
                self.tdr, denominator=abs_max, confidence=self.confidence
            )
        else:
            self.normalised_mean = self.normalised_ci_low = self.normalised_ci_high = float("nan")
        self.relative_mean = self.relative_ci_low = self.relative_ci_high = float("nan")
        if self.action_spread is not None:
            if self.action_spread.shape != (n,):
                raise ValueError(f"action_spread must have shape ({n},), got {self.action_spread.shape}")
            if self.action_spread.mean() > 0:
                self.relative_mean, self.relative_ci_low, self.relative_ci_high = bootstrap_mean_ci(
                    self.tdr, denominator=self.action_spread, confidence=self.confidence
                )

    @property
    def n_tasks(self) -> int:
        return self.max_q.shape[0]

    def summary(self) -> dict[str, Any]:
        """Scalars only (for the table)."""
        return {
            "env_id": self.env_id,
            "n_tasks": self.n_tasks,
            "n_states": int(self.tdr.shape[0]),
            "mean": float(self.mean),
            "std": float(self.tdr.std(ddof=1)) if self.tdr.size > 1 else 0.0,
            "median": float(np.median(self.tdr)),
            "ci_low": self.ci_low,
            "ci_high": self.ci_high,
            "confidence": self.confidence,
            "normaliser_mean_abs_max_q": self.normaliser,
            "normalised_mean": self.normalised_mean,
            "normalised_ci_low": self.normalised_ci_low,
            "normalised_ci_high": self.normalised_ci_high,
            "action_spread_mean": float(self.action_spread.mean()) if self.action_spread is not None else float("nan"),
            "relative_mean": self.relative_mean,
            "relative_ci_low": self.relative_ci_low,
            "relative_ci_high": self.relative_ci_high,
            "mean_max_q_per_task": [float(v) for v in self.max_q.mean(axis=1)],
            "task_returns": [float(v) for v in self.task_returns],
        }

    def to_dict(self) -> dict[str, Any]:
        """Summary plus per-state values and the config (for JSON)."""
        hist, edges = np.histogram(self.tdr, bins=20)
        return {
            **self.summary(),
            "config": self.config,
            "histogram": {"counts": hist.tolist(), "edges": edges.tolist()},
            "tdr_per_state": self.tdr.tolist(),
            "state_task": self.state_task.tolist(),
        }


def plot_tdr_histograms(results: Sequence[TDREstimate], path: str, scale: str = "relative") -> None:
    """One histogram of per-state TDR per distribution, with the mean and its CI marked.

    :param results: estimates to plot
    :param path: image file to write
    :param scale: ``"relative"`` (``TDR(s) / mean A``, falls back to normalised without an action
        spread), ``"normalised"`` (``TDR(s) / mean |max Q|``) or ``"raw"`` (return units); the
        marked mean is then the table's ratio of means
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if scale not in ("relative", "normalised", "raw"):
        raise ValueError(f"scale must be 'relative', 'normalised' or 'raw', got {scale!r}")
    if not results:
        raise ValueError("nothing to plot")
    fig, axes = plt.subplots(1, len(results), figsize=(4 * len(results), 3.2), squeeze=False)
    for ax, r in zip(axes[0], results):
        kind = scale
        if kind == "relative" and not np.isfinite(r.relative_mean):
            kind = "normalised"
        if kind == "normalised" and not r.normaliser > 0:
            kind = "raw"
        if kind == "relative":
            assert r.action_spread is not None
            div, stats, label = r.action_spread.mean(), (r.relative_mean, r.relative_ci_low, r.relative_ci_high), "TDR / mean A"
        elif kind == "normalised":
            div, stats = r.normaliser, (r.normalised_mean, r.normalised_ci_low, r.normalised_ci_high)
            label = "TDR / mean |max Q|"
        else:
            div, stats, label = 1.0, (r.mean, r.ci_low, r.ci_high), "TDR (return units)"
        mean, lo, hi = stats
        ax.hist(r.tdr / div, bins=30, color="tab:blue", alpha=0.8)
        ax.axvline(mean, color="k", label=f"mean {mean:.3g}")
        ax.axvspan(lo, hi, color="k", alpha=0.15, label=f"{int(r.confidence * 100)}% CI")
        ax.set_title(r.env_id, fontsize=9)
        ax.set_xlabel(label)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("states")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
