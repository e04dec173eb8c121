"""How much reward does a uniformly random policy see on each task of a distribution?

Model-based and off-policy learners start from random-action data (``learning_starts``); a task whose reward is
exactly zero under random actions teaches nothing until the policy happens to find the rewarded region. This
prints, per task of both splits, the share of agent steps with a non-zero reward, the random policy's return, and
the spread of the body speed (``physics.speed()`` on DMC locomotion ids), and writes the table as Markdown.

Usage::

    python -m benchmarks.random_policy_rewards --env TadCheetahSpeed-v0 --episodes 6 \\
        --out benchmarks/results/random_policy_rewards_TadCheetahSpeed-v0.md
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np

import tad_envs  # noqa: F401  (registers the ids)
from tad_envs.core import SPLITS


def random_policy_rewards(env_id: str, episodes: int = 6, seed: int = 0) -> list[dict[str, object]]:
    """One row per task of both splits: rewarded share of steps, mean return, |speed| quantiles (if available).

    :param env_id: a tad_envs id
    :param episodes: random-action episodes per task
    :param seed: seed of the actions and of the resets
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    rows = []
    for split in SPLITS:
        env = gym.make(env_id, split=split)
        dist = env.unwrapped.task_distribution
        for task_id, task in enumerate(dist.tasks(split)):
            rng = np.random.default_rng(seed + task_id)
            rewarded, steps, returns, speeds = 0, 0, [], []
            for episode in range(episodes):
                env.reset(seed=seed + episode, options={"task_id": task_id})
                done, ret = False, 0.0
                while not done:
                    _, reward, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, env.action_space.shape))
                    ret += float(reward)
                    rewarded += reward != 0
                    steps += 1
                    done = terminated or truncated
                    physics = getattr(env.unwrapped, "physics", None)
                    if physics is not None and hasattr(physics, "speed"):
                        speeds.append(abs(float(physics.speed())))
                returns.append(ret)
            rows.append({
                "split": split,
                "task": task.name,
                "rewarded_share": rewarded / steps,
                "return": float(np.mean(returns)),
                "speed_p50": float(np.median(speeds)) if speeds else None,
                "speed_p99": float(np.quantile(speeds, 0.99)) if speeds else None,
            })
        env.close()
    return rows


def markdown(rows: Sequence[dict[str, object]]) -> str:
    lines = ["| split | task | steps with reward != 0 | random return | abs speed p50 | abs speed p99 |", "|---|---|---|---|---|---|"]
    fmt = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
    for r in rows:
        lines.append(f"| {r['split']} | {r['task']} | {r['rewarded_share']:.3f} | {r['return']:.1f} | {fmt(r['speed_p50'])} | {fmt(r['speed_p99'])} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="TadCheetahSpeed-v0")
    parser.add_argument("--episodes", type=int, default=6, help="random-action episodes per task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="also write the Markdown table here")
    args = parser.parse_args(argv)
    table = markdown(random_policy_rewards(args.env, args.episodes, args.seed))
    print(table)
    if args.out:
        header = (
            f"`python -m benchmarks.random_policy_rewards --env {args.env} --episodes {args.episodes} --seed {args.seed}`"
            f" ({time.strftime('%Y-%m-%d', time.gmtime())}): uniform random actions, {args.episodes} episodes per task.\n\n"
        )
        Path(args.out).write_text(header + table + "\n")
    return table


if __name__ == "__main__":
    main()
