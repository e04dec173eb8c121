"""``python -m tad_envs`` (or ``tad-envs``): list the registered task distributions.

Without arguments: one row per id with its observation / action shapes, split sizes and task
parameters. ``--id ID`` lists every task of one id; ``--json`` prints the same as JSON. Only
state observations are built, so no GL backend is needed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import tad_envs
from tad_envs.core import SPLITS, TaskDistribution, jsonable


def describe_space(space: spaces.Space) -> str:
    """A short description such as ``(17,) float32`` or ``{obs: (17,) float32, ...}``."""
    if isinstance(space, spaces.Box):
        return f"{space.shape} {space.dtype}"
    if isinstance(space, spaces.Discrete):
        return f"Discrete({space.n})"
    if isinstance(space, spaces.Dict):
        return "{" + ", ".join(f"{k}: {describe_space(v)}" for k, v in space.spaces.items()) + "}"
    return str(space)


def describe_params(dist: TaskDistribution) -> str:
    """The task parameters: categorical members, or each numeric name with its range.

    A distribution may override the text with a ``param_text`` attribute (e.g. a two-point set).
    """
    text = getattr(dist, "param_text", None)
    if text:
        return str(text)
    if dist.members:
        return "member in {" + ", ".join(dist.members) + "}"
    parts = []
    for name, lo, hi in zip(dist.param_names, dist.param_low, dist.param_high):
        parts.append(f"{name} in [{_num(lo)}, {_num(hi)}]")
    return ", ".join(parts)


def _num(x: float) -> str:
    return "inf" if math.isinf(x) and x > 0 else "-inf" if math.isinf(x) else f"{x:g}"



def summarize(env_id: str, with_tasks: bool = False) -> dict[str, Any]:
    """Build ``env_id`` (state observations) and collect what the table shows.

    :param env_id: a registered ``tad_envs`` id
    :param with_tasks: also list every task of both splits
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(env_id)
    try:
        dist = env.unwrapped.task_distribution
        row: dict[str, Any] = {
            "id": env_id,
            "observation": describe_space(env.observation_space),
            "action": describe_space(env.action_space),
            "n_train": dist.n_train,
            "n_test": dist.n_test,
            "params": describe_params(dist),
            "task_vector_dim": dist.param_dim,
            "description": dist.description,
        }
        if with_tasks:
            row["tasks"] = {
                split: [
                    {"task_id": k, "name": task.name, "params": task.as_dict(), "vector": dist.vector(task.params)}
                    for k, task in enumerate(dist.tasks(split))
                ]
                for split in SPLITS
            }
    finally:
        env.close()
    return jsonable(row)


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[str], max_width: int = 80) -> str:
    """Left-aligned plain-text table of ``rows`` restricted to ``columns``.

    :param max_width: longest cell; longer ones are cut with ``...`` (``--id`` / ``--json`` show all)
    """
    cells = [[_cut(str(row.get(col, "")), max_width) for col in columns] for row in rows]
    widths = [max(len(col), *(len(c[i]) for c in cells)) if cells else len(col) for i, col in enumerate(columns)]
    lines = ["  ".join(col.ljust(w) for col, w in zip(columns, widths)).rstrip()]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(cell, widths)).rstrip() for cell in cells]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tad-envs", description="List the registered tad_envs task distributions.")
    parser.add_argument("--id", dest="env_id", default=None, help="show one id with all of its tasks")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)

    if args.env_id is not None:
        if args.env_id not in tad_envs.ENV_IDS:
            parser.error(f"unknown id {args.env_id!r}; registered: {', '.join(tad_envs.ENV_IDS)}")
        info = summarize(args.env_id, with_tasks=True)
        if args.json:
            print(json.dumps(info, indent=2))
            return 0
        for key in ("id", "observation", "action", "params", "task_vector_dim", "description"):
            print(f"{key:16s} {info[key]}")
        for split in SPLITS:
            tasks = info["tasks"][split]
            print(f"\n{split} split ({len(tasks)} tasks)")
            rows = [
                {
                    "task_id": t["task_id"],
                    "name": t["name"],
                    "params": json.dumps(t["params"]),
                    "vector": _fmt_vec(t["vector"]),
                }
                for t in tasks
            ]
            print(format_table(rows, ("task_id", "name", "params", "vector")))
        return 0

    rows, failed = [], []
    for env_id in tad_envs.ENV_IDS:
        try:
            rows.append(summarize(env_id))
        except Exception as err:  # one broken id must not hide the others
            failed.append(env_id)
            rows.append({"id": env_id, "observation": f"ERROR: {type(err).__name__}: {err}"})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(format_table(rows, ("id", "observation", "action", "n_train", "n_test", "task_vector_dim", "params")))
    if failed:
        print(f"could not build: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def _cut(text: str, width: int) -> str:
    return text if len(text) <= width else text[: width - 3] + "..."


def _fmt_vec(vec: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in vec) + "]"


if __name__ == "__main__":
    sys.exit(main())
