"""Where an update's time goes, eager and compiled: matrix products against everything else.

One child process per mode (``eager``, ``compiled``: ``SB3_TAD_COMPILE=1``) builds ``TAD("MultiInputPolicy",
"TadCheetahSpeed-v0")`` at the class defaults, fills the replay with ``--fill`` random steps, runs ``--warmup`` updates
(a compiled child compiles there), times ``--updates`` more (median), then runs ``--profiled`` updates under
``torch.profiler`` and sums the profiler's *self* CPU time per category:

* ``gemm``: ``aten::addmm`` / ``mm`` / ``bmm`` / ``baddbmm`` (inside compiled graphs too: inductor calls the same
  kernels, which the profiler still names);
* ``compiled_kernels``: the rest of the compiled graphs' own time (inductor's fused element-wise C++ kernels);
* ``copies``: ``aten::copy_`` / ``_to_copy`` / ``cat`` / ``index`` / ``stack``;
* ``other``: every other op (eager element-wise work, optimiser steps, autograd bookkeeping, sampling).

The FLOPs of one update are counted in the eager child (``FlopCounterMode``: matrix products, forward and backward;
the compiled graphs run the same products), so ``gemm_gflops_per_s`` is the rate of the products *in place*. The
``floor`` is what an update would take if everything but its products took no time: the bound on any speed-up at the
same model and the same kernels. ``--reference PATH`` (a checkout, e.g. a worktree of the issue's d4c46bc) adds an
eager child of that code, timed only, so the floor reads against it.

Usage::

    git worktree add --detach /tmp/base d4c46bc
    MUJOCO_GL=egl python -m benchmarks.update_profile --threads 1 --reference /tmp/base \
        --out benchmarks/results/update_profile.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks.update_speed import git_commit

CHILD = r"""
import json, os, statistics, time, warnings
import torch as th
th.set_num_threads(int(os.environ["UPDATE_PROFILE_THREADS"]))
warnings.simplefilter("ignore")
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode
import tad_envs  # noqa: F401
from sb3_tad import TAD
spec = json.loads(os.environ["UPDATE_PROFILE_SPEC"])
model = TAD("MultiInputPolicy", "TadCheetahSpeed-v0", learning_starts=spec["fill"], seed=0, device="cpu")
model.learn(spec["fill"])
def update():
    t = time.perf_counter()
    model.train(gradient_steps=1, batch_size=model.batch_size)
    return time.perf_counter() - t
for _ in range(spec["warmup"]):
    update()
times = [update() for _ in range(spec["updates"])]
flops = None
if spec["count_flops"]:
    with FlopCounterMode(display=False) as counter:
        update()
    flops = counter.get_total_flops()
if not spec["profiled"]:  # a reference checkout: timed only
    print("UPDATE_PROFILE " + json.dumps({"median_s": statistics.median(times), "load_avg": list(os.getloadavg())}))
    raise SystemExit
with profile(activities=[ProfilerActivity.CPU]) as prof:
    for _ in range(spec["profiled"]):
        update()
GEMM = {"aten::addmm", "aten::mm", "aten::bmm", "aten::baddbmm"}
COPY = {"aten::copy_", "aten::_to_copy", "aten::cat", "aten::index", "aten::stack"}
parts = {"gemm": 0.0, "compiled_kernels": 0.0, "copies": 0.0, "other": 0.0}
for ev in prof.key_averages():
    us = ev.self_cpu_time_total
    if ev.key in GEMM:
        parts["gemm"] += us
    elif ev.key.startswith("## Call CompiledFxGraph"):
        parts["compiled_kernels"] += us
    elif ev.key in COPY:
        parts["copies"] += us
    else:
        parts["other"] += us
per_update = {k: v / 1e6 / spec["profiled"] for k, v in parts.items()}
print("UPDATE_PROFILE " + json.dumps({"median_s": statistics.median(times), "profiled_s_per_update": per_update,
      "flops_per_update": flops, "load_avg": list(os.getloadavg())}))
"""


def run_child(
    compiled: bool, threads: int, fill: int, warmup: int, updates: int, profiled: int, path: str | None = None
) -> dict[str, Any]:
    """One child of ``mode``; ``path``: run that checkout instead (eager, timed only: ``profiled`` is ignored)."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "UPDATE_PROFILE_THREADS": str(threads)}
    if path is not None:
        env["PYTHONPATH"], compiled, profiled = path, False, 0
    env.setdefault("MUJOCO_GL", "egl")
    env["SB3_TAD_COMPILE"] = "1" if compiled else "0"
    spec = {"fill": fill, "warmup": warmup, "updates": updates, "profiled": profiled, "count_flops": not compiled and path is None}
    env["UPDATE_PROFILE_SPEC"] = json.dumps(spec)
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, cwd=path, capture_output=True, text=True, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("UPDATE_PROFILE ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"the {'compiled' if compiled else 'eager'} child failed:\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("UPDATE_PROFILE ") :])


def summarise(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    """Per mode: the median over rounds of the unprofiled medians and of each profiled part; per round, the floor
    (the unprofiled median times the profiled share of the products) and, with a reference, its median over that
    floor (both children of one round saw about the same load)."""
    out: dict[str, Any] = {}
    for mode in ("eager", "compiled"):
        runs = [r[mode] for r in rounds if mode in r]
        if not runs:
            continue
        floors, vs_ref = [], []
        for r in rounds:
            if mode not in r:
                continue
            parts = r[mode]["profiled_s_per_update"]
            floor = r[mode]["median_s"] * parts["gemm"] / sum(parts.values())
            floors.append(floor)
            if "reference" in r:
                vs_ref.append(r["reference"]["median_s"] / floor)
        parts = {k: statistics.median(x["profiled_s_per_update"][k] for x in runs) for k in runs[0]["profiled_s_per_update"]}
        out[mode] = {
            "median_s": statistics.median(x["median_s"] for x in runs),
            "profiled_s_per_update": parts,
            "gemm_share": parts["gemm"] / sum(parts.values()),
            "floor_s": statistics.median(floors),
            "headroom": statistics.median(x["median_s"] / f for x, f in zip(runs, floors)),
            "reference_over_floor": statistics.median(vs_ref) if vs_ref else None,
        }
    refs = [r["reference"]["median_s"] for r in rounds if "reference" in r]
    if refs:
        out["reference_median_s"] = statistics.median(refs)
        out["reference_over_mode"] = {
            mode: statistics.median(r["reference"]["median_s"] / r[mode]["median_s"] for r in rounds if mode in r)
            for mode in ("eager", "compiled") if mode in out
        }
    return out


def markdown(results: dict[str, Any]) -> str:
    flops, summary = results["flops_per_update"], results["summary"]
    ref = results.get("reference_commit")
    lines = [
        f"{results['threads']} torch thread(s), the class defaults (TadCheetahSpeed-v0, state); {len(results['rounds'])} "
        f"round(s), one child per mode each (order rotated), {results['updates']} timed and {results['profiled']} "
        f"profiled updates per child after {results['warmup']} warm-up; {flops / 1e9:.2f} GFLOP of matrix products per "
        f"update; load average {results['load_avg_start'][0]:.2f} at start, {results['load_avg_end'][0]:.2f} at end; "
        f"{results['started_utc']} - {results['finished_utc']}. Medians over rounds; ratios are medians of per-round ratios.",
        "",
        "| mode | s/update (unprofiled) | profiled s/update: products / compiled kernels / copies / other | products' "
        "share | products' rate (GFLOP/s) | floor: products only (s) | most speed-up left at this model |"
        + (f" {ref} / mode (now / at the floor) |" if ref else ""),
        "|---|---|---|---|---|---|---|" + ("---|" if ref else ""),
    ]
    if ref:
        lines.append(f"| {ref}, eager | {summary['reference_median_s']:.3f} | (timed only) | | | | | 1.00x |")
    for mode in ("eager", "compiled"):
        if mode not in summary:
            continue
        m = summary[mode]
        p = m["profiled_s_per_update"]
        row = (
            f"| {mode} | {m['median_s']:.3f} | {p['gemm']:.3f} / {p['compiled_kernels']:.3f} / {p['copies']:.3f} / "
            f"{p['other']:.3f} | {m['gemm_share']:.0%} | {flops / p['gemm'] / 1e9:.0f} | {m['floor_s']:.3f} | "
            f"{m['headroom']:.2f}x |"
        )
        if ref:
            row += f" {summary['reference_over_mode'][mode]:.2f}x / {m['reference_over_floor']:.2f}x |"
        lines.append(row)
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=3, help="rounds of one child per mode, the order rotated")
    parser.add_argument("--fill", type=int, default=1000, help="random-action env steps before the first update")
    parser.add_argument("--warmup", type=int, default=4)
    parser.add_argument("--updates", type=int, default=15)
    parser.add_argument("--profiled", type=int, default=5)
    parser.add_argument("--no-compiled", action="store_true", help="the eager child only (a quick look)")
    parser.add_argument("--reference", default=None, help="a checkout to time eagerly beside (e.g. d4c46bc's worktree)")
    parser.add_argument("--out", default=None, help="JSON path (a .md beside it)")
    args = parser.parse_args(argv)
    results: dict[str, Any] = {
        "threads": args.threads, "fill": args.fill, "warmup": args.warmup, "updates": args.updates,
        "profiled": args.profiled, "load_avg_start": list(os.getloadavg()),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }  # fmt: skip
    children = ["eager"] + ([] if args.no_compiled else ["compiled"])
    ref_path = str(Path(args.reference).resolve()) if args.reference else None
    if ref_path is not None:
        children.insert(0, "reference")
        results["reference_commit"] = git_commit(ref_path) or ref_path
    rounds = []
    for k in range(args.rounds):
        order = children[k % len(children) :] + children[: k % len(children)]
        rounds.append({
            name: run_child(name == "compiled", args.threads, args.fill, args.warmup, args.updates, args.profiled,
                            ref_path if name == "reference" else None)
            for name in order
        })  # fmt: skip
    results["rounds"] = rounds
    results["flops_per_update"] = rounds[0]["eager"]["flops_per_update"]  # the compiled graphs run the same products
    results["summary"] = summarise(rounds)
    results["load_avg_end"] = list(os.getloadavg())
    results["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    text = markdown(results)
    print(text)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=1) + "\n")
        out.with_suffix(".md").write_text(text)
    return results


if __name__ == "__main__":
    main()
