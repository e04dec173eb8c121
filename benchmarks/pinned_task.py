"""Learning check on ONE pinned task: can a learner solve a single task of a distribution within a budget?

Separates "the learner cannot learn this task at this budget" from "it cannot tell the tasks apart": the env is
made with ``task=...`` so every episode is the same task. Every ``--eval-every`` env steps one deterministic
episode (fixed reset seed) is run and a JSON line with its return and mean body speed (steps 100+, DMC ids)
is printed and appended to ``--out``. The SB3 logger's CSV (train/ metrics: entropy, imagined return, losses)
goes to ``--log-dir``.

Usage::

    python -m benchmarks.pinned_task --algo dreamer --task '{"a": 0.5, "b": 0.2}' -n 10000 \\
        --out benchmarks/results/pinned_task/dreamer_a0.5.jsonl
    python -m benchmarks.pinned_task --algo dreamer --task '{"a": 0.5, "b": 0.2}' -n 10000 \\
        --kwargs '{"behavior_kwargs": {"actor_entropy": 0.01}}' --out benchmarks/results/pinned_task/dreamer_a0.5_ent0.01.jsonl
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure

import tad_envs  # noqa: F401  (registers the ids)
from sb3_tad import TAD, Dreamer, DreamerWithReward
from tad_envs.wrappers import RewardObservationWrapper

ALGOS = {"tad": TAD, "dreamer": Dreamer, "dreamer_r": DreamerWithReward, "sac": SAC}


def evaluate_once(model: Any, make_env: Any, reward_informed: bool, seed: int = 123) -> tuple[float, float | None]:
    """Return and mean body speed (after step 100; None without ``physics.speed``) of one deterministic episode."""
    env = RewardObservationWrapper(make_env()) if reward_informed else make_env()
    obs, _ = env.reset(seed=seed)
    state, start, ret, speeds, done = None, np.ones(1, dtype=bool), 0.0, [], False
    while not done:
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        start[:] = False
        obs, reward, terminated, truncated, _ = env.step(action)
        ret += float(reward)
        done = terminated or truncated
        physics = getattr(env.unwrapped, "physics", None)
        if physics is not None and hasattr(physics, "speed"):
            speeds.append(float(physics.speed()))
    env.close()
    return ret, (float(np.mean(speeds[100:])) if len(speeds) > 100 else None)


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="TadCheetahSpeed-v0")
    parser.add_argument("--task", type=json.loads, required=True, help='task parameters to pin, e.g. \'{"a": 0.5, "b": 0.2}\'')
    parser.add_argument("--algo", choices=sorted(ALGOS), default="dreamer")
    parser.add_argument("-n", "--n-timesteps", type=int, default=10_000)
    parser.add_argument("--eval-every", type=int, default=2500)
    parser.add_argument("--learning-starts", type=int, default=2500)
    parser.add_argument("--kwargs", type=json.loads, default={}, help="JSON constructor overrides")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None, help="append the JSON lines here")
    parser.add_argument("--log-dir", default=None, help="SB3 logger CSV folder")
    args = parser.parse_args(argv)
    if not isinstance(args.task, dict) or not isinstance(args.kwargs, dict):
        parser.error("--task and --kwargs must be JSON objects")
    if args.n_timesteps < 1 or args.eval_every < 1:
        parser.error("-n and --eval-every must be >= 1")
    th.set_num_threads(args.threads)
    make_env = lambda: gym.make(args.env, task=args.task)  # noqa: E731
    cls = ALGOS[args.algo]
    policy = "MlpPolicy" if cls is SAC else "MultiInputPolicy"
    model = cls(policy, make_env(), learning_starts=args.learning_starts, seed=args.seed, device="cpu", **args.kwargs)
    if args.log_dir:
        model.set_logger(configure(args.log_dir, ["csv"]))
    lines, t0 = [], time.perf_counter()
    while model.num_timesteps < args.n_timesteps:
        model.learn(min(args.eval_every, args.n_timesteps - model.num_timesteps), reset_num_timesteps=False)
        ret, speed = evaluate_once(model, make_env, reward_informed=cls is not SAC)
        line = {
            "env": args.env, "task": args.task, "algo": args.algo, "kwargs": args.kwargs, "seed": args.seed,
            "env_steps": int(model.num_timesteps), "return": round(ret, 1),
            "mean_speed": None if speed is None else round(speed, 3), "minutes": round((time.perf_counter() - t0) / 60, 1),
        }
        print(json.dumps(line), flush=True)
        lines.append(line)
        if args.out:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            with open(args.out, "a") as f:
                f.write(json.dumps(line) + "\n")
    return lines


if __name__ == "__main__":
    main()
