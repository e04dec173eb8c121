"""The comparison grid (the harness): algorithms x seeds on one env id, in parallel processes.

::

    python -m sb3_tad.experiments.grid --env TadCheetahSpeed-v0 --algos tad dreamer sac_r sac --seeds 0 1 2 \\
        -n 30000 --eval-freq 5000 --out runs/cheetah_speed

Every job trains for ``-n`` env steps; without ``-n``, each algorithm for its own budget on the id, the
``n_timesteps`` of its YAML entry (so PlaNet's CPU budget and the actors' larger ones share one grid). Each job
(one algorithm, one seed) builds its model the way rl_zoo3 does, from ``zoo_configs/<algo>.yml`` (wrappers,
normalisation, schedules, ``policy_kwargs``), trains for its budget and, every ``eval_freq`` env steps, evaluates
zero-shot on the train *and* test splits (:func:`sb3_tad.experiments.evaluation.evaluate_task_distribution`) and
appends the point to its learning curve.
After each evaluation it checkpoints (model, replay buffer, ``VecNormalize``), and between evaluations once
``--checkpoint-minutes`` (30) have passed without a checkpoint, so an interrupted run resumes where it stopped.
Layout of ``--out``::

    jobs/<algo>_s<seed>/curve.jsonl        one line per evaluation (appended as it goes)
    jobs/<algo>_s<seed>/checkpoint.json    the latest complete checkpoint (written atomically)
    jobs/<algo>_s<seed>/result.json        the finished job: final evaluation + curve
    jobs/<algo>_s<seed>/zoo/               rl_zoo3's layout: the final model, config.yml, monitor log
    results.md / results.json              the table (the paper's layout) and all numbers
    learning_curves.png                    return vs env steps, train and test, mean +- std over seeds
    figures/speed_<algo>.png               speed vs time step per test task (speed distributions)
    figures/latents_<algo>.png             t-SNE of the recurrent state / world-model latent by task

Ctrl-C, ``kill`` or the grid's process dying (local backend on POSIX: even by SIGKILL) stops its jobs too, so no
job trains on unseen into a run folder. Rerunning the same command skips finished jobs (``result.json`` exists)
and resumes the others; the same command with ``--report-only`` runs nothing and writes the outputs of what has
finished so far (unfinished jobs: their latest evaluation and curves), beside a grid still running.
Backends: ``local`` (a spawn ``ProcessPoolExecutor`` sized to the machine) and ``ray`` (``ray.init()``
locally, or an existing cluster with ``--ray-address``; ``--out`` must then be on a shared filesystem).
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from sb3_tad.experiments.jobs import DEFAULT_GYM_PACKAGES, Job, _read_curve, _run_job_safely
from sb3_tad.experiments.report import markdown_table, summarize, write_figures, write_outputs


# ----------------------------------------------------------------------------- grid
def make_jobs(
    algos: Sequence[str],
    seeds: Sequence[int],
    env_id: str,
    n_timesteps: int | None,
    out_dir: str | os.PathLike,
    hyperparams: Mapping[str, Mapping[str, Any]] | None = None,
    **job_kwargs: Any,
) -> list[Job]:
    """The jobs of a grid.

    :param n_timesteps: env steps of every job; None: each algorithm's YAML budget on ``env_id``
        (:func:`sb3_tad.experiments.zoo.budget`)
    :param hyperparams: overrides per algorithm name; the key ``"*"`` applies to all
    :param job_kwargs: other :class:`Job` fields
    """
    from sb3_tad.experiments.zoo import ALGORITHMS, budget

    if not algos or not seeds:
        raise ValueError("the grid needs at least one algorithm and one seed")
    if len(set(algos)) != len(algos) or len(set(seeds)) != len(seeds):
        raise ValueError(f"duplicate algorithms or seeds: {list(algos)}, {list(seeds)}")
    unknown = [a for a in algos if a not in ALGORITHMS]
    if unknown:
        raise ValueError(f"unknown algorithm(s) {unknown}: expected names of sb3_tad.experiments.zoo.ALGORITHMS {sorted(ALGORITHMS)}")
    if n_timesteps is not None and n_timesteps < 1:
        raise ValueError(f"n_timesteps must be >= 1, got {n_timesteps}")
    budgets = {algo: budget(algo, env_id) if n_timesteps is None else int(n_timesteps) for algo in algos}
    hyperparams = hyperparams or {}
    unknown = [k for k in hyperparams if k != "*" and k not in algos]
    if unknown:
        raise ValueError(f"hyperparameter overrides for algorithm(s) {unknown} that are not in the grid {list(algos)}")
    # Seed-major: every algorithm's first seed runs before any second seed, so a grid stopped part-way (a session
    # or allocation ending) still holds comparable algorithms.
    return [
        Job(algo, int(seed), env_id, budgets[algo], str(out_dir), hyperparams={**hyperparams.get("*", {}), **hyperparams.get(algo, {})}, **job_kwargs)
        for seed in seeds
        for algo in algos
    ]


def job_labels(jobs: Sequence[Job]) -> dict[Path, str]:
    """A readable label per job folder: the job's name, or, where names repeat (the ladder runs one grid per
    rung and variant, all named ``<algo>_s<seed>``), its folder relative to the folders' common parent."""
    names = [job.name for job in jobs]
    if len(set(names)) == len(names):
        return {job.dir: job.name for job in jobs}
    root = Path(os.path.commonpath([str(job.dir) for job in jobs]))
    return {job.dir: str(job.dir.relative_to(root)).replace(os.sep + "jobs" + os.sep, "/") for job in jobs}


def _progress_line(
    jobs: Sequence[Job],
    done: set[Path],
    labels: Mapping[Path, str],
    seen: dict[Path, tuple[float, int]] | None = None,
    now: float | None = None,
) -> str:
    """``[time] k/n done | <job> <percent> (<time to its budget> or its phase) | ...`` from the jobs' ``progress.json``.

    :param seen: each job's (time, env steps) when it was last seen not moving yet, filled in here: the time left is
        estimated from the rate since then (evaluations along the way included, the final evaluation not)
    :param now: the clock (default: ``time.time()``)
    """
    now = time.time() if now is None else now
    parts = []
    for job in jobs:
        if job.dir in done:
            continue
        path = job.dir / "progress.json"
        try:
            p = json.loads(path.read_text())
            steps, total = int(p["timesteps"]), int(p["total"])
            part = f"{labels[job.dir]} {100 * steps / total:.0f}%"
            phase = p.get("phase")
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError, ZeroDivisionError):
            parts.append(f"{labels[job.dir]} -")
            continue
        if phase:  # past training: no rate to extrapolate
            parts.append(f"{part} ({phase})")
            continue
        if seen is not None:
            t0, steps0 = seen.get(job.dir, (now, steps))
            if steps <= steps0:  # not moving yet (loading, compiling, its first evaluation): start the clock later
                t0, steps0 = now, steps
            seen[job.dir] = (t0, steps0)
            if steps0 < steps < total and now > t0:
                left_s = (total - steps) * (now - t0) / (steps - steps0)
                part += f" (~{left_s / 3600:.1f} h to go)" if left_s >= 3600 else f" (~{left_s / 60:.0f} min to go)"
        parts.append(part)
    clock = time.strftime("%H:%M:%S", time.localtime(now))
    return f"[{clock}] {len(done)}/{len(jobs)} done" + (" | " + " | ".join(parts) if parts else "")


def _exit_when_orphaned(parent_pid: int, every_s: float = 1.0) -> None:
    while os.getppid() == parent_pid:
        time.sleep(every_s)
    os._exit(1)  # the checkpoints are written atomically: the last one stays loadable


def _watch_parent(parent_pid: int) -> None:
    """A pool worker's initializer: the worker exits once the grid's process is gone, however it died (POSIX: the
    worker is re-parented). A pool's worker otherwise trains on without its parent, and a rerun would put a second
    process on the same run folder."""
    threading.Thread(target=_exit_when_orphaned, args=(parent_pid,), daemon=True).start()


def _run_local(jobs: Sequence[Job], max_workers: int, status_every: float, log: Callable[[str], None]) -> list[dict[str, Any]]:
    # keyed by folder, not name: jobs of different grids (the ladder's variants) share names
    results: dict[Path, dict[str, Any]] = {}
    done: set[Path] = set()
    labels = job_labels(jobs)
    seen: dict[Path, tuple[float, int]] = {}
    last_status = 0.0
    # spawn: fresh interpreters (no forked torch/MuJoCo state), the same on Linux, macOS and Windows.
    pool = ProcessPoolExecutor(
        max_workers=max_workers, mp_context=get_context("spawn"), initializer=_watch_parent, initargs=(os.getpid(),)
    )
    try:
        futures: dict[Future, Job] = {pool.submit(_run_job_safely, job): job for job in jobs}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=min(status_every, 5.0), return_when=FIRST_COMPLETED)
            for fut in finished:
                job = futures[fut]
                results[job.dir] = fut.result()
                done.add(job.dir)
                status = "FAILED (see error.txt)" if "error" in results[job.dir] else "done"
                log(f"{labels[job.dir]}: {status}")
            if finished or time.time() - last_status >= status_every:
                log(_progress_line(jobs, done, labels, seen))
                last_status = time.time()
    except KeyboardInterrupt:
        log("interrupted: the checkpoints are kept, rerun the same command to resume")
        _terminate_workers(pool)
        raise
    pool.shutdown()
    return [results[job.dir] for job in jobs]


def _terminate_workers(pool: ProcessPoolExecutor) -> None:
    """Stop running jobs too (a plain shutdown would leave them training without a parent)."""
    if hasattr(pool, "terminate_workers"):  # Python >= 3.14
        pool.terminate_workers()
        return
    processes = list(getattr(pool, "_processes", {}).values())
    # Taken before shutdown(), which forgets it. The manager thread must finish closing its wake-up pipe before the
    # interpreter exits: at exit, concurrent.futures wakes every manager thread, and a write racing the close prints
    # a traceback.
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(timeout=10)
    if manager is not None:
        manager.join(timeout=30)


def _run_ray(
    jobs: Sequence[Job], address: str | None, status_every: float, log: Callable[[str], None]
) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError as e:
        raise ImportError('the ray backend needs Ray: pip install "ray[default]" (or pip install -e ".[ray]")') from e
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(_run_job_safely)
    refs = {remote.options(num_cpus=job.threads).remote(job): job for job in jobs}
    results: dict[Path, dict[str, Any]] = {}
    done: set[Path] = set()
    labels = job_labels(jobs)
    seen: dict[Path, tuple[float, int]] = {}
    pending = list(refs)
    last_status = 0.0
    while pending:
        finished, pending = ray.wait(pending, num_returns=1, timeout=min(status_every, 5.0))
        for ref in finished:
            job = refs[ref]
            results[job.dir] = ray.get(ref)
            done.add(job.dir)
            log(f"{labels[job.dir]}: {'FAILED (see error.txt)' if 'error' in results[job.dir] else 'done'}")
        if finished or time.time() - last_status >= status_every:
            log(_progress_line(jobs, done, labels, seen))
            last_status = time.time()
    return [results[job.dir] for job in jobs]


def run_grid(
    algos: Sequence[str],
    seeds: Sequence[int],
    env_id: str,
    n_timesteps: int | None,
    out_dir: str | os.PathLike,
    backend: str = "local",
    max_workers: int | None = None,
    ray_address: str | None = None,
    status_every: float = 30.0,
    hyperparams: Mapping[str, Mapping[str, Any]] | None = None,
    log: Callable[[str], None] = print,
    figures: bool = True,
    report_only: bool = False,
    **job_kwargs: Any,
) -> dict[str, Any]:
    """Run the grid (skipping finished jobs, resuming interrupted ones) and write the table, JSON and PNG.

    :param algos: zoo names, e.g. ``["tad", "dreamer", "sac_r", "sac"]``
    :param seeds: seeds, e.g. ``[0, 1, 2]``
    :param env_id: one environment id
    :param n_timesteps: env steps per job; None: each algorithm's YAML budget on ``env_id``
    :param out_dir: output folder
    :param backend: ``"local"`` or ``"ray"``
    :param max_workers: parallel jobs (local; default: the CPU count, at most the number of jobs)
    :param ray_address: Ray cluster address (``None``: start Ray locally)
    :param status_every: seconds between progress lines
    :param hyperparams: overrides per algorithm (``"*"``: all)
    :param log: where progress lines go
    :param figures: also draw :func:`write_figures` (speed vs time, latent embedding) from seed 0's models
    :param report_only: run nothing: write the outputs from what the jobs have written so far (a grid still
        running elsewhere, or stopped): finished jobs make the table, unfinished ones their latest evaluation and
        their curves so far
    :param job_kwargs: other :class:`Job` fields (``eval_freq``, ``eval_episodes``, ``env_kwargs``...)
    :return: the summary also written to ``results.json``
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"unknown backend {backend!r}: expected 'local' or 'ray'")
    if max_workers is not None and max_workers < 1:
        raise ValueError(f"max_workers must be >= 1, got {max_workers}")
    n_cpus = os.cpu_count() or 1
    workers = max(1, min(len(algos) * len(seeds), max_workers or n_cpus))
    # Share the cores between the parallel jobs (torch would otherwise start one thread per core in each).
    job_kwargs.setdefault("threads", max(1, n_cpus // workers))
    jobs = make_jobs(algos, seeds, env_id, n_timesteps, out_dir, hyperparams, **job_kwargs)
    budgets = {job.algo: job.n_timesteps for job in jobs}
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    todo = [job for job in jobs if not job.result_path.is_file()]
    if report_only:
        log(f"{len(jobs)} jobs on {env_id}, {len(jobs) - len(todo)} finished; reporting without running")
    else:
        each = ", ".join(f"{algo} {n}" for algo, n in budgets.items())
        steps = f"{n_timesteps} steps each" if n_timesteps is not None else f"steps: {each}"
        log(f"{len(jobs)} jobs ({len(jobs) - len(todo)} already finished) on {env_id}, {steps}; "
            f"backend={backend}" + (f", {workers} workers x {job_kwargs['threads']} threads" if backend == "local" else ""))
    if todo and not report_only:
        if backend == "local":
            _run_local(todo, workers, status_every, log)
        else:
            _run_ray(todo, ray_address, status_every, log)
    results = [_outcome(job, report_only) for job in jobs]
    summary = summarize(results, algos, env_id, budgets)
    written = write_outputs(summary, results, Path(out_dir))
    log(f"wrote {', '.join(str(path) for path in written)}")
    if figures:
        for path in write_figures(results, Path(out_dir), job_kwargs.get("env_kwargs")):
            log(f"wrote {path}")
    return summary


def _outcome(job: Job, report_only: bool) -> dict[str, Any]:
    """A job's ``result.json``; else its error, or (``report_only``, no error) its curve so far, marked unfinished."""
    if job.result_path.is_file():
        return json.loads(job.result_path.read_text())
    if report_only and not (job.dir / "error.txt").is_file():
        return {"job": asdict(job), "unfinished": True, "curve": _read_curve(job.dir / "curve.jsonl")}
    return _failed(job)


def _failed(job: Job) -> dict[str, Any]:
    error = (job.dir / "error.txt").read_text() if (job.dir / "error.txt").is_file() else "no result"
    return {"job": asdict(job), "error": error}


# ----------------------------------------------------------------------------- command line
def _parse_overrides(tokens: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``[algo.]key:value`` tokens -> ``{algo or "*": {key: value}}`` (values parsed as Python literals)."""
    out: dict[str, dict[str, Any]] = {}
    for token in tokens:
        if ":" not in token:
            raise ValueError(f"hyperparameter override {token!r} must look like key:value or algo.key:value")
        key, raw = token.split(":", 1)
        algo, _, name = key.rpartition(".")
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw  # a bare string, e.g. policy:MlpPolicy
        out.setdefault(algo or "*", {})[name] = value
    return out


def _raise_keyboard_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def interrupt_on_sigterm() -> None:
    """Make ``kill`` (or a scheduler's time limit) stop a command line's workers too, as Ctrl-C does: SIGTERM raises
    ``KeyboardInterrupt``, which the pool's loop turns into stopping its workers; the checkpoints stay for a rerun."""
    signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run a grid of algorithms x seeds on one env id and write its table, JSON and learning curves."""
    parser = argparse.ArgumentParser(prog="python -m sb3_tad.experiments.grid", description=main.__doc__)
    parser.add_argument("--env", required=True, help="environment id")
    parser.add_argument("--algos", nargs="+", required=True, help="zoo names: tad tad_sc dreamer sac_r sac ...")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument(
        "-n", "--n-timesteps", type=int, default=None,
        help="env steps per job (default: each algorithm's n_timesteps for the id in zoo_configs/<algo>.yml)",
    )  # fmt: skip
    parser.add_argument("--out", required=True, help="output folder (rerun the same command to resume)")
    parser.add_argument("--eval-freq", type=int, default=10_000, help="env steps between evaluations / checkpoints")
    parser.add_argument("--eval-episodes", type=int, default=1, help="trials per task at each evaluation")
    parser.add_argument("--final-episodes", type=int, default=3, help="trials per task of the final evaluation")
    parser.add_argument("--few-shot", type=int, default=0, help="few-shot episodes of the final evaluation")
    parser.add_argument("-params", "--hyperparams", nargs="+", default=[], help="overrides: key:value or algo.key:value")
    parser.add_argument("--env-kwargs", nargs="+", default=[], help="env kwargs key:value (train and evaluation)")
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument("--max-workers", type=int, default=None, help="parallel jobs (default: CPU count)")
    parser.add_argument("--ray-address", default=None, help="existing Ray cluster (default: start one locally)")
    parser.add_argument("--gym-packages", nargs="+", default=list(DEFAULT_GYM_PACKAGES), help="modules registering env ids")
    parser.add_argument("--status-every", type=float, default=30.0, help="seconds between progress lines")
    parser.add_argument("--threads", type=int, default=None, help="torch threads per job (default: CPUs / workers)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-replay-checkpoint", action="store_true", help="do not checkpoint replay buffers")
    parser.add_argument(
        "--checkpoint-minutes", type=float, default=30.0,
        help="also checkpoint a job when this many minutes have passed since its last checkpoint (0: at evaluations only)",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the speed / latent figures")
    parser.add_argument(
        "--report-only", action="store_true",
        help="run nothing: write results.md / .json / learning_curves.png from what the jobs have written so far",
    )  # fmt: skip
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    env_kwargs = _parse_overrides(args.env_kwargs).get("*", {})
    if args.threads is not None and args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    thread_kwargs = {} if args.threads is None else {"threads": args.threads}
    if args.checkpoint_minutes < 0:
        parser.error(f"--checkpoint-minutes must be >= 0 (0: at evaluations only), got {args.checkpoint_minutes}")
    interrupt_on_sigterm()
    try:
        summary = run_grid(
            args.algos, args.seeds, args.env, args.n_timesteps, args.out,
            backend=args.backend, max_workers=args.max_workers, ray_address=args.ray_address,
            status_every=args.status_every, hyperparams=_parse_overrides(args.hyperparams),
            figures=not args.no_figures, report_only=args.report_only,
            eval_freq=args.eval_freq, eval_episodes=args.eval_episodes, final_episodes=args.final_episodes,
            few_shot_episodes=args.few_shot, env_kwargs=env_kwargs, gym_packages=tuple(args.gym_packages),
            device=args.device, checkpoint_replay_buffer=not args.no_replay_checkpoint,
            checkpoint_seconds=args.checkpoint_minutes * 60 or None, **thread_kwargs,
        )  # fmt: skip
    except KeyboardInterrupt:
        raise SystemExit(130) from None  # the loop has said where the checkpoints are; no traceback
    print(markdown_table(summary))
    return summary


if __name__ == "__main__":
    main()

