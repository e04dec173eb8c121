"""``python -m sb3_tad.tdr --env-id ID [ID ...]``: estimated TDR of suite ids, one SAC critic per task."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Optional

from sb3_tad.tdr.estimate import estimate_tdr_for_env_id, plot_tdr_histograms


def _format_table(rows: Sequence[dict]) -> str:
    header = (
        f"{'env id':<34} {'tasks':>5} {'states':>6} {'TDR mean':>10} {'std':>9} {'95% CI':>21} "
        f"{'norm TDR':>9} {'norm 95% CI':>17} {'rel TDR':>8} {'rel 95% CI':>15}"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        ci = f"[{r['ci_low']:.4g}, {r['ci_high']:.4g}]"
        nci = f"[{r['normalised_ci_low']:.4f}, {r['normalised_ci_high']:.4f}]"
        rci = f"[{r['relative_ci_low']:.3f}, {r['relative_ci_high']:.3f}]"
        lines.append(
            f"{r['env_id']:<34} {r['n_tasks']:>5} {r['n_states']:>6} {r['mean']:>10.4g} {r['std']:>9.4g} {ci:>21} "
            f"{r['normalised_mean']:>9.4f} {nci:>17} {r['relative_mean']:>8.3f} {rci:>15}"
        )
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m sb3_tad.tdr --env-id ID [ID ...]``: estimate TDR per id, print a table."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tad.tdr",
        description="Estimate Task Distribution Relevance of tad_envs task distributions with one SAC critic per task.",
    )
    parser.add_argument("--env-id", nargs="+", required=True, help="registered ids (tad_envs is imported)")
    parser.add_argument("--steps", type=int, default=5000, help="SAC training steps per task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--states-per-task", type=int, default=200, help="states sampled from each task's rollouts")
    parser.add_argument("--action-samples", type=int, default=256, help="uniform actions per state for max_a")
    parser.add_argument("--stride", type=int, default=5, help="keep every stride-th rollout state (thins correlation)")
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument(
        "--sac-kwargs",
        type=json.loads,
        default={},
        help='JSON dict of SAC arguments, e.g. \'{"batch_size": 128, "policy_kwargs": {"net_arch": [128, 128]}}\'',
    )
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument(
        "--env-kwargs", type=json.loads, default={}, help='JSON dict for gymnasium.make, e.g. \'{"split": "test"}\''
    )
    parser.add_argument("--plot", type=str, default=None, help="save per-state histograms to this image")
    parser.add_argument("--json", type=str, default=None, help="write results and per-state TDR here, after each id")
    parser.add_argument("--device", type=str, default="cpu")
    parser.add_argument("--verbose", type=int, default=0)
    args = parser.parse_args(argv)

    results = []
    for env_id in args.env_id:
        est = estimate_tdr_for_env_id(
            env_id,
            total_timesteps=args.steps,
            seed=args.seed,
            states_per_task=args.states_per_task,
            n_action_samples=args.action_samples,
            stride=args.stride,
            learning_starts=args.learning_starts,
            gamma=args.gamma,
            sac_kwargs=args.sac_kwargs,
            env_kwargs=args.env_kwargs,
            device=args.device,
            verbose=args.verbose,
        )
        results.append(est)
        table = _format_table([est.summary()])
        print(table if len(results) == 1 else table.splitlines()[-1], flush=True)  # header once
        if args.json:
            with open(args.json, "w") as fh:
                argv_used = list(sys.argv[1:] if argv is None else argv)
                json.dump({"argv": argv_used, "results": [r.to_dict() for r in results]}, fh, indent=1)
    print()
    print(_format_table([r.summary() for r in results]))
    if args.plot:
        plot_tdr_histograms(results, args.plot)
        print(f"saved {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
