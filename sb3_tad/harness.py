"""The comparison harness: algorithms x seeds on one env id with one budget, in parallel processes.

::

    python -m sb3_tad.harness --env TadCheetahSpeed-v0 --algos tad dreamer sac_r sac --seeds 0 1 2 \\
        -n 30000 --eval-freq 5000 --out runs/cheetah_speed

Each job (one algorithm, one seed) builds its model the way rl_zoo3 does, from
``zoo_configs/<algo>.yml`` (wrappers, normalisation, schedules, ``policy_kwargs``), trains for the
budget and, every ``eval_freq`` env steps, evaluates zero-shot on the train *and* test splits
(:func:`sb3_tad.evaluation.evaluate_task_distribution`) and appends the point to its learning curve.
After each evaluation it checkpoints (model, replay buffer, ``VecNormalize``) so an interrupted
run resumes where it stopped. Layout of ``--out``::

    jobs/<algo>_s<seed>/curve.jsonl        one line per evaluation (appended as it goes)
    jobs/<algo>_s<seed>/checkpoint.json    the latest complete checkpoint (written atomically)
    jobs/<algo>_s<seed>/result.json        the finished job: final evaluation + curve
    jobs/<algo>_s<seed>/zoo/               rl_zoo3's layout: the final model, config.yml, monitor log
    results.md / results.json              the table (the paper's layout) and all numbers
    learning_curves.png                    return vs env steps, train and test, mean +- std over seeds
    figures/speed_<algo>.png               speed vs time step per test task (speed distributions)
    figures/latents_<algo>.png             t-SNE of the recurrent state / world-model latent by task

Rerunning the same command skips finished jobs (``result.json`` exists) and resumes the others.
Backends: ``local`` (a spawn ``ProcessPoolExecutor`` sized to the machine) and ``ray`` (``ray.init()``
locally, or an existing cluster with ``--ray-address``; ``--out`` must then be on a shared filesystem).
"""

from __future__ import annotations

import argparse
import ast
import copy
import importlib
import json
import os
import shutil
import signal
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

DEFAULT_GYM_PACKAGES: tuple[str, ...] = ("tad_envs",)


# ----------------------------------------------------------------------------- jobs
@dataclass(frozen=True)
class Job:
    """One training run of the grid.

    :param algo: zoo name (``sb3_tad.zoo.ALGORITHMS``)
    :param seed: random seed
    :param env_id: environment id
    :param n_timesteps: env steps of the budget
    :param out_dir: the grid's output folder
    :param eval_freq: env steps between evaluations (and checkpoints)
    :param eval_episodes: zero-shot trials per task at each evaluation
    :param final_episodes: trials per task of the final evaluation
    :param few_shot_episodes: few-shot episodes of the final evaluation (state carried over)
    :param hyperparams: overrides of the YAML's hyperparameters
    :param env_kwargs: env kwargs of training and evaluation envs
    :param conf_file: YAML to read instead of ``zoo_configs/<algo>.yml``
    :param gym_packages: modules imported in the worker to register env ids
    :param threads: torch threads of the worker
    :param device: torch device
    :param checkpoint_replay_buffer: checkpoint the replay buffer of off-policy algorithms too (a resumed
        run then continues with its data; SB3 buffers pickle their full allocated size, large for pixels)
    """

    algo: str
    seed: int
    env_id: str
    n_timesteps: int
    out_dir: str
    eval_freq: int = 10_000
    eval_episodes: int = 1
    final_episodes: int = 3
    few_shot_episodes: int = 0
    hyperparams: Mapping[str, Any] = field(default_factory=dict)
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    conf_file: str | None = None
    gym_packages: tuple[str, ...] = DEFAULT_GYM_PACKAGES
    threads: int = 1
    device: str = "cpu"
    checkpoint_replay_buffer: bool = True

    @property
    def name(self) -> str:
        return f"{self.algo}_s{self.seed}"

    @property
    def dir(self) -> Path:
        return Path(self.out_dir) / "jobs" / self.name

    @property
    def result_path(self) -> Path:
        return self.dir / "result.json"


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def _read_curve(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    points = []
    for line in path.read_text().splitlines():
        try:
            points.append(json.loads(line))
        except json.JSONDecodeError:
            break  # a line cut by an interruption: everything after it is lost anyway
    return points


class TaskCurveCallback(BaseCallback):
    """Every ``eval_freq`` env steps: evaluate on train and test, append to ``curve.jsonl``, checkpoint.

    :param job: the job (paths, evaluation sizes, env kwargs)
    :param eval_kwargs: ``wrapper_class`` (and the like) for :func:`evaluate_task_distribution`
    :param save_replay_buffer: checkpoint the replay buffer too (off-policy algorithms)
    :param progress_every: env steps between writes of ``progress.json`` (default: 1% of the budget)
    """

    def __init__(self, job: Job, eval_kwargs: Mapping[str, Any], save_replay_buffer: bool, progress_every: int | None = None):
        super().__init__(verbose=0)
        self.job = job
        self.eval_kwargs = dict(eval_kwargs)
        self.save_replay_buffer = save_replay_buffer
        self.progress_every = progress_every or max(1, job.n_timesteps // 100)
        self.curve_path = job.dir / "curve.jsonl"
        self._next_eval = 0
        self._next_progress = 0
        self._t0 = time.time()
        self._eval_envs: dict[tuple[str, int], Any] = {}

    def _init_callback(self) -> None:
        # BaseCallback.num_timesteps is only synced at the first step; read the model's (restored) count.
        steps = self.model.num_timesteps
        # Resume: the next evaluation is the first multiple of eval_freq after the restored step count.
        self._next_eval = (steps // self.job.eval_freq + 1) * self.job.eval_freq
        self._next_progress = steps

    def _on_training_start(self) -> None:
        if self.model.num_timesteps == 0:
            self.evaluate_and_checkpoint()  # the untrained point starts the curve

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next_progress:
            self._write_progress()
            self._next_progress = self.num_timesteps + self.progress_every
        if self.num_timesteps >= self._next_eval:
            self.evaluate_and_checkpoint()
            self._next_eval += self.job.eval_freq
        return True

    def _write_progress(self) -> None:
        _write_json_atomic(self.job.dir / "progress.json", {"timesteps": int(self.model.num_timesteps), "total": self.job.n_timesteps})

    def _eval_env(self, split: str, n_episodes: int) -> Any:
        """The split's evaluation VecEnv, built once (MuJoCo / dm_control envs are slow to build)."""
        from stable_baselines3.common.vec_env import VecNormalize

        from sb3_tad.evaluation import make_eval_env

        key = (split, n_episodes)
        if key not in self._eval_envs:
            n_tasks = len(self.model.get_env().get_attr("task_distribution", indices=[0])[0].tasks(split))
            self._eval_envs[key] = make_eval_env(
                self.job.env_id, split, self.model.observation_space, min(16, n_tasks * n_episodes),
                self.job.env_kwargs, vec_normalize=self.model.get_vec_normalize_env(), **self.eval_kwargs,
            )
        env = self._eval_envs[key]
        train_norm = self.model.get_vec_normalize_env()
        if train_norm is not None:
            # The current observation statistics (wrapper orders may differ, so not sync_envs_normalization).
            inner = env
            while not isinstance(inner, VecNormalize):
                inner = inner.venv
            inner.obs_rms = copy.deepcopy(train_norm.obs_rms)
        return env

    def evaluate(self, n_episodes: int, few_shot_episodes: int = 0) -> dict[str, Any]:
        """Both splits, as :meth:`SplitResult.to_dict` dicts keyed by split."""
        from sb3_tad.evaluation import evaluate_task_distribution

        results = {}
        for split in ("train", "test"):
            r = evaluate_task_distribution(
                self.model,
                self._eval_env(split, n_episodes),
                split=split,
                n_episodes=n_episodes,
                few_shot_episodes=few_shot_episodes,
                seed=10_000 + self.job.seed,  # evaluation seeds differ from training seeds
            )
            results[split] = r.to_dict()
        return results

    def close(self) -> None:
        for env in self._eval_envs.values():
            env.close()
        self._eval_envs.clear()

    def evaluate_and_checkpoint(self) -> None:
        self.record_point(self.evaluate(self.job.eval_episodes), self.job.eval_episodes)
        self.checkpoint()

    def record_point(self, results: Mapping[str, Any], n_episodes: int) -> None:
        """Append an evaluation (:meth:`evaluate`'s dicts, ``n_episodes`` trials per task) to the curve."""
        point = {"timesteps": int(self.model.num_timesteps), "wall_time": time.time() - self._t0, "episodes": n_episodes}
        for split, r in results.items():
            point[split] = r["mean"]
            point[f"{split}_std"] = r["std"]
            point[f"{split}_tasks"] = [t["mean"] for t in r["tasks"]]
        with open(self.curve_path, "a") as f:
            f.write(json.dumps(point) + "\n")

    def checkpoint(self) -> None:
        """Write a complete checkpoint folder, then point ``checkpoint.json`` at it (atomic), then drop the old one."""
        name = f"ckpt_{self.model.num_timesteps}"
        folder = self.job.dir / name
        tmp = self.job.dir / (name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.model.save(tmp / "model.zip")
        if self.save_replay_buffer and hasattr(self.model, "save_replay_buffer"):
            self.model.save_replay_buffer(tmp / "replay_buffer.pkl")
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            # rl_zoo3 looks for <dir of the agent>/<env_id>/vecnormalize.pkl when continuing training.
            (tmp / self.job.env_id).mkdir()
            vec_normalize.save(str(tmp / self.job.env_id / "vecnormalize.pkl"))
        shutil.rmtree(folder, ignore_errors=True)
        os.replace(tmp, folder)
        pointer = self.job.dir / "checkpoint.json"
        previous = json.loads(pointer.read_text())["folder"] if pointer.is_file() else None
        n_points = len(_read_curve(self.curve_path))
        _write_json_atomic(pointer, {"folder": name, "timesteps": int(self.model.num_timesteps), "curve_points": n_points})
        if previous and previous != name:
            shutil.rmtree(self.job.dir / previous, ignore_errors=True)


def _zoo_args(job: Job, trained_agent: str, conf_file: str) -> argparse.Namespace:
    # ExperimentManager stores `args` in args.yml and reads nothing else from it.
    return argparse.Namespace(
        algo=job.algo, env=job.env_id, seed=job.seed, n_timesteps=job.n_timesteps, conf_file=conf_file,
        trained_agent=trained_agent, env_kwargs=dict(job.env_kwargs), hyperparams=dict(job.hyperparams),
    )


def run_job(job: Job, quiet: bool = True) -> dict[str, Any]:
    """Train one job to its budget (resuming its checkpoint) and return its result (also in ``result.json``).

    :param job: the job
    :param quiet: send the job's prints (rl_zoo3's, the algorithm's) to ``<job dir>/log.txt``
    """
    if job.result_path.is_file():
        return json.loads(job.result_path.read_text())
    job.dir.mkdir(parents=True, exist_ok=True)
    if not quiet:
        return _run_job(job)
    with _output_to(job.dir / "log.txt"):
        return _run_job(job)


@contextmanager
def _output_to(path: Path):
    """Send stdout and stderr to ``path``, at the file-descriptor level (MuJoCo / absl write there too)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(path, "a") as log, redirect_stdout(log), redirect_stderr(log):
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def _run_job(job: Job) -> dict[str, Any]:
    import torch as th

    th.set_num_threads(max(1, int(job.threads)))
    for module in job.gym_packages:
        importlib.import_module(module)
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import get_wrapper_class
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    from sb3_tad.zoo import algorithm_class, config_path, load_hyperparams, register_algorithms

    errors = register_algorithms()
    if job.algo in errors:
        raise ImportError(f"cannot run {job.algo!r}: {errors[job.algo]}")
    conf_file = job.conf_file or str(config_path(job.algo))

    pointer = job.dir / "checkpoint.json"
    trained_agent = ""
    resumed_from = 0
    curve_path = job.dir / "curve.jsonl"
    if pointer.is_file():
        ckpt = json.loads(pointer.read_text())
        resumed_from = int(ckpt["timesteps"])
        trained_agent = str(job.dir / ckpt["folder"] / "model.zip")
        # Evaluations after the checkpoint are redone: keep the curve in step with the model.
        points = _read_curve(curve_path)[: int(ckpt["curve_points"])]
        curve_path.write_text("".join(json.dumps(p) + "\n" for p in points))
    elif curve_path.exists():
        curve_path.unlink()

    overrides = dict(job.hyperparams)
    if trained_agent:
        overrides["monitor_kwargs"] = {"override_existing": False}  # append to the monitor log when resuming
    manager = ExperimentManager(
        _zoo_args(job, trained_agent, conf_file),
        job.algo,
        job.env_id,
        log_folder=str(job.dir / "zoo"),
        n_timesteps=job.n_timesteps,
        eval_freq=-1,  # this harness evaluates per split itself
        hyperparams=overrides,
        env_kwargs=dict(job.env_kwargs),
        trained_agent=trained_agent,
        seed=job.seed,
        verbose=0,
        device=job.device,
        config=conf_file,
    )
    # One fixed folder per job (rl_zoo3 would number a new one on every resume).
    manager.save_path = str(job.dir / "zoo")
    manager.params_path = os.path.join(manager.save_path, job.env_id)
    setup = manager.setup_experiment()
    assert setup is not None
    model, _ = setup
    hyperparams = load_hyperparams(job.algo, job.env_id, conf_file)
    hyperparams.update(job.hyperparams)
    eval_kwargs = {"wrapper_class": get_wrapper_class(hyperparams)}
    is_off_policy = issubclass(algorithm_class(job.algo), OffPolicyAlgorithm)
    callback = TaskCurveCallback(job, eval_kwargs, save_replay_buffer=is_off_policy and job.checkpoint_replay_buffer)
    remaining = job.n_timesteps - model.num_timesteps
    t0 = time.time()
    if remaining > 0:
        model.learn(remaining, callback=[*manager.callbacks, callback], reset_num_timesteps=not trained_agent)
    else:
        callback.init_callback(model)
    final = callback.evaluate(job.final_episodes, job.few_shot_episodes)
    # The curve ends at the table's numbers: a point the callback took at the budget saw fewer trials
    # (eval_episodes, not final_episodes) and, taken inside the last rollout, a model one update short.
    points = [p for p in _read_curve(curve_path) if p["timesteps"] < model.num_timesteps]
    curve_path.write_text("".join(json.dumps(p) + "\n" for p in points))
    callback.record_point({split: final[split] for split in ("train", "test")}, job.final_episodes)
    callback.checkpoint()
    # rl_zoo3's layout (zoo/<env_id>.zip next to zoo/<env_id>/config.yml and vecnormalize.pkl), so
    # sb3_tad.evaluation / sb3_tad.plots / rl_zoo3's enjoy load it with its wrapper and statistics.
    manager.save_trained_model(model)
    result = {
        "job": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(job).items()},
        "timesteps": int(model.num_timesteps),
        "resumed_from": resumed_from,
        "train_seconds": time.time() - t0,
        "final": final,
        "curve": _read_curve(curve_path),
        "model_path": str(Path(manager.save_path) / f"{job.env_id}.zip"),
    }
    _write_json_atomic(job.result_path, result)
    callback._write_progress()
    callback.close()
    if model.get_env() is not None:
        model.get_env().close()
    return result


def _run_job_safely(job: Job) -> dict[str, Any]:
    """:func:`run_job`, turning a failure into a result with the traceback (one bad job keeps the grid going)."""
    try:
        return run_job(job)
    except Exception:  # noqa: BLE001 - reported in the table and error.txt, the others go on
        job.dir.mkdir(parents=True, exist_ok=True)
        (job.dir / "error.txt").write_text(traceback.format_exc())
        return {"job": asdict(job), "error": traceback.format_exc()}


# ----------------------------------------------------------------------------- grid
def make_jobs(
    algos: Sequence[str],
    seeds: Sequence[int],
    env_id: str,
    n_timesteps: int,
    out_dir: str | os.PathLike,
    hyperparams: Mapping[str, Mapping[str, Any]] | None = None,
    **job_kwargs: Any,
) -> list[Job]:
    """The jobs of a grid.

    :param hyperparams: overrides per algorithm name; the key ``"*"`` applies to all
    :param job_kwargs: other :class:`Job` fields
    """
    from sb3_tad.zoo import ALGORITHMS

    if not algos or not seeds:
        raise ValueError("the grid needs at least one algorithm and one seed")
    if len(set(algos)) != len(algos) or len(set(seeds)) != len(seeds):
        raise ValueError(f"duplicate algorithms or seeds: {list(algos)}, {list(seeds)}")
    unknown = [a for a in algos if a not in ALGORITHMS]
    if unknown:
        raise ValueError(f"unknown algorithm(s) {unknown}: expected names of sb3_tad.zoo.ALGORITHMS {sorted(ALGORITHMS)}")
    if n_timesteps < 1:
        raise ValueError(f"n_timesteps must be >= 1, got {n_timesteps}")
    hyperparams = hyperparams or {}
    unknown = [k for k in hyperparams if k != "*" and k not in algos]
    if unknown:
        raise ValueError(f"hyperparameter overrides for algorithm(s) {unknown} that are not in the grid {list(algos)}")
    # Seed-major: every algorithm's first seed runs before any second seed, so a grid stopped part-way (a session
    # or allocation ending) still holds comparable algorithms.
    return [
        Job(algo, int(seed), env_id, int(n_timesteps), str(out_dir), hyperparams={**hyperparams.get("*", {}), **hyperparams.get(algo, {})}, **job_kwargs)
        for seed in seeds
        for algo in algos
    ]


def _progress_line(jobs: Sequence[Job], done: set[str]) -> str:
    parts = []
    for job in jobs:
        if job.name in done:
            continue
        path = job.dir / "progress.json"
        try:
            p = json.loads(path.read_text())
            parts.append(f"{job.name} {100 * p['timesteps'] / p['total']:.0f}%")
        except (OSError, json.JSONDecodeError, KeyError, ZeroDivisionError):
            parts.append(f"{job.name} -")
    return f"[{time.strftime('%H:%M:%S')}] {len(done)}/{len(jobs)} done" + (" | " + " | ".join(parts) if parts else "")


def _run_local(jobs: Sequence[Job], max_workers: int, status_every: float, log: Callable[[str], None]) -> list[dict[str, Any]]:
    results: dict[str, dict[str, Any]] = {}
    done: set[str] = set()
    last_status = 0.0
    # spawn: fresh interpreters (no forked torch/MuJoCo state), the same on Linux, macOS and Windows.
    pool = ProcessPoolExecutor(max_workers=max_workers, mp_context=get_context("spawn"))
    try:
        futures: dict[Future, Job] = {pool.submit(_run_job_safely, job): job for job in jobs}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=min(status_every, 5.0), return_when=FIRST_COMPLETED)
            for fut in finished:
                job = futures[fut]
                results[job.name] = fut.result()
                done.add(job.name)
                status = "FAILED (see error.txt)" if "error" in results[job.name] else "done"
                log(f"{job.name}: {status}")
            if finished or time.time() - last_status >= status_every:
                log(_progress_line(jobs, done))
                last_status = time.time()
    except KeyboardInterrupt:
        log("interrupted: the checkpoints are kept, rerun the same command to resume")
        _terminate_workers(pool)
        raise
    pool.shutdown()
    return [results[job.name] for job in jobs]


def _terminate_workers(pool: ProcessPoolExecutor) -> None:
    """Stop running jobs too (a plain shutdown would leave them training without a parent)."""
    if hasattr(pool, "terminate_workers"):  # Python >= 3.14
        pool.terminate_workers()
        return
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(timeout=10)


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
    results: dict[str, dict[str, Any]] = {}
    done: set[str] = set()
    pending = list(refs)
    last_status = 0.0
    while pending:
        finished, pending = ray.wait(pending, num_returns=1, timeout=min(status_every, 5.0))
        for ref in finished:
            job = refs[ref]
            results[job.name] = ray.get(ref)
            done.add(job.name)
            log(f"{job.name}: {'FAILED (see error.txt)' if 'error' in results[job.name] else 'done'}")
        if finished or time.time() - last_status >= status_every:
            log(_progress_line(jobs, done))
            last_status = time.time()
    return [results[job.name] for job in jobs]


def run_grid(
    algos: Sequence[str],
    seeds: Sequence[int],
    env_id: str,
    n_timesteps: int,
    out_dir: str | os.PathLike,
    backend: str = "local",
    max_workers: int | None = None,
    ray_address: str | None = None,
    status_every: float = 30.0,
    hyperparams: Mapping[str, Mapping[str, Any]] | None = None,
    log: Callable[[str], None] = print,
    figures: bool = True,
    **job_kwargs: Any,
) -> dict[str, Any]:
    """Run the grid (skipping finished jobs, resuming interrupted ones) and write the table, JSON and PNG.

    :param algos: zoo names, e.g. ``["tad", "dreamer", "sac_r", "sac"]``
    :param seeds: seeds, e.g. ``[0, 1, 2]``
    :param env_id: one environment id
    :param n_timesteps: env steps per job
    :param out_dir: output folder
    :param backend: ``"local"`` or ``"ray"``
    :param max_workers: parallel jobs (local; default: the CPU count, at most the number of jobs)
    :param ray_address: Ray cluster address (``None``: start Ray locally)
    :param status_every: seconds between progress lines
    :param hyperparams: overrides per algorithm (``"*"``: all)
    :param log: where progress lines go
    :param figures: also draw :func:`write_figures` (speed vs time, latent embedding) from seed 0's models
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
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    todo = [job for job in jobs if not job.result_path.is_file()]
    log(f"{len(jobs)} jobs ({len(jobs) - len(todo)} already finished) on {env_id}, {n_timesteps} steps each; "
        f"backend={backend}" + (f", {workers} workers x {job_kwargs['threads']} threads" if backend == "local" else ""))
    if todo:
        if backend == "local":
            _run_local(todo, workers, status_every, log)
        else:
            _run_ray(todo, ray_address, status_every, log)
    results = [json.loads(job.result_path.read_text()) if job.result_path.is_file() else _failed(job) for job in jobs]
    summary = summarize(results, algos, env_id, n_timesteps)
    write_outputs(summary, results, Path(out_dir))
    log(f"wrote {Path(out_dir) / 'results.md'}, results.json, learning_curves.png")
    if figures:
        for path in write_figures(results, Path(out_dir), job_kwargs.get("env_kwargs")):
            log(f"wrote {path}")
    return summary


def _failed(job: Job) -> dict[str, Any]:
    error = (job.dir / "error.txt").read_text() if (job.dir / "error.txt").is_file() else "no result"
    return {"job": asdict(job), "error": error}


# ----------------------------------------------------------------------------- outputs
def summarize(results: Sequence[Mapping[str, Any]], algos: Sequence[str], env_id: str, n_timesteps: int) -> dict[str, Any]:
    """Mean and std over seeds of each algorithm's final train / test (and few-shot) returns."""
    from sb3_tad.zoo import LABELS

    rows = {}
    for algo in algos:
        runs = [r for r in results if r["job"]["algo"] == algo]
        ok = [r for r in runs if "error" not in r]
        row: dict[str, Any] = {"label": LABELS.get(algo, algo), "seeds": [r["job"]["seed"] for r in ok],
                               "failed_seeds": [r["job"]["seed"] for r in runs if "error" in r]}
        for split in ("train", "test"):
            values = [r["final"][split]["mean"] for r in ok]
            row[split] = {"mean": float(np.mean(values)) if values else None,
                          "std": float(np.std(values)) if values else None, "per_seed": values}
            few = [r["final"][split]["few_shot_means"] for r in ok if r["final"][split]["few_shot_means"]]
            if few:
                row[f"{split}_few_shot"] = [float(np.mean(col)) for col in zip(*few)]
        rows[algo] = row
    return {"env_id": env_id, "n_timesteps": n_timesteps, "algorithms": rows}


def _cell(stat: Mapping[str, Any]) -> str:
    """``mean ± std`` over seeds; ``mean (n=1)`` for one seed, whose std of 0 is no spread."""
    if stat["mean"] is None:
        return "n/a"
    if len(stat.get("per_seed", ())) == 1:
        return f"{stat['mean']:.1f} (n=1)"
    return f"{stat['mean']:.1f} ± {stat['std']:.1f}"


def markdown_table(summary: Mapping[str, Any]) -> str:
    """The paper's layout (one row per distribution, ``train / test`` per algorithm), then a detail table."""
    rows = summary["algorithms"]
    head = ["distribution", *(f"{r['label']} train / test" for r in rows.values())]
    line = [summary["env_id"], *(f"{_cell(r['train'])} / {_cell(r['test'])}" for r in rows.values())]
    out = [
        f"Zero-shot return after {summary['n_timesteps']} env steps, mean ± std over seeds (n=1: one seed), first "
        "episode in each task; the learning curves end at these numbers.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        "| " + " | ".join(line) + " |",
        "",
        "| algorithm | train | test | seeds | failed |",
        "|---|---|---|---|---|",
    ]
    for r in rows.values():
        out.append(f"| {r['label']} | {_cell(r['train'])} | {_cell(r['test'])} | {len(r['seeds'])} | "
                   f"{', '.join(map(str, r['failed_seeds'])) or '-'} |")
    few = {a: r for a, r in rows.items() if "test_few_shot" in r}
    if few:
        out += ["", "Few-shot (episodes 2, 3... in the same task, state carried over), mean over seeds:", "",
                "| algorithm | train | test |", "|---|---|---|"]
        for r in few.values():
            out.append(f"| {r['label']} | {', '.join(f'{v:.1f}' for v in r.get('train_few_shot', []))} | "
                       f"{', '.join(f'{v:.1f}' for v in r['test_few_shot'])} |")
    return "\n".join(out) + "\n"


def write_outputs(summary: Mapping[str, Any], results: Sequence[Mapping[str, Any]], out_dir: Path) -> None:
    """``results.md``, ``results.json`` (summary + every job's numbers) and ``learning_curves.png``."""
    from sb3_tad.plots import plot_learning_curves
    from sb3_tad.zoo import LABELS

    (out_dir / "results.md").write_text(markdown_table(summary))
    _write_json_atomic(out_dir / "results.json", {"summary": summary, "jobs": list(results)})
    curves: dict[str, list[list[dict[str, Any]]]] = {}
    for r in results:
        if "error" not in r:
            curves.setdefault(LABELS.get(r["job"]["algo"], r["job"]["algo"]), []).append(r["curve"])
    if curves:
        plot_learning_curves(curves, out_dir / "learning_curves.png", title=f"{summary['env_id']} (zero-shot)")


def write_figures(
    results: Sequence[Mapping[str, Any]], out_dir: Path, env_kwargs: Mapping[str, Any] | None = None
) -> list[Path]:
    """For the first finished seed of each algorithm, on the test split: speed vs time (speed tasks only)
    and the t-SNE of the recurrent state (recurrent models only), in ``figures/``.

    :return: the PNGs written
    """
    from sb3_tad import plots
    from sb3_tad.evaluation import load_run

    written: list[Path] = []
    seen: set[str] = set()
    for r in results:
        algo = r["job"]["algo"]
        if "error" in r or algo in seen or not Path(r.get("model_path", "")).is_file():
            continue
        seen.add(algo)
        env_id = r["job"]["env_id"]
        model, kw = load_run(algo, env_id, model_path=r["model_path"], device="cpu")
        kw["env_kwargs"] = {**kw["env_kwargs"], **(env_kwargs or {})}
        label = f"{algo} (seed {r['job']['seed']}) on {env_id}, test tasks"
        params = r["final"]["test"]["tasks"][0]["params"]
        if any(key in params for key in (*plots.SPEED_TARGET_KEYS, "direction")):
            try:
                traces = plots.speed_traces(model, env_id, "test", **kw)
                written.append(plots.plot_speed_vs_time(traces, out_dir / "figures" / f"speed_{algo}.png", title=label))
            except ValueError:
                pass  # the env exposes no speed (e.g. Pendulum's "a" is an angle bound)
        # Drop the steps before the latent has seen rewards (at most half of an episode).
        skip = min(10, int(r["final"]["test"]["tasks"][0]["lengths"][0][0]) // 2)
        try:
            z, labels, names = plots.collect_latents(model, env_id, "test", skip=skip, **kw)
            written.append(plots.plot_latent_embedding(z, labels, out_dir / "figures" / f"latents_{algo}.png", names, title=label))
        except TypeError:
            pass  # a Markov policy has no latent
    return written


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


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run a grid of algorithms x seeds on one env id and write its table, JSON and learning curves."""
    parser = argparse.ArgumentParser(prog="python -m sb3_tad.harness", description=main.__doc__)
    parser.add_argument("--env", required=True, help="environment id")
    parser.add_argument("--algos", nargs="+", required=True, help="zoo names: tad tad_sc dreamer sac_r sac ...")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("-n", "--n-timesteps", type=int, required=True, help="env steps per job")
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
    parser.add_argument("--no-figures", action="store_true", help="skip the speed / latent figures")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    env_kwargs = _parse_overrides(args.env_kwargs).get("*", {})
    if args.threads is not None and args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    thread_kwargs = {} if args.threads is None else {"threads": args.threads}
    # `kill` (or a scheduler's time limit) stops the workers too, like Ctrl-C; checkpoints stay for a rerun.
    signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    summary = run_grid(
        args.algos, args.seeds, args.env, args.n_timesteps, args.out,
        backend=args.backend, max_workers=args.max_workers, ray_address=args.ray_address,
        status_every=args.status_every, hyperparams=_parse_overrides(args.hyperparams), figures=not args.no_figures,
        eval_freq=args.eval_freq, eval_episodes=args.eval_episodes, final_episodes=args.final_episodes,
        few_shot_episodes=args.few_shot, env_kwargs=env_kwargs, gym_packages=tuple(args.gym_packages), device=args.device,
        checkpoint_replay_buffer=not args.no_replay_checkpoint, **thread_kwargs,
    )
    print(markdown_table(summary))
    return summary


if __name__ == "__main__":
    main()
