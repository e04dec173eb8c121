"""The main job: list the suite, then run a policy through one distribution's train and test tasks.

``python -m sb3_tad.demo`` prints every registered id, then, on ``--env-id``, evaluates a random
policy task by task on both splits and prints a per-task table.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import tad_envs


def random_policy_table(env_id: str, n_episodes: int, seed: int) -> list[tuple[str, int, str, float, float]]:
    """Mean and std of a uniform random policy's return on every task of both splits."""
    rows = []
    for split in tad_envs.SPLITS:
        env = gym.make(env_id, split=split)
        env.action_space.seed(seed)
        dist = env.unwrapped.task_distribution
        for k, task in enumerate(dist.tasks(split)):
            returns = []
            for ep in range(n_episodes):
                env.reset(seed=seed + ep, options={"task_id": k})
                done, total = False, 0.0
                while not done:
                    _, r, terminated, truncated, _ = env.step(env.action_space.sample())
                    total += r
                    done = terminated or truncated
                returns.append(total)
            rows.append((split, k, task.name, float(np.mean(returns)), float(np.std(returns))))
        env.close()
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env-id", default="TadCheetahSpeed-v0")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per task")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from tad_envs.__main__ import main as list_suite

    list_suite([])
    print(f"\nrandom policy on {args.env_id}, {args.episodes} episode(s) per task")
    print(f"{'split':<6} {'id':>3}  {'task':<28} {'return':>10} {'std':>8}")
    for split, k, name, mean, std in random_policy_table(args.env_id, args.episodes, args.seed):
        print(f"{split:<6} {k:>3}  {name:<28} {mean:>10.1f} {std:>8.1f}")


if __name__ == "__main__":
    main()
