"""Is a saved TAD-family actor saturated? Pre-tanh action means along one deterministic episode.

The actor is a tanh-squashed Gaussian trained by backpropagating imagined returns through the dynamics; once its
pre-tanh means are a few units large, tanh' ~ 0 starves that gradient and a constant action can stick. This loads a
model, runs one deterministic episode on one task and prints the median ``|mean|``, the share above ``--threshold``
(tanh'(2) = 0.07) and the median per action dimension.

Usage::

    python -m benchmarks.actor_saturation results_or_runs/.../TadCheetahSpeed-v0.zip --env TadCheetahSpeed-v0 --task-id 0
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

import tad_envs  # noqa: F401  (registers the ids)
from sb3_tad import TAD
from sb3_tad.experiments.plots import latent_from_state
from tad_envs.wrappers import RewardObservationWrapper


def actor_saturation(model: TAD, env_id: str, task_id: int = 0, split: str = "train", threshold: float = 2.0, seed: int = 0) -> dict[str, Any]:
    """Statistics of ``|pre-tanh mean|`` of ``model``'s actor along one deterministic episode of task ``task_id``."""
    env = RewardObservationWrapper(gym.make(env_id, split=split))
    obs, _ = env.reset(seed=seed, options={"task_id": task_id})
    state, start, means, done = None, np.ones(1, dtype=bool), [], False
    while not done:
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        start[:] = False
        feat = th.as_tensor(latent_from_state(model, state), device=model.device)
        with th.no_grad():
            mean, _ = model.policy.actor._stats(feat)
        means.append(mean.cpu().numpy()[0])
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    env.close()
    m = np.abs(np.asarray(means))
    return {
        "env": env_id,
        "split": split,
        "task_id": task_id,
        "steps": len(means),
        "median_abs_mean": float(np.median(m)),
        "share_above_threshold": float((m > threshold).mean()),
        "threshold": threshold,
        "median_abs_mean_per_dim": np.median(m, 0).round(3).tolist(),
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("model", help="a saved TAD / Dreamer / DreamerWithReward .zip")
    parser.add_argument("--env", required=True)
    parser.add_argument("--task-id", type=int, default=0)
    parser.add_argument("--split", default="train")
    parser.add_argument("--threshold", type=float, default=2.0)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    out = actor_saturation(TAD.load(args.model, device="cpu"), args.env, args.task_id, args.split, args.threshold)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
