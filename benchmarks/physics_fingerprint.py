"""A fingerprint of each env's dynamics under the installed libraries, to tell whether two builds simulate alike.

A grid's seeds may train in venvs built months apart (``make venv`` takes the newest MuJoCo / dm_control that
``setup.cfg`` admits). Run this in both and compare: the same digest means the same observations and rewards, to
the bit, along the same seeded random-action rollout::

    MUJOCO_GL=egl python -m benchmarks.physics_fingerprint --env TadHalfCheetahFwdBack-v0 TadCheetahSpeed-v0
    MUJOCO_GL=egl /other/venv/bin/python -m benchmarks.physics_fingerprint --env ... --out /tmp/other.json
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import json
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np


def fingerprint(env_id: str, n_steps: int = 600, seed: int = 0, split: str = "train") -> dict[str, Any]:
    """sha256 of every observation and reward of a seeded uniform-random rollout (resets included)."""
    import tad_envs  # noqa: F401  (registers the suite)

    env = gym.make(env_id, split=split)
    rng = np.random.default_rng(seed)
    digest = hashlib.sha256()
    obs, _ = env.reset(seed=seed)
    total = 0.0
    try:
        for _ in range(n_steps):
            action = rng.uniform(env.action_space.low, env.action_space.high).astype(env.action_space.dtype)
            obs, reward, terminated, truncated, _ = env.step(action)
            parts = obs.values() if isinstance(obs, dict) else [obs]
            digest.update(np.concatenate([np.ravel(np.asarray(p, dtype=np.float64)) for p in parts]).tobytes())
            digest.update(np.float64(reward).tobytes())
            total += float(reward)
            if terminated or truncated:
                obs, _ = env.reset()
    finally:
        env.close()
    return {"env_id": env_id, "n_steps": n_steps, "seed": seed, "split": split, "sha256": digest.hexdigest(),
            "return": total}  # fmt: skip


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    import mujoco

    parser = argparse.ArgumentParser(prog="python -m benchmarks.physics_fingerprint", description=__doc__.split("\n")[0])
    parser.add_argument("--env", nargs="+", default=[
        "TadHalfCheetahFwdBack-v0", "TadHalfCheetahVel-v0", "TadCheetahSpeed-v0", "TadWalkerWalkProstrate-v0", "TadPendulumAngle-v0"])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="also write the rows as JSON")
    args = parser.parse_args(argv)
    try:
        dm = importlib.metadata.version("dm_control")
    except importlib.metadata.PackageNotFoundError:
        dm = "absent"
    rows = [{**fingerprint(e, args.steps, args.seed), "mujoco": mujoco.__version__, "dm_control": dm} for e in args.env]
    for row in rows:
        print(f"{row['env_id']}: {row['sha256'][:16]} (return {row['return']:.6f}; mujoco {row['mujoco']}, dm_control {row['dm_control']})")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
