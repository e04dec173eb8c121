"""Seconds per update at the class defaults, several code versions side by side, in alternating processes.

Each *variant* is a checkout of this package (a git worktree: the issue's reference d4c46bc, main, this tree) with
optional ``policy_kwargs`` and environment variables (``SB3_TAD_COMPILE=1`` for the compiled path). One *round* runs
one child process per variant, the order rotated from round to round; a child builds ``TAD("MultiInputPolicy",
"TadCheetahSpeed-v0")`` with the class defaults (only ``learning_starts`` set, and its ``policy_kwargs``), fills the
replay with random actions, runs ``--warmup`` updates and times ``--updates`` more, and reports their median. The
ratio of two variants is the median over rounds of the ratio of their per-round medians, so both saw about the same
machine load; the load average is recorded per child. ``--learn-steps N`` then has each child time ``learn`` over N
more env steps (acting, env steps and the updates of the variant's ``train_freq``): env steps per second end to end.
Children only use the public constructor, so a checkout from before the grouped settings (flat arguments) works too.

Usage::

    git worktree add --detach /tmp/base d4c46bc
    MUJOCO_GL=egl python -m benchmarks.update_speed --rounds 6 --threads 1 \\
        --variant d4c46bc=/tmp/base --variant main=/path/to/main --variant speed=. \\
        --variant 'speed_fbgrad=.:{"reward_feedback_grad": true}' --out benchmarks/results/update_speed.json

A variant is ``NAME=PATH[:POLICY_KWARGS_JSON][@ENV=VALUE,...]``; a ``"tad_kwargs"`` entry of the JSON goes to the
``TAD`` constructor instead (``{"tad_kwargs": {"reward_input": "gru"}}``: the route of d4c46bc's defaults).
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

CHILD = r"""
import json, os, statistics, sys, time, warnings
import torch as th
th.set_num_threads(int(os.environ["UPDATE_SPEED_THREADS"]))
warnings.simplefilter("ignore")
import tad_envs  # noqa: F401
from sb3_tad import TAD
spec = json.loads(os.environ["UPDATE_SPEED_SPEC"])
policy_kwargs = dict(spec["policy_kwargs"])
tad_kwargs = policy_kwargs.pop("tad_kwargs", {})
t0 = time.perf_counter()
model = TAD("MultiInputPolicy", "TadCheetahSpeed-v0", learning_starts=spec["fill"], seed=0, device="cpu", **tad_kwargs,
            **({"policy_kwargs": policy_kwargs} if policy_kwargs else {}))
model.learn(spec["fill"])
build_s = time.perf_counter() - t0
def update():
    t = time.perf_counter()
    model.train(gradient_steps=1, batch_size=model.batch_size)
    return time.perf_counter() - t
warm = [update() for _ in range(spec["warmup"])]  # the first pays the compile of a compiled variant
times = [update() for _ in range(spec["updates"])]
fps = None
if spec["learn_steps"]:  # end to end: acting, env steps and updates at the variant's train_freq
    t = time.perf_counter()
    model.learn(spec["learn_steps"], reset_num_timesteps=False)
    fps = spec["learn_steps"] / (time.perf_counter() - t)
print("UPDATE_SPEED " + json.dumps({"median_s": statistics.median(times), "times": times, "warmup_s": warm,
      "env_steps_per_s": fps, "build_s": build_s, "load_avg": list(os.getloadavg()), "torch_threads": th.get_num_threads()}))
"""


def parse_variant(text: str) -> dict[str, Any]:
    name, _, rest = text.partition("=")
    env: dict[str, str] = {}
    if "@" in rest:
        rest, _, env_text = rest.rpartition("@")
        env = dict(item.split("=", 1) for item in env_text.split(",") if item)
    path, _, kwargs = rest.partition(":")
    return {"name": name, "path": str(Path(path).resolve()), "policy_kwargs": json.loads(kwargs) if kwargs else {}, "env": env}


def run_child(variant: dict[str, Any], threads: int, fill: int, warmup: int, updates: int, learn_steps: int = 0) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": variant["path"], "OMP_NUM_THREADS": str(threads), "UPDATE_SPEED_THREADS": str(threads)}
    env.setdefault("MUJOCO_GL", "egl")
    env.pop("SB3_TAD_COMPILE", None)
    env.update(variant["env"])
    spec = {"fill": fill, "warmup": warmup, "updates": updates, "learn_steps": learn_steps, "policy_kwargs": variant["policy_kwargs"]}
    env["UPDATE_SPEED_SPEC"] = json.dumps(spec)
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, cwd=variant["path"], capture_output=True, text=True, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("UPDATE_SPEED ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"variant {variant['name']} failed:\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("UPDATE_SPEED ") :])


def git_commit(path: str) -> str:
    out = subprocess.run(["git", "-C", path, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False)
    dirty = subprocess.run(["git", "-C", path, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, check=False)
    return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def markdown(results: dict[str, Any]) -> str:
    ref = results["reference"]
    e2e = bool(results.get("learn_steps"))
    lines = [
        f"{results['threads']} torch thread(s); {results['rounds']} rounds x {results['updates']} timed updates per child "
        f"({results['warmup']} warm-up); load average {results['load_avg_start'][0]:.2f} at start, "
        f"{results['load_avg_end'][0]:.2f} at end (1-min); {results['started_utc']} - {results['finished_utc']}.",
        "",
        f"| variant | commit | policy_kwargs / env | s/update (median of round medians, min-max) | {ref} / variant (median of per-round ratios) |"
        + (f" env steps/s over learn({results['learn_steps']}) (median) | variant / {ref} |" if e2e else ""),
        "|---|---|---|---|---|" + ("---|---|" if e2e else ""),
    ]
    for v in results["variants"]:
        s = v["round_medians"]
        extra = ", ".join([json.dumps(v["policy_kwargs"])] * bool(v["policy_kwargs"]) + [f"{k}={x}" for k, x in v["env"].items()])
        lines.append(
            f"| {v['name']} | {v['commit']} | {extra or 'defaults'} | {statistics.median(s):.3f} ({min(s):.3f}-{max(s):.3f}) "
            f"| {v['ratio_vs_reference']:.2f}x |"
            + (f" {statistics.median(v['round_fps']):.1f} | {v['fps_ratio_vs_reference']:.2f}x |" if e2e else "")
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--variant", action="append", required=True, help="NAME=PATH[:POLICY_KWARGS_JSON][@ENV=VALUE,...]")
    parser.add_argument("--reference", default=None, help="variant the ratios divide (default: the first)")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--fill", type=int, default=1000, help="random-action steps before the first update")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--updates", type=int, default=15)
    parser.add_argument("--learn-steps", type=int, default=0, help="then time learn() over this many env steps (end to end)")
    parser.add_argument("--out", default="benchmarks/results/update_speed.json", help="JSON path (a .md table is written next to it)")
    args = parser.parse_args(argv)
    variants = [parse_variant(v) for v in args.variant]
    for v in variants:
        v["commit"] = git_commit(v["path"])
        v["round_medians"], v["round_fps"], v["children"] = [], [], []
    reference = args.reference or variants[0]["name"]
    results: dict[str, Any] = {
        "command": " ".join(["python -m benchmarks.update_speed", *(sys.argv[1:] if argv is None else argv)]),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "load_avg_start": list(os.getloadavg()),
        "threads": args.threads, "rounds": args.rounds, "updates": args.updates, "warmup": args.warmup, "fill": args.fill,
        "learn_steps": args.learn_steps, "reference": reference,
    }  # fmt: skip
    for r in range(args.rounds):
        k = r % len(variants)
        for v in variants[k:] + variants[:k]:  # rotate which variant goes first
            out = run_child(v, args.threads, args.fill, args.warmup, args.updates, args.learn_steps)
            v["round_medians"].append(out["median_s"])
            if out["env_steps_per_s"] is not None:
                v["round_fps"].append(out["env_steps_per_s"])
            v["children"].append(out)
            fps = "" if out["env_steps_per_s"] is None else f", {out['env_steps_per_s']:.1f} env steps/s"
            print(f"round {r} {v['name']}: {out['median_s']:.4f} s/update{fps}, load {out['load_avg'][0]:.2f}", flush=True)
    ref = next(v for v in variants if v["name"] == reference)
    for v in variants:
        v["ratio_vs_reference"] = statistics.median(a / b for a, b in zip(ref["round_medians"], v["round_medians"]))
        if args.learn_steps:
            v["fps_ratio_vs_reference"] = statistics.median(b / a for a, b in zip(ref["round_fps"], v["round_fps"]))
    results["variants"] = variants
    results["load_avg_end"] = list(os.getloadavg())
    results["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    results["markdown"] = markdown(results)
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=1))
    path.with_suffix(".md").write_text(results["markdown"])
    print(results["markdown"])
    return results


if __name__ == "__main__":
    main()
