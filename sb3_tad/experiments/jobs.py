"""One harness job: an algorithm, a seed, an env id and a budget, trained the way rl_zoo3 does and evaluated zero-shot
per split as it goes (:mod:`sb3_tad.experiments.grid` runs many).

Each job builds its model from ``zoo_configs/<algo>.yml`` (wrappers, normalisation, schedules, ``policy_kwargs``),
trains for the budget and, every ``eval_freq`` env steps, evaluates zero-shot on the train *and* test splits
(:func:`sb3_tad.experiments.evaluation.evaluate_task_distribution`), appends the point to its learning curve and
checkpoints (model, replay buffer, ``VecNormalize``) so an interrupted run resumes where it stopped; a job with
``checkpoint_seconds`` also checkpoints when that much wall time has passed since its last one (a slow run, planning
or pixels, then loses at most that much when it is stopped). Layout::

    jobs/<algo>_s<seed>/curve.jsonl        one line per evaluation (appended as it goes)
    jobs/<algo>_s<seed>/checkpoint.json    the latest complete checkpoint (written atomically)
    jobs/<algo>_s<seed>/result.json        the finished job: final evaluation + curve
    jobs/<algo>_s<seed>/zoo/               rl_zoo3's layout: the final model, config.yml, monitor log
"""


from __future__ import annotations

import argparse
import copy
import importlib
import json
import os
import shutil
import sys
import time
import traceback
from collections.abc import Mapping
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_tad.checkpoints import atomic_write_json

DEFAULT_GYM_PACKAGES: tuple[str, ...] = ("tad_envs",)


# ----------------------------------------------------------------------------- jobs
@dataclass(frozen=True)
class Job:
    """One training run of the grid.

    :param algo: zoo name (``sb3_tad.experiments.zoo.ALGORITHMS``)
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
    :param checkpoint_seconds: also checkpoint between evaluations once this many wall seconds have passed since
        the last checkpoint (None: at evaluations only)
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
    checkpoint_seconds: float | None = None

    def __post_init__(self) -> None:
        if self.checkpoint_seconds is not None and not self.checkpoint_seconds > 0:
            raise ValueError(f"checkpoint_seconds must be > 0 (or None: at evaluations only), got {self.checkpoint_seconds}")

    @property
    def name(self) -> str:
        return f"{self.algo}_s{self.seed}"

    @property
    def dir(self) -> Path:
        return Path(self.out_dir) / "jobs" / self.name

    @property
    def result_path(self) -> Path:
        return self.dir / "result.json"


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


def write_progress(job: Job, timesteps: int, phase: str | None = None) -> None:
    """``progress.json``, read by the grid's status line: the job's env steps so far and its budget, and what it
    does once past training (``phase``, e.g. ``"final evaluation"``; absent while it trains)."""
    progress: dict[str, Any] = {"timesteps": int(timesteps), "total": job.n_timesteps}
    if phase is not None:
        progress["phase"] = phase
    atomic_write_json(job.dir / "progress.json", progress)


class TaskCurveCallback(BaseCallback):
    """Every ``eval_freq`` env steps: evaluate on train and test, append to ``curve.jsonl``, checkpoint.

    :param job: the job (paths, evaluation sizes, env kwargs)
    :param eval_kwargs: ``wrapper_class`` (and the like) for :func:`evaluate_task_distribution`
    :param save_replay_buffer: checkpoint the replay buffer too (off-policy algorithms)
    :param progress_every: env steps between writes of ``progress.json`` (default: 1% of the budget)
    :param elapsed: seconds the job had run at the checkpoint it resumes from (``checkpoint.json``'s
        ``wall_seconds``), so that ``wall_time`` and :attr:`elapsed_s` count the whole run
    """

    def __init__(
        self, job: Job, eval_kwargs: Mapping[str, Any], save_replay_buffer: bool, progress_every: int | None = None,
        elapsed: float = 0.0,
    ):
        super().__init__(verbose=0)
        self.job = job
        self.eval_kwargs = dict(eval_kwargs)
        self.save_replay_buffer = save_replay_buffer
        self.progress_every = progress_every or max(1, job.n_timesteps // 100)
        self.curve_path = job.dir / "curve.jsonl"
        self._next_eval = 0
        self._next_progress = 0
        # A resumed job's clock starts at the seconds its checkpoint had run, so curve times and train_seconds
        # count the whole run (what a stopped process did after its last checkpoint is redone, not counted).
        self._t0 = time.time() - elapsed
        self._last_checkpoint = time.time()
        self._checkpointed_at = -1  # env steps of this process's last checkpoint
        self._eval_envs: dict[tuple[str, int], Any] = {}

    def _init_callback(self) -> None:
        # BaseCallback.num_timesteps is only synced at the first step; read the model's (restored) count.
        steps = self.model.num_timesteps
        # Resume: the next evaluation is the first multiple of eval_freq after the restored step count.
        self._next_eval = (steps // self.job.eval_freq + 1) * self.job.eval_freq
        self._next_progress = steps

    def _on_training_start(self) -> None:
        # The untrained point starts the curve; a job resumed from its step-0 checkpoint already has it.
        if self.model.num_timesteps == 0 and not _read_curve(self.curve_path):
            self.evaluate_and_checkpoint()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next_progress:
            self._write_progress()
            self._next_progress = self.num_timesteps + self.progress_every
        if self.num_timesteps >= self._next_eval:
            self.evaluate_and_checkpoint()
            self._next_eval += self.job.eval_freq
        return True

    def _on_rollout_end(self) -> None:
        # At a rollout's end, not mid-rollout: the resumed run then collects in the same chunks (train_freq,
        # n_steps) and ends at the budget, not past it.
        timed = self.job.checkpoint_seconds
        due = timed is not None and time.time() - self._last_checkpoint >= timed
        if due and self.model.num_timesteps != self._checkpointed_at:
            self.checkpoint()

    def _write_progress(self) -> None:
        write_progress(self.job, self.model.num_timesteps)

    def _eval_env(self, split: str, n_episodes: int) -> Any:
        """The split's evaluation VecEnv, built once (MuJoCo / dm_control envs are slow to build)."""
        from stable_baselines3.common.vec_env import VecNormalize

        from sb3_tad.experiments.evaluation import default_n_envs, make_eval_env

        key = (split, n_episodes)
        if key not in self._eval_envs:
            n_tasks = len(self.model.get_env().get_attr("task_distribution", indices=[0])[0].tasks(split))
            self._eval_envs[key] = make_eval_env(
                self.job.env_id, split, self.model.observation_space, default_n_envs(n_tasks * n_episodes),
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
        from sb3_tad.experiments.evaluation import evaluate_task_distribution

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
        point = {"timesteps": int(self.model.num_timesteps), "wall_time": self.elapsed_s, "episodes": n_episodes}
        for split, r in results.items():
            point[split] = r["mean"]
            point[f"{split}_std"] = r["std"]
            point[f"{split}_tasks"] = [t["mean"] for t in r["tasks"]]
        with open(self.curve_path, "a") as f:
            f.write(json.dumps(point) + "\n")

    @property
    def elapsed_s(self) -> float:
        """Seconds of this job so far, over every process that ran it (up to each one's last checkpoint)."""
        return time.time() - self._t0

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
        self._point_at(name)

    def repoint(self) -> None:
        """Point ``checkpoint.json`` again at the latest checkpoint, with the curve and the clock as they are now
        (the weights have not changed since it was written: after the final evaluation)."""
        self._point_at(json.loads((self.job.dir / "checkpoint.json").read_text())["folder"])

    def _point_at(self, name: str) -> None:
        pointer = self.job.dir / "checkpoint.json"
        previous = json.loads(pointer.read_text())["folder"] if pointer.is_file() else None
        n_points = len(_read_curve(self.curve_path))
        atomic_write_json(pointer, {"folder": name, "timesteps": int(self.model.num_timesteps), "curve_points": n_points,
                                    "wall_seconds": self.elapsed_s})
        if previous and previous != name:
            shutil.rmtree(self.job.dir / previous, ignore_errors=True)
        self._last_checkpoint = time.time()
        self._checkpointed_at = int(self.model.num_timesteps)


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

    from sb3_tad.experiments.zoo import algorithm_class, config_path, load_hyperparams, register_algorithms

    errors = register_algorithms()
    if job.algo in errors:
        raise ImportError(f"cannot run {job.algo!r}: {errors[job.algo]}")
    conf_file = job.conf_file or str(config_path(job.algo))

    pointer = job.dir / "checkpoint.json"
    trained_agent = ""
    resumed_from = 0
    elapsed = 0.0
    curve_path = job.dir / "curve.jsonl"
    if pointer.is_file():
        ckpt = json.loads(pointer.read_text())
        resumed_from = int(ckpt["timesteps"])
        elapsed = float(ckpt.get("wall_seconds", 0.0))  # checkpoints before it was recorded: this process only
        trained_agent = str(job.dir / ckpt["folder"] / "model.zip")
        # Evaluations after the checkpoint are redone: keep the curve in step with the model.
        points = _read_curve(curve_path)[: int(ckpt["curve_points"])]
        curve_path.write_text("".join(json.dumps(p) + "\n" for p in points))
    elif curve_path.exists():
        curve_path.unlink()
    # The stopped process's count ran past its checkpoint; the status line shows where this one starts.
    write_progress(job, resumed_from)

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
    callback = TaskCurveCallback(
        job, eval_kwargs, save_replay_buffer=is_off_policy and job.checkpoint_replay_buffer, elapsed=elapsed
    )
    remaining = job.n_timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=[*manager.callbacks, callback], reset_num_timesteps=not trained_agent)
    else:
        callback.init_callback(model)
    # The checkpoint the loop took at the budget predates the last rollout's update (SB3 trains after collecting):
    # checkpoint the trained weights, so a job stopped in its final evaluation resumes to evaluate these.
    if remaining > 0:
        callback.checkpoint()
    # A planner's final evaluation can take hours: the status line says so instead of "99%".
    write_progress(job, model.num_timesteps, phase="final evaluation")
    final = callback.evaluate(job.final_episodes, job.few_shot_episodes)
    # The curve ends at the table's numbers: a point the callback took at the budget saw fewer trials
    # (eval_episodes, not final_episodes) and, taken inside the last rollout, a model one update short.
    points = [p for p in _read_curve(curve_path) if p["timesteps"] < model.num_timesteps]
    curve_path.write_text("".join(json.dumps(p) + "\n" for p in points))
    callback.record_point({split: final[split] for split in ("train", "test")}, job.final_episodes)
    callback.repoint()  # with the final point and the clock after it: a longer budget resumes from here
    # rl_zoo3's layout (zoo/<env_id>.zip next to zoo/<env_id>/config.yml and vecnormalize.pkl), so
    # sb3_tad.experiments.evaluation / sb3_tad.experiments.plots / rl_zoo3's enjoy load it with its wrapper and statistics.
    manager.save_trained_model(model)
    result = {
        "job": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(job).items()},
        "timesteps": int(model.num_timesteps),
        "resumed_from": resumed_from,
        "train_seconds": callback.elapsed_s,  # the whole run, resumes included (see TaskCurveCallback)
        "final": final,
        "curve": _read_curve(curve_path),
        "model_path": str(Path(manager.save_path) / f"{job.env_id}.zip"),
    }
    atomic_write_json(job.result_path, result)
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


