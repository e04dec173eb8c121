"""The main job: list the suite, train TAD on one distribution, evaluate it zero-shot per task.

``python -m sb3_tad.demo`` prints every registered id, trains TAD-CE on ``--env-id``'s train tasks
for ``--steps`` env steps, saves the model, then prints the per-task table on the train split and
on the unseen test split. The default budget is a few minutes of CPU: enough to see every piece
run end to end, far from the paper's budget (see the README's results section for longer runs).
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import tad_envs  # noqa: F401  (registers the suite)
from sb3_tad.evaluation import evaluate_splits, format_results
from sb3_tad.tad import TAD, Dreamer, DreamerWithReward

VARIANTS = {
    "tad": (TAD, {"task_loss": "ce"}),
    "tad_sc": (TAD, {"task_loss": "sc"}),
    "tad_param": (TAD, {"task_loss": "param"}),
    "dreamer": (Dreamer, {}),
    "dreamer_r": (DreamerWithReward, {}),
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="TadCheetahSpeed-v0")
    parser.add_argument("--algo", choices=sorted(VARIANTS), default="tad")
    parser.add_argument("--steps", type=int, default=3000, help="env steps of training (learning starts after 1000)")
    parser.add_argument("--episodes", type=int, default=1, help="evaluation episodes per task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="where the model is saved")
    args = parser.parse_args(argv)
    logging.getLogger("absl").setLevel(logging.ERROR)  # MuJoCo's per-model deprecation notes drown the tables

    from tad_envs.__main__ import main as list_suite

    list_suite([])
    cls, flags = VARIANTS[args.algo]
    print(f"\ntraining {args.algo} on {args.env_id} (train split) for {args.steps} env steps, seed {args.seed}")
    start = time.perf_counter()
    model = cls("MultiInputPolicy", args.env_id, seed=args.seed, verbose=0, **flags)
    model.learn(args.steps, progress_bar=False)
    path = args.out / f"{args.algo}_{args.env_id}_s{args.seed}.zip"
    model.save(path)
    print(f"trained in {time.perf_counter() - start:.0f} s, saved to {path}")

    results = evaluate_splits(model, args.env_id, n_episodes=args.episodes, seed=args.seed)
    print(f"\nzero-shot return per task ({args.episodes} episode(s) each; test tasks were never trained on)\n")
    print(format_results(list(results.values())))


if __name__ == "__main__":
    main()
