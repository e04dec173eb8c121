"""Trained agents that ship: ``trained/<env id>/<algo>.zip`` plus ``trained/<env id>/metadata.json``.

Like rl-baselines3-zoo's trained agents, but small: a shipped zip is an SB3 save of the model with its
**optimiser states emptied** (each optimiser's ``.pth`` entry holds only its hyper-parameters, the state of an
optimiser that has not stepped yet), no replay buffer and none of the collection state (last observation,
episode buffers). It loads with the algorithm's own ``load`` (``TAD.load``, ``Dreamer.load``, SB3's
``SAC.load``...), so ``predict``, ``evaluate_policy`` and rl_zoo3's ``enjoy`` work unchanged; training on from it
restarts the optimisers' moments. An agent that trained behind ``VecNormalize`` (``normalize`` in its config) ships
its run's observation statistics beside it, ``<algo>.vecnormalize.pkl``, which every evaluation here applies (frozen,
raw rewards), as rl_zoo3's ``enjoy`` does. ``metadata.json`` maps each algorithm of the folder to where the agent came from:
the commit and command that trained it, env steps, seed, wall time, its train / test numbers, the export command,
the file's size and sha256, and a ``reference`` recorded on one machine (below).

A MuJoCo rollout amplifies float differences: the same agent, evaluated with other CPU kernels (another CPU's
instruction set, another MuJoCo or BLAS build), acts identically to ~1e-6 for its first steps and then drifts
apart, and its episode returns differ by tens. So ``results`` (the run's own final evaluation) reproduce exactly
only on the machine that trained it. ``reference`` records, for the machine named in it, the first
:data:`PROBE_STEPS` deterministic actions per test task (which every machine must reproduce to :data:`PROBE_ATOL`)
and the per-task test returns of the run's evaluation settings (which that machine reproduces exactly).

Commands::

    # a run's checkpoint -> trained/<env>/<algo>.zip (+ its entry in metadata.json); written atomically
    python -m sb3_tad.experiments.trained export RUN/jobs/tad_s0/ckpt_50000/model.zip --algo tad \\
        --env TadHalfCheetahFwdBack-v0 --commit 16659b9 --command "python -m benchmarks.ladder ..." \\
        --source "learning ladder R3, 50k steps, not the issue-15 grid budget"
    # a finished grid job -> shipped if its final train mean is the best of its row's seeds offered so far
    python -m sb3_tad.experiments.trained promote RUN/jobs/tad_s1 --algo tad --env TadHalfCheetahFwdBack-v0 \\
        --commit 6e452ee --command "python -m sb3_tad.experiments.grid ..." --source "issue-15 Fwd-Back grid, 300k"
    # load every shipped agent with the current code, check its metadata, predict a few steps twice
    python -m sb3_tad.experiments.trained check
    # record each shipped agent's reference (machine, first actions, test returns) on this machine
    python -m sb3_tad.experiments.trained reference
    # the shipped agents of one distribution beside the paper's numbers (what ``make demo`` prints first)
    python -m sb3_tad.experiments.trained table --env TadHalfCheetahFwdBack-v0 --n-episodes 3

Per-task zero-shot table of one agent: ``python -m sb3_tad.experiments.evaluation --algo tad --env
TadHalfCheetahFwdBack-v0 -f trained``; watching it with rl_zoo3: ``python -m sb3_tad.experiments.zoo enjoy --algo tad
--env TadHalfCheetahFwdBack-v0 -f trained``.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tad.checkpoints import atomic_path, atomic_write_json

#: The repository's ``trained/`` folder (absent from a wheel install: pass ``--folder``).
TRAINED_DIR = Path(__file__).resolve().parents[2] / "trained"
METADATA = "metadata.json"

#: Collection state of a run, not part of an agent (SB3 restores each as None).
RUN_STATE = ["_last_obs", "_last_original_obs", "_last_episode_starts", "ep_info_buffer", "ep_success_buffer"]

#: What every metadata entry holds (the test checks them).
REQUIRED_FIELDS = (
    "algo", "label", "class", "env_id", "file", "size_bytes", "sha256", "source", "commit", "command", "env_steps",
    "seed", "train_seconds", "results", "evaluation", "export_command", "exported_with", "reference",
)  # fmt: skip

#: Deterministic steps per test task that ``reference`` records, and how close another machine must act them: the
#: float differences of other kernels grow along a rollout, and over these first steps they stay far below this.
PROBE_STEPS = 10
PROBE_ATOL = 1e-4

#: The paper's numbers (mean over 5 seeds), from ../shared/SPEC-envs.md, "Reference results": label -> return.
PAPER_RESULTS: dict[str, dict[str, Any]] = {
    "TadHalfCheetahFwdBack-v0": {
        "budget": "1e7 env steps",
        "returns": {"TAD-CE": 1455.8, "TAD-SC": 1541.5, "Dreamer": 127.4, "VariBAD": 1177.5},
    },
    "TadCheetahSpeed-v0": {  # its test tasks' returns (the table evaluates the test split)
        "budget": "1e6 env steps, pixels",
        "returns": {"TAD-CE": 909.8, "TAD-SC": 906.7, "Dreamer": 3.0},
    },
    "TadHalfCheetahVel-v0": {  # test tasks, as above; VariBAD's is its zero-shot test return
        "budget": "1e7 env steps",
        "returns": {"TAD-CE": -47.1, "TAD-SC": -49.6, "Dreamer": -169.4, "VariBAD": -58.4},
    },
}


# ----------------------------------------------------------------------------- paths and metadata
def agent_path(folder: str | os.PathLike, env_id: str, algo: str) -> Path:
    return Path(folder) / env_id / f"{algo}.zip"


def stats_path(folder: str | os.PathLike, env_id: str, algo: str) -> Path:
    """Where the run's ``VecNormalize`` statistics ship beside an agent that trained behind one (``normalize``)."""
    return Path(folder) / env_id / f"{algo}.vecnormalize.pkl"


def evaluation_kwargs(folder: str | os.PathLike, env_id: str, algo: str) -> dict[str, Any]:
    """What a shipped agent's evaluation env needs beyond its observation space: the run's ``env_kwargs`` and,
    when it trained behind ``VecNormalize``, the shipped statistics (for :func:`make_eval_env` and
    :func:`evaluate_task_distribution`)."""
    entry = read_metadata(folder, env_id).get(algo, {})
    stats = stats_path(folder, env_id, algo)
    return {
        "env_kwargs": dict((entry.get("job") or {}).get("env_kwargs") or {}),
        "vec_normalize": str(stats) if "vecnormalize" in entry else None,
    }


def read_metadata(folder: str | os.PathLike, env_id: str) -> dict[str, Any]:
    """``folder/env_id/metadata.json`` (algo -> entry); empty when there is none."""
    path = Path(folder) / env_id / METADATA
    return json.loads(path.read_text()) if path.is_file() else {}


def shipped_agents(folder: str | os.PathLike = TRAINED_DIR) -> list[tuple[str, str, Path]]:
    """``(env_id, algo, zip path)`` of every ``folder/<env id>/<algo>.zip``, sorted."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return [(p.parent.name, p.stem, p) for p in sorted(folder.glob("*/*.zip"))]


def is_shipped(folder: str | os.PathLike, env_id: str, algo: str) -> bool:
    """Whether ``folder`` holds the shipped layout for this agent (rather than rl_zoo3's ``folder/algo/env_1/``)."""
    return agent_path(folder, env_id, algo).is_file() and (Path(folder) / env_id / METADATA).is_file()


def sha256(path: str | os.PathLike) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x, default=str))


def _split_numbers(split: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "mean": split["mean"],
        "std": split["std"],
        "tasks": [
            {"task_id": t["task_id"], "name": t["name"], "mean": t["mean"], "std": t["std"],
             "returns": [r[0] for r in t["returns"]]}  # fmt: skip
            for t in split["tasks"]
        ],
    }


# ----------------------------------------------------------------------------- loading
def load_agent(path: str | os.PathLike, algo: str, device: str = "cpu", **kwargs: Any) -> Any:
    """``algorithm_class(algo).load(path)``, with a 1-row replay buffer for off-policy algorithms (nothing to replay)."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    from sb3_tad.experiments.zoo import algorithm_class

    cls = algorithm_class(algo)
    if issubclass(cls, OffPolicyAlgorithm):
        kwargs.setdefault("buffer_size", getattr(cls, "enjoy_buffer_size", 1))
    return cls.load(path, device=device, **kwargs)


# ----------------------------------------------------------------------------- export
def _empty_optimizers(model: Any) -> None:
    """Drop every optimiser's state (Adam's moments and step counts): what remains is an optimiser that has not stepped."""
    from stable_baselines3.common.save_util import recursive_getattr

    names, _ = model._get_torch_save_params()
    for name in names:
        if name != "policy":
            recursive_getattr(model, name).state.clear()


def whole_run_seconds(run: Mapping[str, Any]) -> float:
    """Seconds the whole run trained, from a harness ``result.json``.

    The harness's clock goes on across resumes, so ``train_seconds`` is the whole run; a run from a commit whose
    clock restarted at each resume shows it as a drop of its curve's ``wall_time``, and each stretch before a drop
    is then added, up to its last evaluation (steps redone after a stretch's last checkpoint are not counted).

    :param run: the parsed ``result.json`` (``train_seconds`` and ``curve``)
    :return: seconds of training of all its stretches
    """
    times = [float(point["wall_time"]) for point in run.get("curve", [])]
    earlier = sum(before for before, after in zip(times, times[1:]) if after < before)
    return earlier + float(run["train_seconds"])


def export_agent(
    checkpoint: str | os.PathLike,
    algo: str,
    env_id: str,
    commit: str,
    command: str,
    source: str,
    folder: str | os.PathLike = TRAINED_DIR,
    result: str | os.PathLike | None = None,
    export_command: str | None = None,
    note: str | None = None,
    selection: str | None = None,
) -> tuple[Path, dict[str, Any]]:
    """Write ``folder/env_id/algo.zip`` (policy weights, empty optimisers) and its entry in ``metadata.json``.

    :param checkpoint: the run's model zip (optimisers and all); read only
    :param algo: zoo name (``tad``, ``dreamer``, ``sac``...)
    :param env_id: the distribution it trained on
    :param commit: commit of the code that trained it (resolved to the full hash when git knows it)
    :param command: the command that trained it
    :param source: one line: which run this is (budget, what it is not)
    :param folder: the ``trained/`` folder
    :param result: the harness's ``result.json`` (job spec, train seconds, final numbers); default: the one in the
        checkpoint's job folder (``<job>/ckpt_<steps>/model.zip`` -> ``<job>/result.json``)
    :param export_command: recorded as given (default: this process's command line)
    :param note: anything else a reader of the metadata should know (recorded when given)
    :param selection: how this run was picked among its seeds (e.g. ``"best of 3 seeds (mean 181.2 ± 125.7)"``)
    :return: the zip's path and its metadata entry
    """
    from sb3_tad.experiments.zoo import LABELS, algorithm_class

    checkpoint = Path(os.path.expandvars(str(checkpoint))).expanduser()
    result_path = Path(result) if result is not None else checkpoint.parent.parent / "result.json"
    run = json.loads(result_path.read_text())
    job = run["job"]
    if job["env_id"] != env_id:
        raise ValueError(f"{result_path} is a run on {job['env_id']}, not {env_id}")
    zoo_config_path = result_path.parent / "zoo" / env_id / "config.yml"
    zoo_config = None
    if zoo_config_path.is_file():
        import yaml

        with open(zoo_config_path) as f:
            zoo_config = _jsonable(dict(yaml.load(f, Loader=yaml.UnsafeLoader)))  # rl_zoo3 writes an OrderedDict

    model = load_agent(checkpoint, algo)
    data = json.loads(_zip_member(checkpoint, "data"))
    if "buffer_size" in data:  # off-policy: record the run's, not load_agent's 1-row one
        model.buffer_size = int(data["buffer_size"])
    _empty_optimizers(model)
    buffer = io.BytesIO()
    model.save(buffer, exclude=RUN_STATE)
    path = agent_path(folder, env_id, algo)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())
    # The observation statistics of a run behind VecNormalize are part of its policy: without them it acts on
    # raw observations it never saw. rl_zoo3 keeps them at <model dir>/<env id>/vecnormalize.pkl.
    run_stats = checkpoint.parent / env_id / "vecnormalize.pkl"
    shipped_stats = stats_path(folder, env_id, algo)
    if (zoo_config or {}).get("normalize") and not run_stats.is_file():
        raise FileNotFoundError(f"{checkpoint} trained behind VecNormalize (normalize in its config) but {run_stats} is missing")
    if run_stats.is_file():
        with atomic_path(shipped_stats) as tmp:
            tmp.write_bytes(run_stats.read_bytes())
    else:
        shipped_stats.unlink(missing_ok=True)  # an earlier agent's, which this one does not use
    eval_kwargs = {"env_kwargs": dict(job.get("env_kwargs") or {}),
                   "vec_normalize": str(shipped_stats) if run_stats.is_file() else None}  # fmt: skip

    import stable_baselines3
    import torch

    cls = algorithm_class(algo)
    seed = int(job["seed"])
    entry = {
        "algo": algo,
        "label": LABELS.get(algo, algo),
        "class": f"{cls.__module__}.{cls.__qualname__}",
        "env_id": env_id,
        "file": path.name,
        "size_bytes": path.stat().st_size,
        "sha256": sha256(path),
        **({"vecnormalize": {"file": shipped_stats.name, "sha256": sha256(shipped_stats)}} if run_stats.is_file() else {}),
        "contents": "the model's weights (policy, value or critics, a world model where there is one), optimisers emptied, no replay buffer"
        + (f"; {shipped_stats.name}: the run's VecNormalize statistics" if run_stats.is_file() else ""),
        "source": source,
        "commit": _git("rev-parse", commit) or commit,
        "command": command,
        "job": job,
        "zoo_config": zoo_config,
        "env_steps": int(run["timesteps"]),
        "seed": seed,
        **({"selection": selection} if selection else {}),
        "train_seconds": whole_run_seconds(run),
        "resumed_from": int(run.get("resumed_from", 0)),
        "results": {split: _split_numbers(run["final"][split]) for split in ("train", "test")},
        # sb3_tad.experiments.jobs evaluates at 10_000 + seed, in default_n_envs(n_tasks x n_episodes) envs
        "evaluation": {"n_episodes": int(job["final_episodes"]), "seed": 10_000 + seed, "deterministic": True},
        "checkpoint": str(checkpoint).replace(str(Path.home()), "$HOME"),
        **({"note": note} if note else {}),
        "export_command": export_command or shlex.join(["python", "-m", "sb3_tad.experiments.trained", *sys.argv[1:]]),
        "exported_with": {
            "commit": _git("rev-parse", "HEAD"),
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
        },
    }
    entry["reference"] = reference(load_agent(path, algo), env_id, entry["evaluation"], **eval_kwargs)
    metadata = read_metadata(folder, env_id)
    metadata[algo] = entry
    atomic_write_json(Path(folder) / env_id / METADATA, dict(sorted(metadata.items())))
    return path, entry


#: The fields of a job spec (``result.json`` ``"job"``) that make two runs seeds of one grid row.
ROW_FIELDS = ("algo", "env_id", "n_timesteps", "eval_freq", "eval_episodes", "final_episodes", "few_shot_episodes",
              "hyperparams", "env_kwargs", "conf_file")  # fmt: skip


def same_row(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Whether two job specs are seeds of one grid row (same algorithm, id, budget, evaluation and overrides)."""
    return all(a.get(k) == b.get(k) for k in ROW_FIELDS)


def promote_agent(
    job_dir: str | os.PathLike,
    algo: str,
    env_id: str,
    commit: str,
    command: str,
    source: str,
    folder: str | os.PathLike = TRAINED_DIR,
    note: str | None = None,
    export_command: str | None = None,
) -> tuple[Path, dict[str, Any], bool]:
    """Ship a finished grid job if it is the best seed of its row offered so far, by final **train** mean.

    The test tasks pick nothing. The shipped entry keeps ``candidates`` (seed -> final train mean of every seed of
    the row offered so far), so offering each seed as it finishes ships the best of them, and a machine lost after
    a seed's offer loses nothing of the choice. Offering the shipped seed again changes nothing (an export would
    rewrite the zip with new timestamps). An agent of another row (another budget, say) is replaced.

    :param job_dir: the finished job's folder (``result.json``, ``zoo/<env id>.zip``)
    :return: the shipped zip, its metadata entry and whether this job was exported
    """
    job_dir = Path(os.path.expandvars(str(job_dir))).expanduser()
    result_path = job_dir / "result.json"
    if not result_path.is_file():
        raise FileNotFoundError(f"{job_dir} has no result.json: the job has not finished")
    run = json.loads(result_path.read_text())
    job = run["job"]
    if (job["algo"], job["env_id"]) != (algo, env_id):
        raise ValueError(f"{job_dir} is a {job['algo']} run on {job['env_id']}, not {algo} on {env_id}")
    seed, score = str(job["seed"]), float(run["final"]["train"]["mean"])
    shipped = read_metadata(folder, env_id).get(algo)
    candidates: dict[str, float] = {}
    same = shipped is not None and same_row(shipped["job"], job)
    if same:
        candidates = {str(shipped["seed"]): float(shipped["results"]["train"]["mean"]), **shipped.get("candidates", {})}
    candidates[seed] = score
    best = max(candidates, key=lambda s: (candidates[s], -int(s)))  # a tie keeps the lower seed
    ordered = sorted(candidates, key=int)
    selection = f"best train mean of seeds {', '.join(ordered)} ({', '.join(f'{candidates[s]:.1f}' for s in ordered)})"
    if best != seed or (same and str(shipped["seed"]) == seed):  # the shipped agent stays (a re-offer: as it is)
        metadata = read_metadata(folder, env_id)
        metadata[algo].update(candidates=candidates, selection=selection)
        atomic_write_json(Path(folder) / env_id / METADATA, dict(sorted(metadata.items())))
        return agent_path(folder, env_id, algo), metadata[algo], False
    path, entry = export_agent(
        job_dir / "zoo" / f"{env_id}.zip", algo, env_id, commit, command, source, folder, result_path,
        export_command=export_command, note=note, selection=selection,
    )  # fmt: skip
    metadata = read_metadata(folder, env_id)
    metadata[algo]["candidates"] = candidates
    atomic_write_json(Path(folder) / env_id / METADATA, dict(sorted(metadata.items())))
    return path, metadata[algo], True


def machine() -> dict[str, str]:
    """What decides a rollout's floats: the CPU, the kernels torch dispatches to, the library versions."""
    import platform

    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {
        "cpu": cpu, "cpu_capability": torch.backends.cpu.get_cpu_capability(), "torch": torch.__version__,
        "mujoco": mujoco.__version__, "gymnasium": gymnasium.__version__, "numpy": np.__version__,
        "stable_baselines3": stable_baselines3.__version__,
    }  # fmt: skip


def reference(model: Any, env_id: str, evaluation: Mapping[str, Any], **eval_kwargs: Any) -> dict[str, Any]:
    """This machine's :func:`machine`, the first :data:`PROBE_STEPS` deterministic actions per test task and the
    per-task test returns of ``evaluation`` (``n_episodes``, ``seed``): what ``metadata.json`` records as
    ``reference``. ``eval_kwargs``: :func:`evaluation_kwargs`."""
    from sb3_tad.experiments.evaluation import evaluate_task_distribution

    test = evaluate_task_distribution(
        model, env_id, split="test", n_episodes=int(evaluation["n_episodes"]), seed=int(evaluation["seed"]), **eval_kwargs
    )
    return {
        "machine": machine(),
        "actions": predict_actions(model, env_id, PROBE_STEPS, **eval_kwargs).tolist(),
        "test": [float(t.mean) for t in test.tasks],
    }


def record_references(folder: str | os.PathLike = TRAINED_DIR) -> list[tuple[str, str, dict[str, Any]]]:
    """Re-record the ``reference`` of every shipped agent on this machine (the rest of each entry is kept)."""
    out = []
    for env_id in sorted({env_id for env_id, _, _ in shipped_agents(folder)}):
        metadata = read_metadata(folder, env_id)
        for algo, entry in metadata.items():
            entry["reference"] = reference(
                load_agent(agent_path(folder, env_id, algo), algo), env_id, entry["evaluation"],
                **evaluation_kwargs(folder, env_id, algo),
            )  # fmt: skip
            out.append((env_id, algo, entry["reference"]))
        atomic_write_json(Path(folder) / env_id / METADATA, dict(sorted(metadata.items())))
    return out


def _zip_member(path: Path, name: str) -> bytes:
    import zipfile

    with zipfile.ZipFile(path) as archive:
        return archive.read(name)


# ----------------------------------------------------------------------------- checks
def predict_actions(
    model: Any,
    env_id: str,
    n_steps: int = 20,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    vec_normalize: str | os.PathLike | None = None,
) -> np.ndarray:
    """Deterministic actions of ``n_steps`` on each test task (fresh recurrent state), from seeded resets."""
    from sb3_tad.experiments.evaluation import make_eval_env

    distribution = None
    actions = []
    env = make_eval_env(env_id, "test", model, env_kwargs=env_kwargs, vec_normalize=vec_normalize)
    try:
        distribution = env.get_attr("task_distribution")[0]
        for k in range(len(distribution.tasks("test"))):
            env.env_method("pin_task", k)
            env.seed(seed)
            obs, state, start = env.reset(), None, np.ones(1, dtype=bool)
            for _ in range(n_steps):
                action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
                obs, _, _, _ = env.step(action)
                start = np.zeros(1, dtype=bool)
                actions.append(np.array(action, copy=True))
    finally:
        env.close()
    return np.stack(actions)


def check_agent(folder: str | os.PathLike, env_id: str, algo: str, n_steps: int = 20) -> dict[str, Any]:
    """Load one shipped agent with the current code, check its metadata, predict ``n_steps`` per task twice.

    Raises (``ValueError``, ``KeyError``, ``AssertionError``...) when the file does not load, its metadata is
    incomplete or stale (size / sha256), or two fresh loads act differently.
    """
    path = agent_path(folder, env_id, algo)
    entry = read_metadata(folder, env_id).get(algo)
    if entry is None:
        raise KeyError(f"{path} has no entry in {Path(folder) / env_id / METADATA}")
    missing = [k for k in REQUIRED_FIELDS if k not in entry]
    if missing:
        raise KeyError(f"metadata of {path} lacks {missing}")
    if entry["sha256"] != sha256(path) or entry["size_bytes"] != path.stat().st_size:
        raise ValueError(f"{path} is not the file its metadata describes (sha256 / size differ): re-export it")
    stats = stats_path(folder, env_id, algo)
    if "vecnormalize" in entry:
        if not stats.is_file():
            raise FileNotFoundError(f"{path} trained behind VecNormalize and its statistics {stats} are missing")
        if entry["vecnormalize"]["sha256"] != sha256(stats):
            raise ValueError(f"{stats} is not the file the metadata of {path} describes (sha256 differs): re-export it")
    elif stats.is_file():
        raise ValueError(f"{stats} lies beside {path}, whose metadata names no VecNormalize statistics")
    eval_kwargs = evaluation_kwargs(folder, env_id, algo)
    if (entry["env_id"], entry["algo"], entry["file"]) != (env_id, algo, path.name):
        raise ValueError(f"metadata of {path} names {entry['env_id']}/{entry['file']} ({entry['algo']})")
    first = load_agent(path, algo)
    if type(first).__module__ + "." + type(first).__qualname__ != entry["class"]:
        raise ValueError(f"{path} loads as {type(first).__qualname__}, metadata says {entry['class']}")
    if first.num_timesteps != entry["env_steps"]:
        raise ValueError(f"{path} holds {first.num_timesteps} env steps, metadata says {entry['env_steps']}")
    a = predict_actions(first, env_id, n_steps, **eval_kwargs)
    b = predict_actions(load_agent(path, algo), env_id, n_steps, **eval_kwargs)
    if not np.array_equal(a, b):
        raise AssertionError(f"{path}: two fresh loads predict different deterministic actions")
    recorded = np.asarray(entry["reference"]["actions"])
    probe = predict_actions(first, env_id, PROBE_STEPS, **eval_kwargs)
    if probe.shape != recorded.shape or not np.allclose(probe, recorded, rtol=0.0, atol=PROBE_ATOL):
        worst = float(np.abs(probe - recorded).max()) if probe.shape == recorded.shape else float("nan")
        raise AssertionError(
            f"{path}: its first {PROBE_STEPS} deterministic actions per test task differ from the recorded reference "
            f"by up to {worst:.2e} (tolerance {PROBE_ATOL}): it does not act as the agent that was shipped"
        )
    if not np.all(np.isfinite(a)) or not first.action_space.contains(a[0].reshape(first.action_space.shape).astype(np.float32)):
        raise AssertionError(f"{path}: actions outside the action space")
    return entry


# ----------------------------------------------------------------------------- evaluation and the demo's table
def evaluate_shipped(
    env_id: str,
    folder: str | os.PathLike = TRAINED_DIR,
    algos: Sequence[str] | None = None,
    split: str = "test",
    n_episodes: int | None = None,
    seed: int | None = None,
) -> dict[str, tuple[Any, dict[str, Any]]]:
    """Zero-shot evaluation of the shipped agents of ``env_id``: algo -> (SplitResult, metadata entry).

    ``n_episodes`` and ``seed`` default to the run's own final evaluation (metadata ``evaluation``), which then
    reproduces ``reference["test"]`` on the machine that recorded it (and ``results`` on the one that trained it).
    """
    from sb3_tad.experiments.evaluation import evaluate_task_distribution

    metadata = read_metadata(folder, env_id)
    out = {}
    for algo in algos or sorted(metadata):
        entry = metadata[algo]
        model = load_agent(agent_path(folder, env_id, algo), algo)
        ev = entry["evaluation"]
        out[algo] = (
            evaluate_task_distribution(
                model, env_id, split=split, n_episodes=n_episodes or ev["n_episodes"], seed=ev["seed"] if seed is None else seed,
                **evaluation_kwargs(folder, env_id, algo),
            ),
            entry,
        )
    return out


def _order(algo: str) -> tuple[int, str]:
    return ({"tad": 0, "tad_sc": 1, "dreamer": 2, "dreamer_r": 3}.get(algo, 9), algo)


#: Beyond this many tasks (Vel's 30 test goals) the shipped table gives each agent's worst and best task instead of
#: a column per task.
MAX_TASK_COLUMNS = 6


def _task_cells(tasks: Sequence[Any]) -> list[str]:
    if len(tasks) <= MAX_TASK_COLUMNS:
        return [f"{t.mean:.1f}" for t in tasks]
    worst, best = min(tasks, key=lambda t: t.mean), max(tasks, key=lambda t: t.mean)
    return [f"{worst.mean:.1f} ({worst.name})", f"{best.mean:.1f} ({best.name})"]


def format_shipped_table(env_id: str, evaluated: Mapping[str, tuple[Any, dict[str, Any]]]) -> str:
    """Markdown: per algorithm, the per-task (past :data:`MAX_TASK_COLUMNS` tasks: the worst and the best task's)
    and mean zero-shot returns now, the run's own final numbers, the paper's."""
    from sb3_tad.experiments.results import _pm

    paper = PAPER_RESULTS.get(env_id, {"budget": "", "returns": {}})
    first = next(iter(evaluated.values()))[0]
    task_names = [t.name for t in first.tasks]
    if len(task_names) > MAX_TASK_COLUMNS:
        task_names = [f"worst of {len(task_names)} tasks", "best task"]
    header = ["agent", *task_names, f"{first.split} (mean ± std)", "at training's end", "env steps", "run",
              f"paper ({paper['budget']}, 5 seeds)" if paper["budget"] else "paper"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for algo in sorted(evaluated, key=_order):
        r, entry = evaluated[algo]
        n = sum(len(t.zero_shot) for t in r.tasks)
        ref = entry["results"][r.split]["mean"]
        value = paper["returns"].get(entry["label"])
        row = [entry["label"], *_task_cells(r.tasks), _pm(r.mean, r.std, n), f"{ref:.1f}",
               f"{entry['env_steps'] // 1000}k",
               ", ".join([f"seed {entry['seed']}", *([entry["selection"]] if entry.get("selection") else [])]),
               "—" if value is None else f"{value:.1f}"]  # fmt: skip
        lines.append("| " + " | ".join(row) + " |")
    for label, value in paper["returns"].items():
        if label not in {e["label"] for _, e in evaluated.values()}:
            row = [f"{label} (not shipped)", *[""] * (len(header) - 2), f"{value:.1f}"]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def shipped_report(env_id: str, folder: str | os.PathLike = TRAINED_DIR, n_episodes: int | None = None) -> str:
    """The shipped agents' table with a note on what they are (the demo's first part)."""
    evaluated = evaluate_shipped(env_id, folder, n_episodes=n_episodes)
    entries = [e for _, e in evaluated.values()]
    sources = sorted({e["source"] for e in entries})
    n = sorted({r.tasks[0].returns.shape[0] for r, _ in evaluated.values()})
    return "\n".join([
        f"Shipped agents on {env_id} ({folder}/{env_id}/), zero-shot, deterministic, "
        f"{'/'.join(map(str, n))} episode(s) per task:",
        "",
        format_shipped_table(env_id, evaluated),
        "",
        f"What these agents are: {'; '.join(sources)}. Short runs on this CPU (state observations), not the paper's "
        f"budget ({PAPER_RESULTS.get(env_id, {}).get('budget', 'see SPEC-envs.md')}, 5 seeds); 'at training's end' is the "
        "run's own final evaluation" + (
            "; the table replays its episode seeds, so the two agree on the machine that trained the agent."
            if n_episodes is None else f"; the table plays {n_episodes} episode(s) per task instead, so the two differ."),
    ])  # fmt: skip


# ----------------------------------------------------------------------------- rl_zoo3's enjoy on a shipped agent
@contextlib.contextmanager
def zoo_layout(folder: str | os.PathLike, env_id: str, algo: str) -> Iterator[Path]:
    """A temporary rl_zoo3 log folder holding the shipped agent: ``<tmp>/<algo>/<env>_1/<env>.zip`` and
    ``<env>/config.yml`` (the run's env wrapper), so that rl_zoo3's ``enjoy -f <tmp> --exp-id 1`` runs it."""
    import yaml

    entry = read_metadata(folder, env_id)[algo]
    config = dict(entry.get("zoo_config") or {})
    with tempfile.TemporaryDirectory(prefix="sb3_tad_enjoy_") as tmp:
        run = Path(tmp) / algo / f"{env_id}_1"
        (run / env_id).mkdir(parents=True)
        os.symlink(agent_path(folder, env_id, algo).resolve(), run / f"{env_id}.zip")
        if "vecnormalize" in entry:  # rl_zoo3's enjoy loads <env id>/vecnormalize.pkl when the config normalizes
            os.symlink(stats_path(folder, env_id, algo).resolve(), run / env_id / "vecnormalize.pkl")
        keep = {k: config[k] for k in ("env_wrapper", "normalize", "frame_stack") if config.get(k) is not None}
        (run / env_id / "config.yml").write_text(yaml.safe_dump(keep))
        yield Path(tmp)


# ----------------------------------------------------------------------------- command line
def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_tad.experiments.trained", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True)
    provenance = argparse.ArgumentParser(add_help=False)  # what export and promote record of the run
    provenance.add_argument("--algo", required=True)
    provenance.add_argument("--env", required=True)
    provenance.add_argument("--commit", required=True, help="commit of the code that trained it")
    provenance.add_argument("--command", required=True, dest="train_command", help="the command that trained it")
    provenance.add_argument("--source", required=True, help="one line: which run this is")
    provenance.add_argument("--note", default=None, help="recorded in the metadata")
    provenance.add_argument("-f", "--folder", default=str(TRAINED_DIR))
    p = sub.add_parser("export", parents=[provenance], help="a run's checkpoint -> trained/<env>/<algo>.zip + metadata.json")
    p.add_argument("checkpoint", help="the run's model zip")
    p.add_argument("--result", default=None, help="the run's result.json (default: beside the checkpoint's folder)")
    p.add_argument("--selection", default=None, help="how the run was picked among seeds (recorded)")
    p = sub.add_parser("promote", parents=[provenance],
                       help="a finished grid job -> shipped, if the best seed of its row so far (train mean)")  # fmt: skip
    p.add_argument("job_dir", help="the job's folder: RUN/jobs/<algo>_s<seed>")
    p = sub.add_parser("check", help="load every shipped agent, check its metadata, predict twice")
    p.add_argument("-f", "--folder", default=str(TRAINED_DIR))
    p = sub.add_parser("reference", help="record each shipped agent's machine, first actions and test returns here")
    p.add_argument("-f", "--folder", default=str(TRAINED_DIR))
    p = sub.add_parser("table", help="the shipped agents of one distribution beside the paper's numbers")
    p.add_argument("--env", default="TadHalfCheetahFwdBack-v0")
    p.add_argument("--n-episodes", type=int, default=None, help="per task (default: the run's final evaluation's)")
    p.add_argument("-f", "--folder", default=str(TRAINED_DIR))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)

    import torch

    import tad_envs  # noqa: F401  (registers the suite)

    torch.set_num_threads(1)
    if args.command == "export":
        path, entry = export_agent(args.checkpoint, args.algo, args.env, args.commit, args.train_command, args.source,
                                   args.folder, args.result, note=args.note, selection=args.selection)  # fmt: skip
        print(f"{path}: {entry['size_bytes'] / 1e6:.2f} MB, {entry['label']}, {entry['env_steps']} env steps, "
              f"test {entry['results']['test']['mean']:.1f}")  # fmt: skip
    elif args.command == "promote":
        path, entry, exported = promote_agent(args.job_dir, args.algo, args.env, args.commit, args.train_command,
                                              args.source, args.folder, note=args.note)  # fmt: skip
        print(f"{path}: {'exported' if exported else 'kept'} seed {entry['seed']} ({entry['selection']})")
    elif args.command == "check":
        agents = shipped_agents(args.folder)
        if not agents:
            raise SystemExit(f"no shipped agents under {args.folder}")
        for env_id, algo, path in agents:
            entry = check_agent(args.folder, env_id, algo)
            print(f"ok {path} ({entry['size_bytes'] / 1e6:.2f} MB, {entry['label']}, commit {entry['commit'][:7]})")
    elif args.command == "reference":
        for env_id, algo, ref in record_references(args.folder):
            print(f"{env_id}/{algo}: test {[round(x, 1) for x in ref['test']]} on {ref['machine']['cpu']} "
                  f"({ref['machine']['cpu_capability']}, mujoco {ref['machine']['mujoco']})")  # fmt: skip
    else:
        print(shipped_report(args.env, args.folder, args.n_episodes))


if __name__ == "__main__":
    main()
