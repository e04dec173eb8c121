"""The main job: the shipped agents' table, then list the suite, train TAD on one distribution, evaluate it per task.

``python -m sb3_tad.experiments.demo`` first evaluates the trained agents that ship in ``trained/`` on their
distribution (``--shipped-env``, zero-shot, deterministic) and prints their table beside the paper's numbers: short
CPU runs (each agent's env steps are in the table), not the paper's budget (``--no-shipped`` skips it). It then prints every
registered id, trains TAD-CE on ``--env-id``'s train tasks
for ``--steps`` env steps, saves the model, then prints the per-task table on the train split and
on the unseen test split. The default budget is a few minutes of CPU: a smoke run that shows every
piece working end to end. It is not a result: after 3000 steps (1000 of them random warm-up) the
returns are near zero; the README's "Results against the paper" and ``results/README.md`` hold
runs of 15k-60k steps.
"""

from __future__ import annotations

import argparse
import inspect
import time
from pathlib import Path

import torch

import tad_envs  # noqa: F401  (registers the suite)
from sb3_tad.experiments.evaluation import evaluate_splits, format_results
from sb3_tad.experiments.trained import TRAINED_DIR, read_metadata, shipped_report
from sb3_tad.tad import TAD, Dreamer, DreamerWithReward

#: TAD's own default, so the demo, the class and its help text cannot disagree.
LEARNING_STARTS: int = inspect.signature(TAD.__init__).parameters["learning_starts"].default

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
    parser.add_argument("--steps", type=int, default=3000, help="env steps of training (updates start after --learning-starts)")
    parser.add_argument(
        "--learning-starts", type=int, default=LEARNING_STARTS,
        help=f"random-action steps before the first update (default: TAD's, {LEARNING_STARTS})",
    )
    parser.add_argument("--episodes", type=int, default=1, help="evaluation episodes per task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--threads", type=int, default=1,
        help="torch threads (default 1: with more, a busy neighbour process slows training several-fold)",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="where the model is saved")
    parser.add_argument("--shipped-env", default="TadHalfCheetahFwdBack-v0", help="distribution of the shipped agents' table")
    parser.add_argument(
        "--shipped-episodes", type=int, default=None, help="episodes per task (default: as their runs' final evaluation, 3)"
    )
    parser.add_argument("--trained", type=Path, default=TRAINED_DIR, help="folder of the shipped agents")
    parser.add_argument("--no-shipped", action="store_true", help="skip the shipped agents' table")
    parser.add_argument("--no-train", action="store_true", help="only the shipped agents' table")
    args = parser.parse_args(argv)
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)

    if not args.no_shipped:
        if read_metadata(args.trained, args.shipped_env):
            start = time.perf_counter()
            print(shipped_report(args.shipped_env, args.trained, args.shipped_episodes))
            print(f"(evaluated in {time.perf_counter() - start:.0f} s)\n")
        else:
            print(f"no shipped agents for {args.shipped_env} under {args.trained} (a wheel install has none)\n")
    if args.no_train:
        return

    from tad_envs.__main__ import main as list_suite

    list_suite([])
    cls, flags = VARIANTS[args.algo]
    print(
        f"\ntraining {args.algo} on {args.env_id} (train split) for {args.steps} env steps, seed {args.seed}, "
        f"the first {args.learning_starts} with random actions"
    )
    start = time.perf_counter()
    model = cls("MultiInputPolicy", args.env_id, seed=args.seed, verbose=0, learning_starts=args.learning_starts, **flags)
    model.learn(args.steps, progress_bar=False)
    path = args.out / f"{args.algo}_{args.env_id}_s{args.seed}.zip"
    model.save(path)
    print(f"trained in {time.perf_counter() - start:.0f} s, saved to {path}")

    results = evaluate_splits(model, args.env_id, n_episodes=args.episodes, seed=args.seed)
    print(f"\nzero-shot return per task ({args.episodes} episode(s) each; test tasks were never trained on)\n")
    print(format_results(list(results.values())))
    print(f"\n{smoke_note(args.steps)}")


def smoke_note(steps: int) -> str:
    """What the demo's table is: a check that the pipeline runs, not a trained agent's result."""
    return (
        f"What you are looking at: a {steps}-step smoke run. It shows that training, saving and the per-task "
        "evaluation work end to end; it is not a result. At this budget the agent has barely left its random "
        "warm-up, so returns near 0.0 are expected, not a failure. Runs of 15k-60k env steps and the paper's "
        "numbers: README.md, 'Results against the paper', and results/README.md."
    )


if __name__ == "__main__":
    main()
