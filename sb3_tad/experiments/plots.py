"""Figures: learning curves, speed against time per task, latent embeddings, real vs imagined frames.

* :func:`plot_learning_curves`: return vs env steps, train and test panels, mean +- std over seeds
  (what :mod:`sb3_tad.experiments.grid` writes as ``learning_curves.png``);
* :func:`speed_traces` + :func:`plot_speed_vs_time`: the agent's speed per step in each task, with
  the task's target speed dashed (the paper's "speed vs timestep" figure);
* :func:`plot_speed_vs_target`: the same traces as each task's settled speed against its target speed, one point
  per task (the goal-velocity figure of meta-RL papers; HalfCheetah-Vel's 30 test goals);
* :func:`height_traces` + :func:`plot_height_vs_time`: the walker's torso height per step in each task (what tells
  walking from lying down on the walker pairs);
* :func:`collect_latents` + :func:`plot_latent_embedding`: a 2-D t-SNE / PCA of the recurrent state
  coloured by task (the paper's t-SNE figure; past ``MAX_LEGEND_TASKS`` tasks with one parameter, coloured by
  it on a colour scale). For TAD the state is the world model's ``[h, s]``;
  any recurrent SB3 model works (RecurrentPPO: its LSTM hidden state);
* :func:`imagine_frames` + :func:`plot_frame_strip` (:mod:`sb3_tad.experiments.frames`, re-exported): a pixel
  TAD run's real frames against the world model's open-loop prediction (posterior on the first ``context`` frames,
  then the prior with the real actions), as in Dreamer's videos.

Command line (a saved run, found like ``python -m sb3_tad.experiments.evaluation`` finds it)::

    python -m sb3_tad.experiments.plots speed   --algo tad --env TadCheetahSpeed-v0 -f logs --out speed.png
    python -m sb3_tad.experiments.plots goal-speed --algo tad --env TadHalfCheetahVel-v0 -f logs --out goal_speed.png
    python -m sb3_tad.experiments.plots height  --algo tad --env TadWalkerWalkProstrate-v0 -f logs --out height.png
    python -m sb3_tad.experiments.plots latents --algo tad --env TadCheetahSpeed-v0 -f logs --out tsne.png
    python -m sb3_tad.experiments.plots frames  --algo tad --env TadCheetahSpeed-v0 -f logs --out frames.png
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_tad.experiments.evaluation import EnvSpec, load_run, make_eval_env
from sb3_tad.experiments.frames import imagine_frames, plot_frame_strip
from sb3_tad.experiments.mpl import _pyplot, _save

SPEED_TARGET_KEYS = ("a", "velocity", "speed", "goal_velocity")
MAX_LEGEND_TASKS = 10  # past this many tasks a latent figure colours by the task parameter (when there is one)


# ----------------------------------------------------------------------------- learning curves
def seed_mean_curve(
    seeds: Sequence[Sequence[Mapping[str, Any]]], split: str, budget: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over seeds of one split's curve at every evaluated step, and how many seeds reached it.

    The curve runs to the longest seed's last point: a seed that has not reached a step (still running) drops
    out of that step's mean instead of cutting every seed's curve short. A step evaluated twice in one seed (a
    run resumed from a checkpoint at that step) counts once, with its first value.

    :param seeds: one curve per seed (the harness's ``curve.jsonl`` points); empty curves are skipped
    :param split: ``"train"`` or ``"test"``
    :param budget: the runs' env-step budget, if known: a seed's points at or past it count at the budget, its last
        one winning. An on-policy run stops past its budget (its last rollout is whole), at a step of its own, and
        its final evaluation comes after a periodic one at the budget; without this, finished seeds would not
        share their last step.
    :return: ``(steps, mean, std, n_seeds)``, each of one entry per step, steps ascending
    """
    by_step: dict[int, list[float]] = {}
    for curve in seeds:
        value_at: dict[int, float] = {}
        for point in curve:
            t = int(point["timesteps"])
            if budget is not None and t >= budget:
                value_at[budget] = float(point[split])  # the final evaluation is the seed's last point
            else:
                value_at.setdefault(t, float(point[split]))
        for t, value in value_at.items():
            by_step.setdefault(t, []).append(value)
    steps = sorted(by_step)
    values = [np.asarray(by_step[t]) for t in steps]
    return (
        np.asarray(steps, dtype=np.int64),
        np.array([v.mean() for v in values]),
        np.array([v.std() for v in values]),
        np.array([len(v) for v in values], dtype=np.int64),
    )


def plot_learning_curves(
    curves: Mapping[str, Sequence[Sequence[Mapping[str, Any]]]],
    path: str | os.PathLike,
    splits: Sequence[str] = ("train", "test"),
    title: str | None = None,
    budget: int | Mapping[str, int] | None = None,
) -> Path:
    """Return vs env steps per split, one line per algorithm (mean over seeds, +- std shaded).

    Solid where every seed has reached the step, dashed where only some have (:func:`seed_mean_curve`).

    :param curves: label -> one curve per seed; a curve is a list of points
        ``{"timesteps": t, "train": mean, "test": mean, ...}`` (the harness's ``curve.jsonl``)
    :param path: PNG to write
    :param splits: one panel per split
    :param title: figure title
    :param budget: the runs' env-step budget, or each label's: final evaluations past it are drawn at it
        (:func:`seed_mean_curve`)
    """
    if not curves:
        raise ValueError("no curves to plot")
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(splits), figsize=(5.5 * len(splits), 4), squeeze=False)
    for ax, split in zip(axes[0], splits):
        for label, seeds in curves.items():
            seeds = [c for c in seeds if c]
            if not seeds:
                continue
            label_budget = budget.get(label) if isinstance(budget, Mapping) else budget
            steps, mean, std, n = seed_mean_curve(seeds, split, label_budget)
            partial = n < len(seeds)
            marker = "o" if len(steps) < 15 else None
            if partial.any():
                # The dashed line runs under the whole curve; the solid one covers the steps every seed has reached.
                (line,) = ax.plot(steps, mean, "--", marker=marker, label=f"{label} ({len(seeds)}; dashed: fewer seeds)")
                ax.plot(steps, np.where(partial, np.nan, mean), color=line.get_color())
            else:
                (line,) = ax.plot(steps, mean, marker=marker, label=f"{label} ({len(seeds)})")
            ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        ax.set_title(f"{split} tasks")
        ax.set_xlabel("env steps")
        ax.set_ylabel("zero-shot return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


# ----------------------------------------------------------------------------- rollouts per task
def split_tasks(env: EnvSpec, split: str, env_kwargs: Mapping[str, Any] | None = None) -> list[Any]:
    """The tasks of ``split``, in task-id order."""
    probe = make_eval_env(env, split, None, 1, env_kwargs)
    try:
        return list(probe.get_attr("task_distribution")[0].tasks(split))
    finally:
        probe.close()


def _rollout_per_task(
    model: BaseAlgorithm,
    env: EnvSpec,
    split: str,
    on_step: Callable[[int, np.ndarray, Any, dict[str, Any]], None],
    max_steps: int | None,
    deterministic: bool,
    seed: int,
    env_kwargs: Mapping[str, Any] | None,
    wrapper_class: Callable[[gym.Env], gym.Env] | None,
    vec_normalize: Any = None,
) -> list[Any]:
    """One episode in every task of ``split`` at once (env ``i`` pinned to task ``i``).

    ``on_step(step, active_envs, state, infos)`` sees the model's state after each ``predict`` and the
    infos of the step. Returns the split's tasks.
    """
    tasks = split_tasks(env, split, env_kwargs)
    venv = make_eval_env(env, split, model.observation_space, len(tasks), env_kwargs, wrapper_class, vec_normalize)
    try:
        for k in range(len(tasks)):
            venv.env_method("pin_task", k, indices=[k])
        venv.seed(seed)
        obs = venv.reset()
        state, starts = None, np.ones(len(tasks), dtype=bool)
        active = np.ones(len(tasks), dtype=bool)
        step = 0
        while active.any() and (max_steps is None or step < max_steps):
            action, state = model.predict(obs, state=state, episode_start=starts, deterministic=deterministic)
            obs, _, done, infos = venv.step(action)
            starts = np.zeros(len(tasks), dtype=bool)
            on_step(step, active.copy(), state, infos)
            active &= ~done
            step += 1
    finally:
        venv.close()
    return list(tasks)


# ----------------------------------------------------------------------------- speed vs time
class _StepInfoWrapper(gym.Wrapper):
    """Adds ``info[key] = self._value(info)``, read right after each step (before a VecEnv's auto-reset)."""

    key = ""

    def _value(self, info: Mapping[str, Any]) -> float:
        raise NotImplementedError

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info[self.key] = self._value(info)
        return obs, reward, terminated, truncated, info


class SpeedInfoWrapper(_StepInfoWrapper):
    """Adds ``info["speed"]``, read right after each step (before a VecEnv's auto-reset).

    The speed is ``info["x_velocity"]`` (Gymnasium MuJoCo), else dm_control's ``physics.speed()``
    (cheetah) or ``physics.horizontal_velocity()`` (walker), else ``speed_fn(env)``.

    :param env: the env
    :param speed_fn: ``f(unwrapped env) -> float`` for envs none of the above covers
    """

    key = "speed"

    def __init__(self, env: gym.Env, speed_fn: Callable[[gym.Env], float] | None = None) -> None:
        super().__init__(env)
        self.speed_fn = speed_fn

    def _value(self, info: Mapping[str, Any]) -> float:
        if self.speed_fn is not None:
            return float(self.speed_fn(self.env.unwrapped))
        if "x_velocity" in info:
            return float(info["x_velocity"])
        physics = getattr(self.env.unwrapped, "physics", None)
        for name in ("speed", "horizontal_velocity"):
            if physics is not None and hasattr(physics, name):
                return float(getattr(physics, name)())
        raise ValueError(
            f"cannot read a speed from {self.env.unwrapped}: no info['x_velocity'] and no physics.speed() / "
            "horizontal_velocity(); pass speed_fn"
        )


def _info_traces(
    model: BaseAlgorithm,
    env: EnvSpec,
    split: str,
    key: str,
    wrap_one: Callable[[gym.Env], gym.Env],
    max_steps: int | None,
    deterministic: bool,
    seed: int,
    env_kwargs: Mapping[str, Any] | None,
    wrapper_class: Callable[[gym.Env], gym.Env] | None,
    vec_normalize: Any,
) -> tuple[list[Any], dict[int, np.ndarray]]:
    """``info[key]`` at every step of one zero-shot episode per task; ``wrap_one`` adds the key to each env."""

    def wrap(e: gym.Env) -> gym.Env:
        return wrap_one(wrapper_class(e) if wrapper_class is not None else e)

    values: dict[int, list[float]] = {}

    def on_step(step: int, active: np.ndarray, state: Any, infos: Sequence[dict[str, Any]]) -> None:
        for i in np.flatnonzero(active):
            values.setdefault(int(i), []).append(float(infos[i][key]))

    tasks = _rollout_per_task(model, env, split, on_step, max_steps, deterministic, seed, env_kwargs, wrap, vec_normalize)
    return tasks, {k: np.asarray(values.get(k, [])) for k in range(len(tasks))}


def speed_traces(
    model: BaseAlgorithm,
    env: EnvSpec,
    split: str = "test",
    max_steps: int | None = None,
    deterministic: bool = True,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    wrapper_class: Callable[[gym.Env], gym.Env] | None = None,
    speed_fn: Callable[[gym.Env], float] | None = None,
    vec_normalize: Any = None,
) -> dict[str, dict[str, Any]]:
    """The agent's speed at every step of one zero-shot episode per task.

    :return: task name -> ``{"speed": array (T,), "target": float or None}``; the target is the
        task's ``a`` / ``velocity`` parameter when it has one
    """
    tasks, speeds = _info_traces(model, env, split, "speed", lambda e: SpeedInfoWrapper(e, speed_fn), max_steps,
                                 deterministic, seed, env_kwargs, wrapper_class, vec_normalize)
    out = {}
    for k, task in enumerate(tasks):
        target = next((float(task.params[key]) for key in SPEED_TARGET_KEYS if key in task.params), None)
        out[task.name] = {"speed": speeds[k], "target": target}
    return out


def _plot_vs_time(traces: Mapping[str, Mapping[str, Any]], key: str, path: str | os.PathLike, title: str) -> Path:
    if not traces:
        raise ValueError(f"no {key} traces to plot")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, trace in traces.items():
        (line,) = ax.plot(np.arange(len(trace[key])), trace[key], label=name, linewidth=1.2)
        if trace.get("target") is not None:
            ax.axhline(trace["target"], color=line.get_color(), linestyle="--", linewidth=1)
    ax.set_xlabel("time step")
    ax.set_ylabel(key)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def plot_speed_vs_time(traces: Mapping[str, Mapping[str, Any]], path: str | os.PathLike, title: str | None = None) -> Path:
    """Speed against time step, one colour per task; the target speed dashed in the same colour."""
    return _plot_vs_time(traces, "speed", path, title or "speed vs time step (dashed: target)")


def speed_against_target(traces: Mapping[str, Mapping[str, Any]], tail: float = 0.5) -> dict[str, np.ndarray]:
    """Each task's mean speed over the last ``tail`` of its episode, beside its target speed.

    The tail skips the start-up, where every agent accelerates from rest, so the number says which speed the
    agent settles at: on a goal-velocity distribution, whether it inferred the task.

    :param traces: :func:`speed_traces`'s output
    :param tail: the part of each episode averaged, in ``(0, 1]``
    :return: ``{"target": (n,), "speed": (n,), "std": (n,)}`` over the tasks that have a target, in order
    """
    if not 0.0 < tail <= 1.0:
        raise ValueError(f"tail must be in (0, 1], got {tail}")
    rows = [(t["target"], t["speed"][-max(1, int(round(tail * len(t["speed"])))):])
            for t in traces.values() if t.get("target") is not None and len(t["speed"])]
    if not rows:
        raise ValueError(f"no task has a target speed (a parameter named {' or '.join(SPEED_TARGET_KEYS)}) to plot against")
    return {"target": np.array([r[0] for r in rows], dtype=float), "speed": np.array([r[1].mean() for r in rows]),
            "std": np.array([r[1].std() for r in rows])}


def plot_speed_vs_target(traces: Mapping[str, Mapping[str, Any]], path: str | os.PathLike, title: str | None = None,
                         tail: float = 0.5) -> Path:
    """Settled speed (mean, with its std, over the last ``tail`` of the episode) against each task's target speed.

    The diagonal is the perfect agent; a Markovian or task-blind policy draws a horizontal line.
    """
    points = speed_against_target(traces, tail)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 5))
    lo = min(points["target"].min(), (points["speed"] - points["std"]).min(), 0.0)
    hi = max(points["target"].max(), (points["speed"] + points["std"]).max())
    ax.plot([lo, hi], [lo, hi], color="grey", linestyle="--", linewidth=1, label="speed = target")
    ax.errorbar(points["target"], points["speed"], yerr=points["std"], fmt="o", markersize=4, capsize=2,
                label=f"mean ± std over the last {tail:.0%} of the episode")
    ax.set_xlabel("target speed")
    ax.set_ylabel("speed")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "settled speed vs target speed")
    return _save(fig, path)


# ----------------------------------------------------------------------------- torso height vs time
def torso_height(env: gym.Env) -> float:
    """dm_control's ``physics.torso_height()`` of an (unwrapped) env (the walker's)."""
    physics = getattr(env, "physics", None)
    if physics is None or not hasattr(physics, "torso_height"):
        raise ValueError(f"cannot read a torso height from {env}: no physics.torso_height() (dm_control's walker); "
                         "pass height_fn")
    return float(physics.torso_height())


class HeightInfoWrapper(_StepInfoWrapper):
    """Adds ``info["height"]``, read right after each step (before a VecEnv's auto-reset).

    :param env: the env
    :param height_fn: ``f(unwrapped env) -> float``; default :func:`torso_height`
    """

    key = "height"

    def __init__(self, env: gym.Env, height_fn: Callable[[gym.Env], float] | None = None) -> None:
        super().__init__(env)
        self.height_fn = height_fn or torso_height

    def _value(self, info: Mapping[str, Any]) -> float:
        return float(self.height_fn(self.env.unwrapped))


def height_traces(
    model: BaseAlgorithm,
    env: EnvSpec,
    split: str = "test",
    max_steps: int | None = None,
    deterministic: bool = True,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    wrapper_class: Callable[[gym.Env], gym.Env] | None = None,
    height_fn: Callable[[gym.Env], float] | None = None,
    vec_normalize: Any = None,
) -> dict[str, dict[str, Any]]:
    """The torso height at every step of one zero-shot episode per task.

    :return: task name -> ``{"height": array (T,)}``
    """
    tasks, heights = _info_traces(model, env, split, "height", lambda e: HeightInfoWrapper(e, height_fn), max_steps,
                                  deterministic, seed, env_kwargs, wrapper_class, vec_normalize)
    return {task.name: {"height": heights[k]} for k, task in enumerate(tasks)}


def plot_height_vs_time(traces: Mapping[str, Mapping[str, Any]], path: str | os.PathLike, title: str | None = None) -> Path:
    """Torso height against time step, one colour per task."""
    return _plot_vs_time(traces, "height", path, title or "torso height vs time step")


# ----------------------------------------------------------------------------- latent embedding
def latent_from_state(model: BaseAlgorithm, state: Any) -> np.ndarray:
    """The recurrent state of each env as one vector, shape ``(n_envs, D)``.

    TAD / Dreamer: the world model's features ``[h, s]``; RecurrentPPO: the actor LSTM's hidden state.
    """
    from sb3_tad.policies import TADPolicy

    if isinstance(getattr(model, "policy", None), TADPolicy):
        deter, stoch = state.deter, state.stoch
        return np.concatenate([np.asarray(deter), np.asarray(stoch)], axis=-1)
    if state is None:
        raise TypeError(f"{type(model).__name__} is not recurrent (predict returns no state): there is no latent to embed")
    hidden = np.asarray(state[0])  # sb3-contrib: (n_layers, n_envs, hidden)
    if hidden.ndim != 3:
        raise TypeError(f"unsupported recurrent state of {type(model).__name__}: first array has shape {hidden.shape}")
    return hidden.transpose(1, 0, 2).reshape(hidden.shape[1], -1)


def collect_latents(
    model: BaseAlgorithm,
    env: EnvSpec,
    split: str = "test",
    skip: int = 10,
    max_steps: int | None = None,
    deterministic: bool = True,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    wrapper_class: Callable[[gym.Env], gym.Env] | None = None,
    vec_normalize: Any = None,
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Latents of one zero-shot episode per task.

    :param skip: steps dropped at the start of each episode (the latent has not seen a reward yet)
    :return: ``(latents (N, D), task index (N,), task names)``
    """
    latents: list[np.ndarray] = []
    labels: list[int] = []

    def on_step(step: int, active: np.ndarray, state: Any, infos: Sequence[dict[str, Any]]) -> None:
        z = latent_from_state(model, state)  # every step, so a non-recurrent model fails at once
        if step < skip:
            return
        for i in np.flatnonzero(active):
            latents.append(z[i])
            labels.append(int(i))

    tasks = _rollout_per_task(model, env, split, on_step, max_steps, deterministic, seed, env_kwargs, wrapper_class, vec_normalize)
    if not latents:
        raise ValueError(f"no latents collected: episodes are not longer than skip={skip} steps")
    return np.stack(latents), np.asarray(labels), [t.name for t in tasks]


def embed_2d(latents: np.ndarray, method: str = "tsne", seed: int = 0) -> np.ndarray:
    """2-D t-SNE (perplexity capped for small sets) or PCA of ``latents`` ``(N, D)``."""
    from sklearn.decomposition import PCA
    from sklearn.manifold import TSNE

    latents = np.asarray(latents, dtype=np.float64)
    if latents.ndim != 2 or latents.shape[0] < 3:
        raise ValueError(f"need at least 3 latents of shape (N, D), got {latents.shape}")
    if method == "pca":
        return PCA(n_components=2, random_state=seed).fit_transform(latents)
    if method == "tsne":
        perplexity = float(min(30.0, (latents.shape[0] - 1) / 3))
        return TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(latents)
    raise ValueError(f"unknown method {method!r}: expected 'tsne' or 'pca'")


def scalar_task_values(tasks: Sequence[Any]) -> tuple[np.ndarray, str] | None:
    """The one numeric parameter every task has, when the tasks have exactly one (Vel's goal velocity).

    :return: ``(value per task, parameter name)``, or None when the tasks have several parameters or none
    """
    keys = {tuple(sorted(t.params)) for t in tasks}
    if len(keys) != 1 or len(next(iter(keys))) != 1:
        return None
    (key,) = next(iter(keys))
    try:
        return np.array([float(t.params[key]) for t in tasks]), key
    except (TypeError, ValueError):
        return None


def latent_colours(env: EnvSpec, split: str, env_kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """:func:`plot_latent_embedding`'s colouring for ``split``: by the task parameter past ``MAX_LEGEND_TASKS`` tasks
    that have one (``{"values": ..., "value_name": ...}``), else by task (``{}``)."""
    tasks = split_tasks(env, split, env_kwargs)
    by_value = scalar_task_values(tasks) if len(tasks) > MAX_LEGEND_TASKS else None
    return {"values": by_value[0], "value_name": by_value[1]} if by_value else {}


def plot_latent_embedding(
    latents: np.ndarray,
    labels: np.ndarray,
    path: str | os.PathLike,
    names: Sequence[str] | None = None,
    method: str = "tsne",
    title: str | None = None,
    seed: int = 0,
    values: Sequence[float] | None = None,
    value_name: str = "task parameter",
) -> Path:
    """Scatter of the 2-D embedding of ``latents``, coloured by task.

    :param values: one number per task (``labels`` indexes it): the points are coloured on a colour scale by their
        task's value, with a colour bar instead of a legend, which stays readable for many tasks (Vel's 30 goals)
    :param value_name: the colour bar's label
    """
    labels = np.asarray(labels)
    if values is not None:
        values = np.asarray(values, dtype=float)
        if values.ndim != 1 or labels.max() >= len(values):
            raise ValueError(f"values must hold one number per task: got shape {values.shape} for task labels up to "
                             f"{labels.max()}")
    xy = embed_2d(latents, method, seed)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 5))
    if values is not None:
        points = ax.scatter(xy[:, 0], xy[:, 1], s=6, alpha=0.7, c=values[labels], cmap="viridis")
        fig.colorbar(points, ax=ax, label=value_name)
    else:
        for k in np.unique(labels):
            sel = labels == k
            ax.scatter(xy[sel, 0], xy[sel, 1], s=6, alpha=0.7, label=names[k] if names is not None else f"task {k}")
        ax.legend(fontsize=8, markerscale=2)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title or f"{method.upper()} of the latent, coloured by task")
    return _save(fig, path)


# ----------------------------------------------------------------------------- command line
def main(argv: Sequence[str] | None = None) -> Path:
    """Draw a figure of a saved run: ``speed``, ``goal-speed``, ``height``, ``latents`` or ``frames``."""
    parser = argparse.ArgumentParser(prog="python -m sb3_tad.experiments.plots", description=main.__doc__)
    parser.add_argument("figure", choices=["speed", "goal-speed", "height", "latents", "frames"])
    parser.add_argument("--algo", required=True)
    parser.add_argument("--env", required=True)
    parser.add_argument("--model", default=None, help="a .zip (default: found in the rl_zoo3 log folder)")
    parser.add_argument("-f", "--folder", default="logs")
    parser.add_argument("--exp-id", type=int, default=0)
    parser.add_argument("--load-best", action="store_true")
    parser.add_argument("--split", default="test", choices=["train", "test"])
    parser.add_argument("--method", default="tsne", choices=["tsne", "pca"], help="latents: embedding method")
    parser.add_argument("--task-id", type=int, default=0, help="frames: task to imagine")
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True, help="PNG to write")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)

    import tad_envs  # noqa: F401

    model, kw = load_run(args.algo, args.env, args.model, args.folder, args.exp_id, args.load_best)
    common = {"seed": args.seed, "env_kwargs": kw["env_kwargs"]}
    if args.figure in ("speed", "goal-speed"):
        traces = speed_traces(model, args.env, args.split, args.max_steps, wrapper_class=kw["wrapper_class"],
                              vec_normalize=kw["vec_normalize"], **common)
        draw = plot_speed_vs_time if args.figure == "speed" else plot_speed_vs_target
        path = draw(traces, args.out, title=f"{args.algo} on {args.env} ({args.split})")
    elif args.figure == "height":
        traces = height_traces(model, args.env, args.split, args.max_steps, wrapper_class=kw["wrapper_class"],
                               vec_normalize=kw["vec_normalize"], **common)
        path = plot_height_vs_time(traces, args.out, title=f"{args.algo} on {args.env} ({args.split})")
    elif args.figure == "latents":
        z, labels, names = collect_latents(model, args.env, args.split, max_steps=args.max_steps,
                                           wrapper_class=kw["wrapper_class"], vec_normalize=kw["vec_normalize"], **common)
        path = plot_latent_embedding(z, labels, args.out, names, args.method,
                                     title=f"{args.algo} on {args.env} ({args.split})",
                                     **latent_colours(args.env, args.split, kw["env_kwargs"]))
    else:
        real, imagined = imagine_frames(model, args.env, args.split, args.task_id, **common)
        path = plot_frame_strip(real, imagined, args.out, context=5)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
