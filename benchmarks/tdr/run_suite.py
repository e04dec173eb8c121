"""Estimated TDR of the suite's zero- and high-TDR distributions (the issue's check).

Trains one SAC critic per task of each *base* distribution and estimates TDR for it and for
the ids whose tasks are a subset of it: the walker pairs (``TadWalkerStandWalk-v0``,
``TadWalkerWalkProstrate-v0``) reuse the ``TadWalkerMix-v0`` critics of the same tasks, which
is checked (same seed and actions give the same observations and rewards in both ids) before
it is used. That saves 4 of 14 SAC runs on a shared 2-core CPU and makes the pair comparison
use identical critics. States of a pair still come from the pair's own tasks only.

Writes ``results<tag>.json`` (all ids so far, rewritten after each) and ``tdr_hist<tag>.png``;
``--null-control TASK`` adds two critics of one task trained with different seeds (true TDR 0:
the estimator's noise floor). The commands and results are in ``README.md`` here::

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 nohup .venv/bin/python benchmarks/tdr/run_suite.py \\
        --steps 10000 --seed 1 --null-control balance walk --tag _seed1 > benchmarks/tdr/run_seed1.log 2>&1 &
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import gymnasium as gym
import numpy as np
import torch as th

import tad_envs  # noqa: F401  (registers the ids)
from sb3_tad.tdr import _format_table
from sb3_tad.tdr.estimate import estimate_tdr_from_models, plot_tdr_histograms, train_task_critics

# base id -> ids whose tasks are a subset of the base's tasks (same embodiment)
GROUPS = {
    "TadCartpoleBalanceMix-v0": [],
    "TadWalkerMix-v0": ["TadWalkerStandWalk-v0", "TadWalkerWalkProstrate-v0"],
    "TadCheetahMix-v0": [],
}


def task_names(env_id: str) -> list[str]:
    env = gym.make(env_id, split="train")
    names = [t.name for t in env.unwrapped.task_distribution.tasks("train")]
    env.close()
    return names


def same_task(base_id: str, base_task: int, sub_id: str, sub_task: int, steps: int = 60) -> bool:
    """Same seed and action sequence -> same observations and rewards in both ids."""
    envs = [gym.make(base_id, split="train"), gym.make(sub_id, split="train")]
    obs = [e.reset(seed=123, options={"task_id": k})[0] for e, k in zip(envs, (base_task, sub_task))]
    if obs[0].shape != obs[1].shape or not np.allclose(obs[0], obs[1]):
        return False
    rng = np.random.default_rng(0)
    for _ in range(steps):
        a = rng.uniform(envs[0].action_space.low, envs[0].action_space.high).astype(np.float32)
        out = [e.step(a) for e in envs]
        if not (np.allclose(out[0][0], out[1][0]) and np.isclose(out[0][1], out[1][1])):
            return False
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bases", nargs="+", default=list(GROUPS), help="base ids to run, in order")
    parser.add_argument("--steps", type=int, default=12000, help="SAC steps per task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--states-per-task", type=int, default=200)
    parser.add_argument("--stride", type=int, default=5)
    parser.add_argument("--action-samples", type=int, default=256)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[128, 128])
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--out-dir", default=os.path.dirname(os.path.abspath(__file__)))
    parser.add_argument("--tag", default="", help="suffix of the output files")
    parser.add_argument("--skip-base", action="store_true", help="estimate only the ids that reuse a base's critics")
    parser.add_argument("--null-control", nargs="*", default=[], help="task names to train twice (true TDR 0)")
    args = parser.parse_args()

    th.set_num_threads(1)
    sac_kwargs = dict(batch_size=args.batch_size, policy_kwargs=dict(net_arch=list(args.net_arch)))
    out_json = os.path.join(args.out_dir, f"results{args.tag}.json")
    out_png = os.path.join(args.out_dir, f"tdr_hist{args.tag}.png")
    meta = dict(
        args=vars(args),
        steps_per_task=args.steps,
        seed=args.seed,
        gamma=args.gamma,
        sac_kwargs=sac_kwargs,
        learning_starts=args.learning_starts,
        torch_threads=th.get_num_threads(),
        machine=f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus (shared)",
    )
    results, timings = [], {}
    t_all = time.time()
    config = dict(total_timesteps=args.steps, gamma=args.gamma, learning_starts=args.learning_starts, sac_kwargs=sac_kwargs)

    def estimate(models, env_id, task_ids, label, extra):
        est = estimate_tdr_from_models(
            models,
            lambda env_id=env_id: gym.make(env_id, split="train"),
            task_ids,
            states_per_task=args.states_per_task,
            n_action_samples=args.action_samples,
            stride=args.stride,
            seed=args.seed,
            env_id=label,
            config=dict(config, **extra),
        )
        results.append(est)
        print(_format_table([est.summary()]), flush=True)
        returns = [round(float(r), 1) for r in est.task_returns]
        print(f"  task returns {returns}; mean max Q {np.round(est.max_q.mean(axis=1), 1)}", flush=True)
        with open(out_json, "w") as fh:
            runs = [r.to_dict() for r in results]
            json.dump(dict(meta, train_seconds=timings, elapsed_s=time.time() - t_all, results=runs), fh, indent=1)

    for base in args.bases:
        names = task_names(base)
        targets = GROUPS.get(base, []) if args.skip_base else [base, *GROUPS.get(base, [])]
        needed = sorted({names.index(n) for env_id in targets for n in task_names(env_id)})
        t0 = time.time()
        print(f"[{time.strftime('%H:%M:%S')}] training SAC critics for {base}: {[names[i] for i in needed]}", flush=True)
        make_base = lambda base=base: gym.make(base, split="train")  # noqa: E731
        trained = train_task_critics(make_base, needed, args.steps, args.seed, args.gamma, args.learning_starts, sac_kwargs)
        models = dict(zip(needed, trained))
        timings[base] = time.time() - t0
        for env_id in targets:
            sub_names = task_names(env_id)
            idx = [names.index(n) for n in sub_names]
            if env_id != base and not all(same_task(base, i, env_id, k) for k, i in enumerate(idx)):
                raise RuntimeError(f"{env_id}'s tasks differ from {base}'s tasks of the same name; cannot reuse critics")
            estimate([models[i] for i in idx], env_id, list(range(len(sub_names))), env_id, dict(critics_from=base, tasks=sub_names))
        for task in args.null_control:
            if task not in names:
                continue
            # Noise floor: two critics of ONE task (true TDR 0) trained with different seeds.
            k = names.index(task)
            base_model = models.get(k) or train_task_critics(
                make_base, [k], args.steps, args.seed, args.gamma, args.learning_starts, sac_kwargs
            )[0]
            twin = train_task_critics(make_base, [k], args.steps, args.seed + 100, args.gamma, args.learning_starts, sac_kwargs)
            estimate([base_model, twin[0]], base, [k, k], f"{base}:{task}x2", dict(null_control=True, tasks=[task, task]))
        print(f"[{time.strftime('%H:%M:%S')}] {base} done in {time.time() - t0:.0f}s", flush=True)
    print()
    print(_format_table([r.summary() for r in results]))
    plot_tdr_histograms(results, out_png)
    print(f"wrote {out_json} and {out_png}")


if __name__ == "__main__":
    main()
