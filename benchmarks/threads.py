"""Torch thread count against a busy neighbour: a short TAD learn with 1 and 2 threads, alone and loaded.

Each configuration runs in its own Python process (``torch.set_num_threads`` and ``OMP_NUM_THREADS`` set to the
thread count before torch starts its pool): ``TAD`` on ``TadCheetahSpeed-v0`` (state) for ``--steps`` env steps
with ``learning_starts=--learning-starts``, the rest at the class defaults. *loaded* runs one busy-loop Python
process beside it for the whole run, the situation of a shared 2-core machine. The table reports env steps per
second of the whole ``learn`` call (random warm-up steps included)::

    MUJOCO_GL=egl python -m benchmarks.threads --out benchmarks/results/threads.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

_CHILD = """
import json, sys, time
import torch
torch.set_num_threads({threads})
import tad_envs
from sb3_tad import TAD
model = TAD("TadCheetahSpeed-v0", learning_starts={learning_starts}, seed=0)
start = time.perf_counter()
model.learn({steps})
wall = time.perf_counter() - start
print(json.dumps({{"threads": torch.get_num_threads(), "wall_s": wall, "fps": {steps} / wall, "updates": model._n_updates}}))
"""

_BUSY = "while True:\n    pass\n"


def run_one(threads: int, loaded: bool, steps: int, learning_starts: int) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    neighbour = subprocess.Popen([sys.executable, "-c", _BUSY]) if loaded else None
    try:
        time.sleep(0.5 if loaded else 0.0)
        out = subprocess.run(
            [sys.executable, "-c", _CHILD.format(threads=threads, steps=steps, learning_starts=learning_starts)],
            env=env, capture_output=True, text=True, check=True,
        )
    finally:
        if neighbour is not None:
            neighbour.kill()
            neighbour.wait()
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row.update(loaded=loaded, steps=steps, learning_starts=learning_starts, load_average_1min=os.getloadavg()[0])
    return row


def markdown_table(rows: list[dict]) -> str:
    """One line per run; the 1-min load average (read when the run ended) says what else was running."""
    lines = [
        "| neighbour | torch threads | env steps / s | wall s | updates | 1-min load at the end |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        load = "+1 busy-loop process" if r["loaded"] else "none added"
        end_load = f"{r['load_average_1min']:.1f}" if "load_average_1min" in r else "not recorded"
        lines.append(f"| {load} | {r['threads']} | {r['fps']:.0f} | {r['wall_s']:.1f} | {r['updates']} | {end_load} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--learning-starts", type=int, default=500)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--out", type=Path, default=None, help="write the rows (JSON) here, and a .md table beside it")
    args = parser.parse_args(argv)
    rows = []
    for loaded in (False, True):
        for threads in args.threads:
            rows.append(run_one(threads, loaded, args.steps, args.learning_starts))
            print(json.dumps(rows[-1]), flush=True)
    table = markdown_table(rows)
    print(table)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"cpu_count": os.cpu_count(), "rows": rows}, indent=1))
        args.out.with_suffix(".md").write_text(table + "\n")
    return rows


if __name__ == "__main__":
    main()
