"""Eager vs ``torch.compile`` (policy kwarg ``compile=True``): seconds per update, interleaved in one process.

For each config (``b_cpu_default``: the class defaults; ``a_dreamer_pytorch``: dreamer-pytorch's sizes, as in
:mod:`benchmarks.throughput`) and each thread count, one child process builds one model with compiling on, runs a
cold first compiled update (its time, minus the median eager update, is the compile time), then alternates eager
and compiled updates on the same model (``WorldModel.use_compile`` and ``RSSM.use_compile`` toggled between
updates, so both variants see the same weights, data and machine load) and reports medians and their ratio.
The children share one inductor cache (``TORCHINDUCTOR_CACHE_DIR``, a fresh folder unless ``--cache-dir``): the first
child compiles cold, and ``--second-process`` runs the first config again afterwards to show the cache's effect.

Usage::

    MUJOCO_GL=egl python -m benchmarks.compile_speed --out benchmarks/results/compile_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")


def _set_compile(model: Any, on: bool) -> None:
    wm = model.policy.world_model
    wm.use_compile = on
    wm.rssm.use_compile = on


def child(config: str, threads: int, pairs: int, warmup: int) -> dict[str, Any]:
    """One process: cold compile, then ``pairs`` interleaved eager/compiled updates."""
    import torch as th

    from benchmarks.throughput import build_model, update_configs

    th.set_num_threads(threads)
    cfg = update_configs()[config]
    os.environ.pop("SB3_TAD_COMPILE", None)
    t0 = time.perf_counter()
    # built eager (its fill may end with one update), then switched as policy_kwargs compile=True would have set it
    model = build_model(cfg, max(4 * cfg["seq_len"], 40))
    build_s = time.perf_counter() - t0
    batch = cfg["batch_size"]

    def update(on: bool) -> float:
        _set_compile(model, on)
        t0 = time.perf_counter()
        model.train(gradient_steps=1, batch_size=batch)
        return time.perf_counter() - t0

    eager_warm = [update(False) for _ in range(warmup)]
    first_compiled = update(True)  # compiles the filtering loop and the rollout (forward and backward)
    second_compiled = update(True)
    from sb3_tad.nets import failed_regions

    if failed_regions(model.policy.world_model) or failed_regions(model.policy.world_model.rssm):
        raise RuntimeError("compiling failed (see the warning above); nothing to compare")
    eager, compiled, order = [], [], []
    for i in range(pairs):
        first = i % 2 == 0  # alternate which variant goes first in a pair
        for on in ((False, True) if first else (True, False)):
            (compiled if on else eager).append(update(on))
        order.append("eager-first" if first else "compiled-first")
    e, c = statistics.median(eager), statistics.median(compiled)
    return {
        "config": config,
        "threads": threads,
        "pairs": pairs,
        "eager_s": e,
        "compiled_s": c,
        "ratio_eager_over_compiled": e / c,
        "eager_p10_p90": [float(x) for x in _quantiles(eager)],
        "compiled_p10_p90": [float(x) for x in _quantiles(compiled)],
        "first_compiled_update_s": first_compiled,
        "second_compiled_update_s": second_compiled,
        "compile_s": first_compiled - statistics.median(eager_warm + eager),
        "build_and_fill_s": build_s,
        "eager_warmup_s": eager_warm,
        "load_avg": list(os.getloadavg()),
    }


def _quantiles(values: list[float]) -> tuple[float, float]:
    import numpy as np

    q = np.quantile(values, [0.1, 0.9])
    return float(q[0]), float(q[1])


def run_children(jobs: Sequence[tuple[str, int, int]], cache_dir: str, warmup: int) -> list[dict[str, Any]]:
    results = []
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache_dir}
    env.pop("SB3_TAD_COMPILE", None)
    for config, threads, pairs in jobs:
        env["OMP_NUM_THREADS"] = str(threads)
        cmd = [sys.executable, "-m", "benchmarks.compile_speed", "--child", config, str(threads), str(pairs), str(warmup)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1]
        result = json.loads(line)
        result["process_s"] = time.perf_counter() - t0
        print(json.dumps(result), flush=True)
        results.append(result)
    return results


def markdown(results: dict[str, Any]) -> str:
    lines = [
        f"Load average {results['load_avg_start'][0]:.2f} at start, {results['load_avg_end'][0]:.2f} at end; "
        f"torch {results['torch']}; inductor cache {'fresh' if results['fresh_cache'] else 'given'}.",
        "",
        "| config | threads | eager s/update | compiled s/update | eager / compiled | compile s (first update - eager) | pairs | process |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results["runs"]:
        lines.append(
            f"| {r['config']} | {r['threads']} | {r['eager_s']:.3f} | {r['compiled_s']:.3f} | "
            f"{r['ratio_eager_over_compiled']:.2f}x | {r['compile_s']:.1f} | {r['pairs']} | {r.get('label', '')} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any] | None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--child", nargs=4, default=None, metavar=("CONFIG", "THREADS", "PAIRS", "WARMUP"), help=argparse.SUPPRESS)
    parser.add_argument("--out", default="benchmarks/results/compile_speed.json", help="JSON path (a .md table is written next to it)")
    parser.add_argument("--pairs", type=int, default=20, help="interleaved eager/compiled pairs at the defaults")
    parser.add_argument("--pairs-a", type=int, default=4, help="pairs at dreamer-pytorch's sizes (0: skip)")
    parser.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--cache-dir", default=None, help="inductor cache (default: a fresh temporary folder)")
    parser.add_argument("--second-process", action="store_true", help="rerun the first job in a new process (warm cache)")
    args = parser.parse_args(argv)
    if args.child:
        config, threads, pairs, warmup = args.child
        print(json.dumps(child(config, int(threads), int(pairs), int(warmup))), flush=True)
        return None

    import torch as th

    cache = args.cache_dir or tempfile.mkdtemp(prefix="sb3_tad_inductor_")
    # more than one thread on this busy 2-core machine is slow and noisy for both variants: half the pairs
    jobs = [("b_cpu_default", t, args.pairs if t == 1 else max(args.pairs // 2, 1)) for t in args.threads]
    if args.pairs_a > 0:
        jobs.append(("a_dreamer_pytorch", 1, args.pairs_a))
    results: dict[str, Any] = {
        "command": " ".join([Path(sys.executable).name, "-m", "benchmarks.compile_speed", *(sys.argv[1:] if argv is None else argv)]),
        "torch": th.__version__,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "load_avg_start": list(os.getloadavg()),
        "fresh_cache": args.cache_dir is None,
    }
    runs = run_children(jobs, cache, args.warmup)
    for r, label in zip(runs, ["cold cache" if args.cache_dir is None else "given cache"] + ["cache of earlier processes"] * len(runs)):
        r["label"] = label
    if args.second_process:
        again = run_children(jobs[:1], cache, args.warmup)
        again[0]["label"] = "second process, warm cache"
        runs += again
    results["runs"] = runs
    results["load_avg_end"] = list(os.getloadavg())
    results["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    table = markdown(results)
    results["markdown"] = table
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2))
    path.with_suffix(".md").write_text(table + "\n")
    print(table)
    return results


if __name__ == "__main__":
    main()
