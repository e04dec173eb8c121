"""Put several ``run_suite.py`` result files side by side and check the issue's orderings.

    .venv/bin/python benchmarks/tdr/aggregate.py benchmarks/tdr/results_seed0.json benchmarks/tdr/results_seed1.json

For each run (file) and id: raw TDR (return units), normalised TDR (/ mean |max Q|) and
relative TDR (/ action spread; absent from runs made before it existed), each with its 95%
bootstrap CI over states. An ordering "A < B" is reported on point estimates and strictly
(A's CI entirely below B's).
"""

from __future__ import annotations

import argparse
import json
import math
import os

ORDERINGS = [
    ("TadCartpoleBalanceMix-v0", "TadWalkerMix-v0"),
    ("TadCartpoleBalanceMix-v0", "TadCheetahMix-v0"),
    ("TadWalkerStandWalk-v0", "TadWalkerWalkProstrate-v0"),
]
METRICS = [("raw", "mean", "ci_low", "ci_high"), ("norm", "normalised_mean", "normalised_ci_low", "normalised_ci_high"),
           ("rel", "relative_mean", "relative_ci_low", "relative_ci_high")]


def _cell(r: dict, keys: tuple[str, str, str]) -> str:
    m, lo, hi = (r.get(k, float("nan")) for k in keys)
    if m is None or (isinstance(m, float) and math.isnan(m)):
        return "-"
    return f"{m:.4g} [{lo:.4g}, {hi:.4g}]"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("files", nargs="+")
    args = parser.parse_args()
    runs = {}
    for path in args.files:
        with open(path) as fh:
            data = json.load(fh)
        label = os.path.basename(path).removeprefix("results_").removesuffix(".json")
        runs[label] = {r["env_id"]: r for r in data["results"]}
    print(f"| run | env id | raw TDR [95% CI] | normalised TDR | relative TDR | task returns |")
    print("|---|---|---|---|---|---|")
    for label, res in runs.items():
        for env_id, r in res.items():
            cells = [_cell(r, keys) for _, *keys in METRICS]
            returns = ", ".join(f"{v:.0f}" for v in r["task_returns"])
            print(f"| {label} | {env_id} | " + " | ".join(cells) + f" | {returns} |")
    print()
    for low, high in ORDERINGS:
        for name, m, lo_key, hi_key in METRICS:
            point, strict = [], []
            for res in runs.values():
                a, b = res.get(low), res.get(high)
                if a is None or b is None or a.get(m) is None or math.isnan(a.get(m, float("nan"))):
                    continue
                point.append(a[m] < b[m])
                strict.append(a[hi_key] < b[lo_key])
            if point:
                print(f"{low} < {high} [{name}]: point estimate in {sum(point)}/{len(point)} runs, CIs disjoint in {sum(strict)}/{len(strict)}")


if __name__ == "__main__":
    main()
