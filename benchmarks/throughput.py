"""CPU throughput of TAD: update cost (time split, FLOP/s vs. a matmul reference), acting, env steps/s, memory.

Every number comes from this process, on this machine, in one run, so the FLOP/s can be read as a fraction of what
the same machine does on the same matrix shapes at the same moment:

* **update**: ``model.train(gradient_steps=1, batch_size=B)`` of a :class:`sb3_tad.TAD` built through its public
  constructor on ``TadCheetahSpeed-v0`` (the buffer filled by ``learn`` with random actions), timed after warm-up.
  The split into world model / actor / critic / replay sampling comes from wrapping the algorithm's component
  methods and the optimisers' ``zero_grad`` (time stamps; nothing in ``sb3_tad`` is edited). FLOPs are
  ``torch.utils.flop_counter.FlopCounterMode`` over one update (matrix products and convolutions, forward and backward).
* **reference**: every FLOP-carrying op the update dispatches (``mm``/``addmm``/``bmm``/convolutions and their
  backward, recorded with their exact shapes and strides) replayed alone on random tensors; the reference rate is
  their FLOPs over the sum of their isolated times. ``update / reference`` is then the share of the machine's
  attainable rate at those shapes that the update reaches (1.0: nothing but the GEMMs costs time). A square
  ``1024^3`` matmul is reported as the machine's peak for scale.
* **acting**: milliseconds per ``policy.predict`` call with the recurrent state, ``n_envs`` 1 and 8.
* **env steps/s** of the suite's main ids (random actions, resets included).
* **memory**: the replay buffer's ``bytes_per_step`` / ``nbytes`` (state at 1M rows; pixels extrapolated) and the
  process's peak RSS.

Usage::

    python -m benchmarks.throughput [--quick] [--out benchmarks/results/throughput.json]
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# Pixels render through MuJoCo's EGL backend (software rendering on a machine without a GPU); set before mujoco loads,
# and only when run as a script, so importing this module (the smoke test) leaves the caller's GL choice alone.
if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from torch.utils._python_dispatch import TorchDispatchMode  # noqa: E402
from torch.utils._pytree import tree_map  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode, flop_registry  # noqa: E402

import tad_envs  # noqa: E402, F401  (registers the ids)
from sb3_tad import TAD  # noqa: E402
from sb3_tad.behavior import BehaviorConfig  # noqa: E402
from sb3_tad.buffers import TaskSequenceReplayBuffer  # noqa: E402

SCHEMA_VERSION = 1
MAIN_ENV = "TadCheetahSpeed-v0"
STATE_ENV_IDS = ("TadCheetahSpeed-v0", "TadWalkerSpeed-v0", "TadPendulumAngle-v0", "TadHalfCheetahVel-v0", "TadHumanoidDirec2D-v0")


def _tad_default(name: str) -> Any:
    """A default of ``TAD.__init__`` (read, not copied, so the preset tracks the algorithm's defaults)."""
    return inspect.signature(TAD.__init__).parameters[name].default


def _policy_default(name: str) -> Any:
    from sb3_tad.policies import TADPolicy

    return inspect.signature(TADPolicy.__init__).parameters[name].default


def update_configs(tiny: bool = False) -> dict[str, dict[str, Any]]:
    """The update configurations: (a) dreamer-pytorch's sizes, (b) the CPU default preset, (c) pixels at 64x64,
    and the ``lever_*`` configs (a with one change towards b; run with ``levers=True``).

    ``tiny`` shrinks every size (for the smoke test); the keys and structure stay the same.
    """
    cpu = dict(
        policy_kwargs={},
        batch_size=_tad_default("batch_size"),
        seq_len=_tad_default("seq_len"),
        imagination_horizon=BehaviorConfig.imagination_horizon,  # the dataclass's defaults, read, not copied
        imagination_batch=BehaviorConfig.imagination_batch,
    )
    configs = {
        # dreamer-pytorch: belief 200, state 30, hidden 200, embedding 1024, batch 50 x chunk 50, horizon 15 from
        # all B*T states.
        "a_dreamer_pytorch": dict(
            env_kwargs={},
            policy_kwargs=dict(deter_size=200, stoch_size=30, hidden_size=200, embed_size=1024),
            batch_size=50,
            seq_len=50,
            imagination_horizon=15,
            imagination_batch=50 * 50,
        ),
        "b_cpu_default": dict(env_kwargs={}, **cpu),
        "c_pixels_cpu_default": dict(env_kwargs={"obs_type": "pixels"}, **cpu),
    }
    # Levers: dreamer-pytorch's setting with one thing changed towards the CPU preset, to attribute the saving.
    a = configs["a_dreamer_pytorch"]
    configs["lever_a_imagine_256_starts"] = {**a, "imagination_batch": 256}
    configs["lever_a_width_128"] = {**a, "policy_kwargs": dict(deter_size=128, stoch_size=32, hidden_size=128, embed_size=1024)}
    configs["lever_a_embed_200"] = {**a, "policy_kwargs": dict(deter_size=200, stoch_size=30, hidden_size=200)}
    configs["lever_a_batch_16x32"] = {**a, "batch_size": 16, "seq_len": 32, "imagination_batch": 16 * 32}
    if tiny:
        for cfg in configs.values():
            cfg["policy_kwargs"] = dict(deter_size=8, stoch_size=4, hidden_size=8, cnn_depth=2)
            cfg.update(batch_size=2, seq_len=4, imagination_horizon=3, imagination_batch=4)
    return configs


# ----------------------------------------------------------------------------- instrumentation
class UpdateProbe:
    """Time stamps (and running FLOP totals) inside ``TAD.train``, from the marks of ``TAD.update_probe``.

    An update marks ``"world_model"`` (its model step starts), ``"actor"`` (imagination and the actor's step),
    ``"critic"`` (the critic's loss and step, the target critic) and ``"end"``.
    """

    def __init__(self, model: TAD) -> None:
        self.model = model
        self.flops: Callable[[], int] = lambda: 0
        self.marks: dict[str, tuple[float, int]] = {}
        model.update_probe = self._mark

    def _mark(self, name: str) -> None:
        self.marks[name] = (time.perf_counter(), self.flops())

    def run(self, batch_size: int) -> dict[str, float]:
        """One update; returns seconds (and FLOPs, when a counter is attached) of each part."""
        self.marks.clear()
        t0, f0 = time.perf_counter(), self.flops()
        self.model.train(gradient_steps=1, batch_size=batch_size)
        t1, f1 = time.perf_counter(), self.flops()
        m = self.marks
        missing = {"world_model", "actor", "critic", "end"} - set(m)
        if missing:
            raise RuntimeError(f"TAD.train did not run the expected components (missing marks {sorted(missing)})")

        def span(a: str, b: str, k: int) -> float:
            return m[b][k] - m[a][k]

        out = {}
        for k, unit in ((0, "s"), (1, "flops")):
            total = (t1 - t0) if k == 0 else (f1 - f0)
            wm, actor, critic = span("world_model", "actor", k), span("actor", "critic", k), span("critic", "end", k)
            out[f"total_{unit}"] = total
            out[f"world_model_{unit}"] = wm
            out[f"actor_{unit}"] = actor
            out[f"critic_{unit}"] = critic
            out[f"other_{unit}"] = total - wm - actor - critic  # replay sampling, logging
        return out


@dataclass(frozen=True)
class TensorMeta:
    """Shape, strides and dtype of a recorded tensor argument (a dataclass, so pytrees keep it as a leaf)."""

    shape: tuple[int, ...]
    stride: tuple[int, ...]
    dtype: th.dtype


class GemmRecorder(TorchDispatchMode):
    """Records every FLOP-carrying op (the ones ``FlopCounterMode`` counts) with its exact argument layout."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: dict[str, dict[str, Any]] = {}

    @staticmethod
    def _meta(x: Any) -> Any:
        if isinstance(x, th.Tensor):
            return TensorMeta(tuple(x.shape), tuple(x.stride()), x.dtype)
        return x

    def __torch_dispatch__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        kwargs = kwargs or {}
        if func.overloadpacket in flop_registry:
            margs, mkwargs = tree_map(self._meta, args), tree_map(self._meta, kwargs)
            key = f"{func}|{margs}|{mkwargs}"
            entry = self.calls.setdefault(key, {"func": func, "args": margs, "kwargs": mkwargs, "count": 0})
            entry["count"] += 1
        return func(*args, **kwargs)


def _materialise(meta: Any) -> Any:
    if isinstance(meta, TensorMeta):
        shape, stride, dtype = meta.shape, meta.stride, meta.dtype
        size = 1 + sum((s - 1) * st for s, st in zip(shape, stride)) if all(shape) else 0
        base = th.randn(max(size, 1), dtype=dtype) if dtype.is_floating_point else th.zeros(max(size, 1), dtype=dtype)
        return base.as_strided(shape, stride)
    return meta


def _time_call(fn: Callable[[], Any], min_time: float, min_reps: int) -> float:
    """Median seconds of ``fn`` over batches lasting at least ``min_time`` in total."""
    fn()  # warm-up (allocations, kernel selection)
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < min_reps or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if len(times) >= 10_000:
            break
    return statistics.median(times)


def reference_rate(calls: dict[str, dict[str, Any]], min_time: float) -> dict[str, Any]:
    """Replay each recorded op alone; FLOPs over the sum of isolated times (count-weighted)."""
    total_flops, total_time, shapes = 0, 0.0, []
    for entry in calls.values():
        func, count = entry["func"], entry["count"]
        args = tree_map(_materialise, entry["args"])
        kwargs = tree_map(_materialise, entry["kwargs"])
        with FlopCounterMode(display=False) as counter:
            func(*args, **kwargs)
        flops = counter.get_total_flops()
        seconds = _time_call(lambda: func(*args, **kwargs), min_time, 3)
        total_flops += count * flops
        total_time += count * seconds
        tensor_shapes = [list(a.shape) for a in entry["args"] if isinstance(a, TensorMeta)]
        shapes.append({"op": str(func), "shapes": tensor_shapes, "count": count, "flops": flops, "seconds": seconds})
    shapes.sort(key=lambda s: -s["count"] * s["seconds"])
    return {
        "flops": int(total_flops),
        "seconds": total_time,
        "gflops_per_s": total_flops / total_time / 1e9 if total_time > 0 else float("nan"),
        "n_distinct_ops": len(shapes),
        "n_calls": int(sum(s["count"] for s in shapes)),
        "top_ops": shapes[:8],  # the ops that take most of the reference time
    }


def square_matmul_gflops(n: int = 1024, min_time: float = 1.0) -> float:
    """GFLOP/s of one ``n x n x n`` float32 ``torch.mm``: the machine's dense peak for scale."""
    a, b = th.randn(n, n), th.randn(n, n)
    out = th.empty(n, n)
    seconds = _time_call(lambda: th.mm(a, b, out=out), min_time, 3)
    return 2 * n**3 / seconds / 1e9


# ----------------------------------------------------------------------------- benchmarks
def _peak_rss_mb() -> float:
    # ru_maxrss is in KiB on Linux, bytes on macOS
    scale = 1.0 if sys.platform == "darwin" else 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale / 2**20


def build_model(cfg: dict[str, Any], fill_steps: int, seed: int = 0) -> TAD:
    """A TAD through its public constructor, its buffer filled with ``fill_steps`` random-action steps."""
    env = gym.make(MAIN_ENV, **cfg["env_kwargs"])
    model = TAD(
        "MultiInputPolicy",
        env,
        batch_size=cfg["batch_size"],
        seq_len=cfg["seq_len"],
        behavior_kwargs=dict(imagination_horizon=cfg["imagination_horizon"], imagination_batch=cfg["imagination_batch"]),
        learning_starts=fill_steps,
        buffer_size=max(10 * fill_steps, 10_000),
        # eager unless the config asks (the FLOP counter and the GEMM recorder dispatch per op; compiled vs eager
        # is benchmarks/compile_speed.py)
        policy_kwargs={"compile": False, **cfg["policy_kwargs"]},
        seed=seed,
        device="cpu",
    )
    model.learn(total_timesteps=fill_steps)  # num_timesteps == learning_starts: collection only, no update
    return model


def bench_update(name: str, cfg: dict[str, Any], warmup: int, reps: int, fill_steps: int, ref_min_time: float) -> dict[str, Any]:
    """Seconds per update (median, spread), its split, FLOPs, and the reference rate at the update's shapes."""
    t_build = time.perf_counter()
    model = build_model(cfg, fill_steps)
    build_s = time.perf_counter() - t_build
    probe = UpdateProbe(model)
    for _ in range(warmup):
        probe.run(cfg["batch_size"])
    runs = [probe.run(cfg["batch_size"]) for _ in range(reps)]

    counter = FlopCounterMode(display=False)
    with counter:
        probe.flops = counter.get_total_flops
        flop_run = probe.run(cfg["batch_size"])
    probe.flops = lambda: 0
    recorder = GemmRecorder()
    with recorder:
        probe.run(cfg["batch_size"])
    ref = reference_rate(recorder.calls, ref_min_time)

    def stats(key: str) -> dict[str, float]:
        values = [r[key] for r in runs]
        q = np.quantile(values, [0.1, 0.5, 0.9])
        return {"median": float(q[1]), "p10": float(q[0]), "p90": float(q[2]), "min": float(min(values)), "max": float(max(values))}

    median_s = stats("total_s")["median"]
    flops = int(flop_run["total_flops"])
    achieved = flops / median_s / 1e9
    parts = {"world_model": model.policy.world_model, "actor": model.policy.behavior.actor, "critic": model.policy.behavior.critic}
    n_params = {part: int(sum(p.numel() for p in module.parameters())) for part, module in parts.items()}
    result = {
        "config": {k: v for k, v in cfg.items()},
        "env_id": MAIN_ENV,
        "fill_steps": fill_steps,
        "build_and_fill_s": build_s,
        "warmup": warmup,
        "reps": reps,
        "seconds": {part: stats(f"{part}_s") for part in ("total", "world_model", "actor", "critic", "other")},
        "gflop": {part: flop_run[f"{part}_flops"] / 1e9 for part in ("total", "world_model", "actor", "critic", "other")},
        "achieved_gflops_per_s": achieved,
        "reference": ref,
        "fraction_of_reference": achieved / ref["gflops_per_s"],
        "n_params": n_params,
        "peak_rss_mb_after": _peak_rss_mb(),
    }
    model.env.close()
    return result


def _obs_batch(space: gym.spaces.Dict, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    out = {}
    for key, sub in space.spaces.items():
        if np.issubdtype(sub.dtype, np.integer):
            out[key] = rng.integers(0, 256, size=(n, *sub.shape)).astype(sub.dtype)
        else:
            out[key] = rng.standard_normal((n, *sub.shape)).astype(sub.dtype)
    return out


def bench_acting(cfg: dict[str, Any], n_envs_list: Sequence[int], calls: int) -> list[dict[str, Any]]:
    """Milliseconds per ``predict`` with the recurrent state carried (no env in the loop)."""
    env = gym.make(MAIN_ENV, **cfg["env_kwargs"])
    model = TAD("MultiInputPolicy", env, policy_kwargs=cfg["policy_kwargs"], learning_starts=0, seed=0, device="cpu")
    rng = np.random.default_rng(0)
    out = []
    for n in n_envs_list:
        obs = _obs_batch(model.observation_space, n, rng)  # type: ignore[arg-type]
        for deterministic in (True, False):
            state, starts = None, np.ones(n, dtype=bool)
            for _ in range(10):  # warm-up
                _, state = model.predict(obs, state=state, episode_start=starts, deterministic=deterministic)
                starts = np.zeros(n, dtype=bool)
            times = []
            for _ in range(calls):
                t0 = time.perf_counter()
                _, state = model.predict(obs, state=state, episode_start=starts, deterministic=deterministic)
                times.append(time.perf_counter() - t0)
            ms = 1e3 * statistics.median(times)
            out.append({"n_envs": n, "deterministic": deterministic, "ms_per_call": ms, "ms_per_env_step": ms / n, "calls": calls})
    env.close()
    return out


def bench_env_steps(env_id: str, steps: int, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Env steps/s with random actions, resets included."""
    label = env_id + ("" if not env_kwargs else "[" + ",".join(f"{k}={v}" for k, v in env_kwargs.items()) + "]")
    try:
        env = gym.make(env_id, **(env_kwargs or {}))
        env.action_space.seed(0)
        env.reset(seed=0)
        env.step(env.action_space.sample())  # first step compiles/allocates
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
        seconds = time.perf_counter() - t0
        env.close()
    except Exception as err:  # a missing GL backend must not hide the other numbers; the error is reported
        return {"env": label, "steps": 0, "steps_per_s": None, "ms_per_step": None, "error": f"{type(err).__name__}: {err}"}
    return {"env": label, "steps": steps, "steps_per_s": steps / seconds, "ms_per_step": 1e3 * seconds / steps, "error": None}


def bench_memory(models_spaces: dict[str, tuple[gym.spaces.Space, gym.spaces.Space, int]], rows: dict[str, int]) -> list[dict[str, Any]]:
    """Replay bytes per stored step and the total for ``rows`` rows (allocated for state, extrapolated for pixels)."""
    out = []
    for label, (obs_space, act_space, n_tasks) in models_spaces.items():
        n = rows[label]
        buf = TaskSequenceReplayBuffer(n, obs_space, act_space, device="cpu", n_tasks=n_tasks)
        per_step = buf.bytes_per_step
        index_per_step = (buf.nbytes - per_step * buf.capacity) / buf.capacity
        out.append(
            {
                "obs": label,
                "stored_keys": {k: {"dtype": str(v.dtype), "shape": list(v.shape[1:])} for k, v in buf.observations.items()},
                "stores_next_obs": hasattr(buf, "next_observations"),
                "bytes_per_step": per_step,
                "index_bytes_per_step": index_per_step,
                "rows_allocated": n,
                "nbytes_allocated": buf.nbytes,
                "gb_per_1m_steps": (per_step + index_per_step) * 1e6 / 1e9,
            }
        )
        del buf
    return out


# ----------------------------------------------------------------------------- report
def markdown(results: dict[str, Any]) -> str:
    """The results as Markdown tables."""
    lines = []
    m = results["machine"]
    lines.append(
        f"Machine: {m['cpu']}, {m['cpu_count']} cores, torch {m['torch']} with {m['torch_threads']} threads; "
        f"load average {m['load_avg_start'][0]:.2f} at start, {m['load_avg_end'][0]:.2f} at end; "
        f"square 1024^3 matmul {results['square_matmul_gflops']:.1f} GFLOP/s."
    )
    lines.append("")
    lines.append("| config | s/update (median, p10-p90) | world model | actor | critic | other | GFLOP/update | GFLOP/s | reference GFLOP/s | fraction |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for name, r in results["update"].items():
        s = r["seconds"]
        lines.append(
            f"| {name} | {s['total']['median']:.3f} ({s['total']['p10']:.3f}-{s['total']['p90']:.3f}) | "
            f"{s['world_model']['median']:.3f} | {s['actor']['median']:.3f} | {s['critic']['median']:.3f} | "
            f"{s['other']['median']:.3f} | {r['gflop']['total']:.2f} | {r['achieved_gflops_per_s']:.1f} | "
            f"{r['reference']['gflops_per_s']:.1f} | {r['fraction_of_reference']:.2f} |"
        )
    if "a_dreamer_pytorch" in results["update"] and "b_cpu_default" in results["update"]:
        a, b = results["update"]["a_dreamer_pytorch"], results["update"]["b_cpu_default"]
        lines.append("")
        lines.append(
            f"CPU default vs dreamer-pytorch sizes: {a['seconds']['total']['median'] / b['seconds']['total']['median']:.1f}x "
            f"cheaper in time, {a['gflop']['total'] / b['gflop']['total']:.1f}x fewer FLOPs per update."
        )
    lines.append("")
    lines.append("| acting (predict, recurrent state) | n_envs | deterministic | ms/call | ms/env step |")
    lines.append("|---|---|---|---|---|")
    for r in results["acting"]:
        lines.append(f"| {r['obs']} | {r['n_envs']} | {r['deterministic']} | {r['ms_per_call']:.3f} | {r['ms_per_env_step']:.3f} |")
    lines.append("")
    lines.append("| env (random actions) | steps/s | ms/step |")
    lines.append("|---|---|---|")
    for r in results["env_steps"]:
        if r["error"]:
            lines.append(f"| {r['env']} | error: {r['error'][:80]} | |")
        else:
            lines.append(f"| {r['env']} | {r['steps_per_s']:.0f} | {r['ms_per_step']:.2f} |")
    lines.append("")
    lines.append("| replay | stored obs | bytes/step (+index) | GB per 1M steps | next obs stored |")
    lines.append("|---|---|---|---|---|")
    for r in results["memory"]["replay"]:
        keys = ", ".join(f"{k}:{v['dtype']}{v['shape']}" for k, v in r["stored_keys"].items())
        lines.append(
            f"| {r['obs']} | {keys} | {r['bytes_per_step']} (+{r['index_bytes_per_step']:.0f}) | "
            f"{r['gb_per_1m_steps']:.3f} | {r['stores_next_obs']} |"
        )
    lines.append("")
    lines.append(f"Peak RSS of the whole benchmark process: {results['memory']['peak_rss_mb']:.0f} MB.")
    return "\n".join(lines)


def run(
    out: str | os.PathLike | None,
    quick: bool = False,
    tiny: bool = False,
    configs: Sequence[str] | None = None,
    env_ids: Sequence[str] = STATE_ENV_IDS,
    pixels: bool = True,
    threads: int = 2,
    levers: bool = False,
) -> dict[str, Any]:
    """Run every benchmark and write the JSON (and a Markdown table next to it).

    :param out: JSON path (``None``: write nothing)
    :param quick: fewer repetitions (about a minute of updates instead of several)
    :param tiny: tiny sizes for the smoke test (numbers meaningless, structure identical)
    :param configs: update configs to run (default all of :func:`update_configs`; pixels only when ``pixels``)
    :param env_ids: state env ids for the env steps/s benchmark
    :param pixels: include the pixel config, pixel acting and the pixel env (needs a MuJoCo GL backend)
    :param threads: ``torch.set_num_threads``
    :param levers: also run the ``lever_*`` update configs (when ``configs`` is None)
    """
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    th.set_num_threads(threads)
    all_configs = update_configs(tiny)
    if configs is not None:
        names = list(configs)
    else:
        names = [n for n in all_configs if (pixels or "pixels" not in n) and (levers or not n.startswith("lever_"))]
    unknown = set(names) - set(all_configs)
    if unknown:
        raise ValueError(f"unknown update configs {sorted(unknown)}; choose from {sorted(all_configs)}")
    warmup, reps = (1, 2) if tiny else ((2, 5) if quick else (2, 10))
    ref_min_time = 0.0 if tiny else (0.05 if quick else 0.2)
    env_steps = 20 if tiny else (300 if quick else 2000)
    pixel_steps = 3 if tiny else (20 if quick else 100)
    acting_calls = 20 if tiny else (200 if quick else 1000)

    results: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "command": " ".join([Path(sys.executable).name, "-m", "benchmarks.throughput", *sys.argv[1:]]) if __name__ == "__main__" else None,
        "mode": "tiny" if tiny else ("quick" if quick else "full"),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "torch": th.__version__,
            "torch_threads": th.get_num_threads(),
            "python": platform.python_version(),
            "load_avg_start": list(os.getloadavg()),
            "mujoco_gl": os.environ.get("MUJOCO_GL"),
        },
    }
    results["square_matmul_gflops"] = square_matmul_gflops(128 if tiny else 1024, 0.05 if tiny else 1.0)

    results["update"] = {}
    spaces_for_memory: dict[str, tuple[gym.spaces.Space, gym.spaces.Space, int]] = {}
    for name in names:
        cfg = all_configs[name]
        fill = (cfg["seq_len"] + 8) if "pixels" in name else max(4 * cfg["seq_len"], 40)
        # A pixel update costs tens of times a state update: fewer repetitions keep the whole run in minutes.
        w, n = (min(warmup, 1), min(reps, 5)) if "pixels" in name else (warmup, reps)
        r = bench_update(name, cfg, w, n, fill, ref_min_time)
        results["update"][name] = r
        print(f"[update] {name}: {r['seconds']['total']['median']:.3f} s, {r['achieved_gflops_per_s']:.1f} GFLOP/s "
              f"({r['fraction_of_reference']:.2f} of reference)", flush=True)

    acting = []
    acting_cfgs = {"state": all_configs["b_cpu_default"]}
    if pixels:
        acting_cfgs["pixels"] = all_configs["c_pixels_cpu_default"]
    for label, cfg in acting_cfgs.items():
        for r in bench_acting(cfg, (1, 8), acting_calls if label == "state" else max(acting_calls // 5, 10)):
            acting.append({"obs": label, **r})
    results["acting"] = acting

    results["env_steps"] = [bench_env_steps(env_id, env_steps) for env_id in env_ids]
    if pixels:
        results["env_steps"].append(bench_env_steps(MAIN_ENV, pixel_steps, {"obs_type": "pixels"}))

    for label, kwargs in (("state", {}), ("pixels", {"obs_type": "pixels"})):
        if label == "pixels" and not pixels:
            continue
        env = TAD._wrap_env(gym.make(MAIN_ENV, **kwargs))
        n_tasks = int(env.get_attr("task_distribution")[0].n_train)
        spaces_for_memory[label] = (env.observation_space, env.action_space, n_tasks)
        env.close()
    replay = bench_memory(spaces_for_memory, {"state": 1_000 if tiny else 1_000_000, "pixels": 1_000 if tiny else 10_000})
    results["memory"] = {"replay": replay, "peak_rss_mb": _peak_rss_mb()}
    results["machine"]["load_avg_end"] = list(os.getloadavg())
    results["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    results["targets"] = targets(results)

    table = markdown(results)
    results["markdown"] = table
    if out is not None:
        path = Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(results, indent=2, default=str))
        os.replace(tmp, path)
        path.with_suffix(".md").write_text(table + "\n")
    return results


def targets(results: dict[str, Any]) -> dict[str, Any]:
    """The issue's targets that this benchmark measures, each with the measured value and whether it is met."""
    out: dict[str, Any] = {}
    upd = results["update"]
    if "a_dreamer_pytorch" in upd:
        frac = upd["a_dreamer_pytorch"]["fraction_of_reference"]
        out["dreamer_sizes_flops_fraction_ge_0.9"] = {"value": frac, "met": frac >= 0.9}
    if "a_dreamer_pytorch" in upd and "b_cpu_default" in upd:
        ratio = upd["a_dreamer_pytorch"]["seconds"]["total"]["median"] / upd["b_cpu_default"]["seconds"]["total"]["median"]
        out["cpu_default_5x_cheaper"] = {"value": ratio, "met": ratio >= 5.0}
    # The acting target is predict(..., deterministic=True); the sampled action is reported beside it.
    det1 = max((r["ms_per_env_step"] for r in results["acting"] if r["obs"] == "state" and r["n_envs"] == 1 and r["deterministic"]), default=math.nan)
    sampled1 = max((r["ms_per_env_step"] for r in results["acting"] if r["obs"] == "state" and r["n_envs"] == 1 and not r["deterministic"]), default=math.nan)
    out["acting_le_0.5ms_per_step_state_n1"] = {"value": det1, "met": det1 <= 0.5, "sampled_value": sampled1}
    worst8 = max((r["ms_per_env_step"] for r in results["acting"] if r["obs"] == "state" and r["n_envs"] == 8), default=math.nan)
    out["acting_le_0.5ms_per_step_state_n8"] = {"value": worst8, "met": worst8 <= 0.5}
    state = [r for r in results["memory"]["replay"] if r["obs"] == "state"]
    if state:
        gb = state[0]["gb_per_1m_steps"]
        out["1m_state_steps_le_0.5gb"] = {"value": gb, "met": gb <= 0.5}
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--tiny", action="store_true", help="tiny sizes (smoke test; numbers meaningless)")
    parser.add_argument("--out", default="benchmarks/results/throughput.json", help="JSON path (a .md table is written next to it)")
    parser.add_argument("--configs", nargs="*", default=None, help=f"update configs (default all: {list(update_configs())})")
    parser.add_argument("--env-ids", nargs="*", default=list(STATE_ENV_IDS), help="state env ids for env steps/s")
    parser.add_argument("--no-pixels", action="store_true", help="skip everything that renders")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--levers", action="store_true", help="also run the lever_* configs (dreamer sizes, one change each)")
    args = parser.parse_args(argv)
    results = run(args.out, args.quick, args.tiny, args.configs, args.env_ids, not args.no_pixels, args.threads, args.levers)
    print(results["markdown"])
    return results


if __name__ == "__main__":
    main()
