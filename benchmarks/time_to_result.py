"""Time-to-result: wall-clock and env steps for TAD (CPU default preset) to reach a zero-shot test return.

For each seed: train :class:`sb3_tad.TAD` on ``TadCheetahSpeed-v0`` (state) in chunks of ``--eval-every`` env steps,
after each chunk evaluate zero-shot on every task of the *test* split
(:func:`sb3_tad.experiments.evaluation.evaluate_task_distribution`, the split's mean of per-task means), append one JSON line to
``<out-dir>/seed<k>/progress.jsonl`` and checkpoint the model, its replay buffer and the run's clock atomically
(write to a temporary file, then ``os.replace``). Rerunning the same command resumes each unfinished seed from its
checkpoint; a finished seed (target reached or budget spent) is skipped.

The clock that counts is **training wall-clock** (collection + updates, evaluation and checkpointing excluded); the
total including evaluation is recorded too. A seed stops when its test return reaches ``--target`` or its training
clock reaches ``--budget-minutes`` (checked every env step, so a chunk never overruns the budget); ``--max-env-steps``
only pauses it (a rerun with a larger limit continues).
``<out-dir>/summary.json`` averages over the seeds that reached the target and says how many did.

Usage::

    python benchmarks/time_to_result.py --seeds 0 1 --budget-minutes 40
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import tad_envs  # noqa: F401  (registers the ids)
from sb3_tad import TAD
from sb3_tad.checkpoints import atomic_write_json
from sb3_tad.experiments.evaluation import evaluate_task_distribution

SCHEMA_VERSION = 1


class StopAtDeadline(BaseCallback):
    """Stops ``learn`` once the training clock of the run reaches its budget.

    :param deadline: ``time.perf_counter()`` value at which to stop
    """

    def __init__(self, deadline: float) -> None:
        super().__init__()
        self.deadline = deadline

    def _on_step(self) -> bool:
        return time.perf_counter() < self.deadline


def _atomic_json(path: Path, obj: Any) -> None:
    atomic_write_json(path, obj, indent=2)


def _checkpoint(model: TAD, run_dir: Path, state: dict[str, Any]) -> None:
    """Model, replay buffer, then the clock (the clock last: a crash in between resumes from the older clock's files)."""
    tmp_model = run_dir / "model.tmp.zip"  # SB3 appends ".zip" to names without it
    model.save(tmp_model)
    os.replace(tmp_model, run_dir / "model.zip")
    tmp_replay = run_dir / "replay.tmp.pkl"
    model.save_replay_buffer(tmp_replay)
    os.replace(tmp_replay, run_dir / "replay.pkl")
    _atomic_json(run_dir / "state.json", state)


def make_model(env_id: str, seed: int, tad_kwargs: dict[str, Any], env_kwargs: dict[str, Any]) -> TAD:
    """TAD at its defaults (the CPU preset) with ``tad_kwargs`` overrides."""
    return TAD("MultiInputPolicy", gym.make(env_id, **env_kwargs), seed=seed, device="cpu", **tad_kwargs)


def run_seed(
    seed: int,
    out_dir: Path,
    env_id: str,
    budget_minutes: float,
    target: float,
    eval_every: int,
    n_eval_episodes: int,
    tad_kwargs: dict[str, Any],
    max_env_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train (or resume) one seed until the target or the budget; returns its state dict.

    :param env_kwargs: ``gym.make`` kwargs of the training and evaluation envs (e.g. shorter episodes in tests)
    """
    env_kwargs = dict(env_kwargs or {})
    run_dir = out_dir / f"seed{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    state_path = run_dir / "state.json"
    if state_path.exists():
        state = json.loads(state_path.read_text())
        if state.get("finished"):
            print(f"[seed {seed}] already finished ({state['stop_reason']}), skipping", flush=True)
            return state
        model = TAD.load(run_dir / "model.zip", env=gym.make(env_id, **env_kwargs), device="cpu")
        model.load_replay_buffer(run_dir / "replay.pkl")
        print(f"[seed {seed}] resumed at {state['env_steps']} env steps, {state['train_seconds'] / 60:.1f} min", flush=True)
    else:
        model = make_model(env_id, seed, tad_kwargs, env_kwargs)
        state = {
            "schema_version": SCHEMA_VERSION,
            "seed": seed,
            "env_id": env_id,
            "tad_kwargs": tad_kwargs,
            "env_kwargs": env_kwargs,
            "target": target,
            "budget_minutes": budget_minutes,
            "train_seconds": 0.0,
            "eval_seconds": 0.0,
            "env_steps": 0,
            "n_updates": 0,
            "best_test_return": None,
            "reached": False,
            "minutes_to_target": None,
            "env_steps_to_target": None,
            "finished": False,
            "stop_reason": None,
        }
    budget_s = 60.0 * budget_minutes
    progress = run_dir / "progress.jsonl"
    while True:
        if state["train_seconds"] >= budget_s:
            state.update(finished=True, stop_reason="budget")
            break
        if max_env_steps is not None and state["env_steps"] >= max_env_steps:
            state.update(stop_reason="max_env_steps")  # a pause: rerunning with a larger limit continues
            break
        chunk = eval_every if max_env_steps is None else min(eval_every, max_env_steps - state["env_steps"])
        t0 = time.perf_counter()
        model.learn(chunk, reset_num_timesteps=False, callback=StopAtDeadline(t0 + budget_s - state["train_seconds"]))
        state["train_seconds"] += time.perf_counter() - t0
        state["env_steps"] = int(model.num_timesteps)
        state["n_updates"] = int(model._n_updates)

        t1 = time.perf_counter()
        result = evaluate_task_distribution(
            model, env_id, split="test", n_episodes=n_eval_episodes, seed=10_000 + seed, env_kwargs=env_kwargs
        )
        state["eval_seconds"] += time.perf_counter() - t1
        test_return = float(result.mean)
        best = state["best_test_return"]
        state["best_test_return"] = test_return if best is None else max(best, test_return)
        line = {
            "seed": seed,
            "env_steps": state["env_steps"],
            "n_updates": state["n_updates"],
            "train_minutes": state["train_seconds"] / 60,
            "total_minutes": (state["train_seconds"] + state["eval_seconds"]) / 60,
            "test_return": test_return,
            "test_return_std": float(result.std),
            "per_task": {t.name: float(t.mean) for t in result.tasks},
            "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "load_avg": list(os.getloadavg()),
        }
        with open(progress, "a") as f:
            f.write(json.dumps(line) + "\n")
        print(
            f"[seed {seed}] {line['env_steps']:>7d} steps  {line['train_minutes']:6.1f} min  test return {test_return:7.1f}",
            flush=True,
        )
        if test_return >= target:
            state.update(
                reached=True,
                minutes_to_target=state["train_seconds"] / 60,
                env_steps_to_target=state["env_steps"],
                finished=True,
                stop_reason="target",
            )
            _checkpoint(model, run_dir, state)
            break
        _checkpoint(model, run_dir, state)
    _atomic_json(state_path, state)
    model.env.close()
    return state


def summarise(states: Sequence[dict[str, Any]], target: float) -> dict[str, Any]:
    """Mean (and per-seed) time and env steps to the target over the seeds that reached it."""
    reached = [s for s in states if s["reached"]]
    mean = lambda xs: float(np.mean(xs)) if xs else None  # noqa: E731
    return {
        "schema_version": SCHEMA_VERSION,
        "target": target,
        "n_seeds": len(states),
        "n_reached": len(reached),
        "mean_minutes_to_target": mean([s["minutes_to_target"] for s in reached]),
        "mean_env_steps_to_target": mean([s["env_steps_to_target"] for s in reached]),
        "best_test_return_per_seed": {str(s["seed"]): s["best_test_return"] for s in states},
        "seeds": list(states),
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--budget-minutes", type=float, default=40.0, help="training wall-clock budget per seed")
    parser.add_argument("--target", type=float, default=800.0, help="zero-shot test return to reach")
    parser.add_argument("--env", default="TadCheetahSpeed-v0")
    parser.add_argument("--eval-every", type=int, default=5000, help="env steps between evaluations")
    parser.add_argument("--n-eval-episodes", type=int, default=2, help="zero-shot episodes per test task")
    parser.add_argument("--max-env-steps", type=int, default=None, help="also stop a seed after this many env steps")
    parser.add_argument("--tad-kwargs", type=json.loads, default={}, help='JSON overrides of TAD(...), e.g. \'{"train_freq": 10}\'')
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON gym.make kwargs (train and eval envs)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--out-dir", default="benchmarks/results/time_to_result")
    args = parser.parse_args(argv)
    if args.budget_minutes <= 0 or args.eval_every < 1 or args.n_eval_episodes < 1:
        parser.error("--budget-minutes must be > 0, --eval-every and --n-eval-episodes >= 1")
    for name in ("tad_kwargs", "env_kwargs"):
        if not isinstance(getattr(args, name), dict):
            parser.error(f"--{name.replace('_', '-')} must be a JSON object, got {getattr(args, name)!r}")
    th.set_num_threads(args.threads)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    states = [
        run_seed(s, out_dir, args.env, args.budget_minutes, args.target, args.eval_every, args.n_eval_episodes, args.tad_kwargs, args.max_env_steps, args.env_kwargs)
        for s in args.seeds
    ]
    summary = summarise(states, args.target)
    summary.update(command=" ".join([Path(sys.executable).name, *sys.argv]), torch_threads=th.get_num_threads())
    _atomic_json(out_dir / "summary.json", summary)
    print(json.dumps({k: v for k, v in summary.items() if k != "seeds"}, indent=2))
    return summary


if __name__ == "__main__":
    main()
