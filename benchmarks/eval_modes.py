"""Deterministic against sampled acting: the zero-shot return of saved models both ways, per task.

The ladder and the grids evaluate deterministically (the actor's mode, the posterior's mean), as the authors' code
does. Where random actions already earn reward (the ladder's R1), a sampled policy can score well before its mode
does; this tells the two apart for a checkpoint::

    python -m benchmarks.eval_modes RUN/jobs/tad_s1/ckpt_10000/model.zip --env TadCheetahSpeed-v0 \\
        --task '{"a": 0.5, "b": 0.2}' --episodes 3

One JSON line per model (``--out`` appends them to a file too).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch as th

import tad_envs  # noqa: F401  (registers the ids)
from sb3_tad.experiments.evaluation import evaluate_task_distribution
from sb3_tad.experiments.zoo import ALGORITHMS, algorithm_class


def eval_modes(path: str, algo: str, env_id: str, task: dict[str, Any] | None, episodes: int, seed: int) -> dict[str, Any]:
    """Per-task mean zero-shot returns of one saved model on the train split, deterministic and sampled."""
    model = algorithm_class(algo).load(path, device="cpu")
    row: dict[str, Any] = {"model": path, "env": env_id, "task": task, "episodes": episodes, "seed": seed}
    for name, deterministic in (("deterministic", True), ("sampled", False)):
        result = evaluate_task_distribution(
            model, env_id, split="train", n_episodes=episodes, deterministic=deterministic, seed=seed,
            env_kwargs={"task": task} if task else None,
        )  # fmt: skip
        row[name] = round(result.mean, 1)
        row[f"{name}_tasks"] = [round(t.mean, 1) for t in result.tasks]
    return row


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", help="saved model .zip files")
    parser.add_argument("--algo", default="tad", choices=sorted(ALGORITHMS))
    parser.add_argument("--env", required=True, help="env id the models trained on")
    parser.add_argument("--task", default=None, help="JSON task parameters to pin (the ladder rung's task)")
    parser.add_argument("--episodes", type=int, default=3, help="trials per task and mode")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--out", default=None, help="JSON-lines file to append to")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    task = json.loads(args.task) if args.task else None
    rows = []
    for path in args.models:
        row = eval_modes(path, args.algo, args.env, task, args.episodes, args.seed)
        print(json.dumps(row), flush=True)
        rows.append(row)
        if args.out:
            with Path(args.out).open("a") as f:
                f.write(json.dumps(row) + "\n")
    return rows


if __name__ == "__main__":
    main()
