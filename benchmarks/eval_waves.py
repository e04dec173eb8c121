"""Evaluation cost of the envs' layout: trials stepped 16 envs at a time (16 + 4 for 20 trials) against the default
(:func:`sb3_tad.experiments.evaluation.default_n_envs`: the fewest waves, trials spread evenly: 10 + 10).

    MUJOCO_GL=egl OMP_NUM_THREADS=1 python -m benchmarks.eval_waves --rounds 2

An untrained PlaNet at the zoo's CPU preset (planning dominates, and its cost grows with the envs planned for, idle
ones included) is evaluated zero-shot on TadCheetahSpeed-v0's train split (4 tasks x ``--episodes`` trials) with
short episodes (``--episode-steps`` physics steps); the two layouts alternate ``--rounds`` times in one process.
"""

from __future__ import annotations

import argparse
import json
import time

import torch as th


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="TadCheetahSpeed-v0")
    parser.add_argument("--episodes", type=int, default=5, help="trials per task (4 train tasks: 20 trials)")
    parser.add_argument("--episode-steps", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    import tad_envs  # noqa: F401  (registers the ids)
    from benchmarks.planet_predict import yaml_policy_kwargs
    from sb3_tad.experiments.evaluation import default_n_envs, evaluate_task_distribution, make_eval_env
    from sb3_tad.experiments.zoo import load_hyperparams
    from sb3_tad.planet import PlaNet

    hp = load_hyperparams("planet", args.env)
    policy_kwargs = yaml_policy_kwargs(hp)
    kw = {"episode_steps": args.episode_steps}
    env = make_eval_env(args.env, "train", None, 1, kw)
    model = PlaNet("MultiInputPolicy", env, seed=0, planner_kwargs=hp["planner_kwargs"], policy_kwargs=policy_kwargs,
                   buffer_size=1000)  # fmt: skip
    n_trials = len(env.get_attr("task_distribution")[0].tasks("train")) * args.episodes
    layouts = {"16 at a time": 16, f"default ({default_n_envs(n_trials)} at a time)": None}
    seconds: dict[str, list[float]] = {name: [] for name in layouts}
    for _ in range(args.rounds):
        for name, n_envs in layouts.items():
            t0 = time.perf_counter()
            evaluate_task_distribution(model, args.env, split="train", n_episodes=args.episodes, env_kwargs=kw, n_envs=n_envs)
            seconds[name].append(round(time.perf_counter() - t0, 1))
    print(json.dumps({"env": args.env, "trials": n_trials, "episode_steps": args.episode_steps, "seconds": seconds}))


if __name__ == "__main__":
    main()
