"""PlaNet's ``predict`` cost: seconds per env step of CEM planning, per planner setting, at the zoo's model sizes.

    MUJOCO_GL=egl OMP_NUM_THREADS=1 python -m benchmarks.planet_predict --out benchmarks/results/planet_predict.json

For each env id (default: TadCheetahSpeed-v0 and TadHalfCheetahFwdBack-v0, with ``zoo_configs/planet.yml``'s model
sizes) and each planner setting (default: PlaNet's 1000 candidates x 10 iterations, and the CPU preset of the YAML),
an untrained PlaNet filters and plans along one env episode; the median over the calls (after ``--warmup`` calls) is
the cost of ``predict(obs, state, episode_start, deterministic=True)`` for one env. Also: the cost of one world-model
update (``PlaNet.train(1, batch)``, from random-action replay) and the estimated wall time of a zoo run at the
YAML's budget (warm-up steps filter only; each later step plans once and trains 1 / ``train_freq`` updates;
evaluations excluded). An untrained model plans at the same cost as a trained one (the same arithmetic).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

PRESETS = {
    "planet": {"horizon": 12, "iterations": 10, "candidates": 1000, "top_k": 100},
    "zoo": None,  # the YAML's planner_kwargs
}


def yaml_policy_kwargs(hp: dict[str, Any]) -> dict[str, Any]:
    """The ``policy_kwargs`` of zoo hyperparameters as a dict (the YAMLs write them as a ``dict(...)`` string)."""
    value = hp.get("policy_kwargs", {})
    return eval(value) if isinstance(value, str) else dict(value)  # noqa: S307 - the YAML's dict(...)


def measure(env_id: str, planner: dict[str, Any] | None, steps: int, warmup: int, updates: int) -> dict[str, Any]:
    import gymnasium as gym

    import tad_envs  # noqa: F401  (registers the ids)
    from sb3_tad.experiments.zoo import load_hyperparams
    from sb3_tad.planet import PlaNet
    from tad_envs.wrappers import RewardObservationWrapper

    hp = load_hyperparams("planet", env_id)
    planner = dict(planner if planner is not None else hp.get("planner_kwargs", {}))
    policy_kwargs = yaml_policy_kwargs(hp)
    env = RewardObservationWrapper(gym.make(env_id))
    keys = ("batch_size", "seq_len", "train_freq", "learning_starts")
    model = PlaNet(
        "MultiInputPolicy", env, seed=0, planner_kwargs=planner, policy_kwargs=policy_kwargs, buffer_size=20_000,
        **{k: hp[k] for k in keys if k in hp},
    )
    obs, _ = env.reset(seed=0)
    state, start, times = None, np.ones(1, dtype=bool), []
    for i in range(warmup + steps):
        t0 = time.perf_counter()
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        times.append(time.perf_counter() - t0)
        start = np.zeros(1, dtype=bool)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
            start = np.ones(1, dtype=bool)
    predict_s = statistics.median(times[warmup:])

    # one world-model update at the YAML's batch (replay filled with random actions)
    import warnings

    model.learning_starts = 10**9  # fill replay with random actions, no update: the updates are timed below
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*trains nothing")
        model.learn(max(int(hp["seq_len"]) * 4, 200), log_interval=10**9)
    model.train(1, int(hp["batch_size"]))  # warm
    t0 = time.perf_counter()
    model.train(updates, int(hp["batch_size"]))
    update_s = (time.perf_counter() - t0) / updates

    n = float(hp["n_timesteps"])
    warm = float(hp["learning_starts"])
    per_step = predict_s + update_s / float(hp["train_freq"])
    return {
        "env_id": env_id,
        "planner": model.policy.planner._asdict(),
        "sizes": {k: getattr(model.policy, k) for k in ("deter_size", "stoch_size", "hidden_size")},
        "predict_s": predict_s,
        "predict_s_p90": float(np.percentile(times[warmup:], 90)),
        "update_s": update_s,
        "zoo_n_timesteps": n,
        "zoo_run_hours_estimate": (max(n - warm, 0.0) * per_step) / 3600.0,
        "calls": steps,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", nargs="+", default=["TadCheetahSpeed-v0", "TadHalfCheetahFwdBack-v0"])
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    parser.add_argument("--steps", type=int, default=20, help="timed predict calls per setting")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--updates", type=int, default=5, help="timed world-model updates")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)
    rows = []
    for env_id in args.env:
        for preset in args.presets:
            row = measure(env_id, PRESETS[preset], args.steps, args.warmup, args.updates)
            row["preset"] = preset
            rows.append(row)
            p = row["planner"]
            print(
                f"{env_id:28s} {preset:6s} H={p['horizon']} I={p['iterations']} J={p['candidates']} K={p['top_k']}: "
                f"predict {row['predict_s'] * 1e3:.1f} ms (p90 {row['predict_s_p90'] * 1e3:.1f}), update "
                f"{row['update_s'] * 1e3:.0f} ms, zoo run at {row['zoo_n_timesteps']:.0f} steps ~ "
                f"{row['zoo_run_hours_estimate']:.2f} h",
                flush=True,
            )
    try:
        import os

        load = os.getloadavg()
    except OSError:
        load = None
    from sb3_tad.experiments.trained import machine

    # the CPU changes these costs several-fold between machines: say which one measured them
    result = {"threads": th.get_num_threads(), "torch": th.__version__, "machine": machine(), "loadavg": load, "rows": rows}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
