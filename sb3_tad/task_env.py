"""The training env as TAD sees it: SB3's wrapping plus the previous reward, its task distribution, the checks
that the task labels a ``task_loss`` needs exist, and the signature that ties a checkpoint to its training tasks."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.patch_gym import _patch_env

from tad_envs.wrappers import RewardObservationWrapper, VecRewardObservation, is_reward_informed


def _task_distribution(env: VecEnv) -> Any:
    try:
        return env.get_attr("task_distribution", indices=[0])[0]
    except AttributeError:
        return None


def _env_id(env: VecEnv) -> str | None:
    """The gymnasium id of the VecEnv's first env, None when it was not made from an id."""
    try:
        spec = env.get_attr("spec", indices=[0])[0]
    except AttributeError:
        return None
    return getattr(spec, "id", None)


def task_signature(distribution: Any) -> str | None:
    """A digest of a task distribution's training tasks (names and parameters, in order); None without one.

    Two distributions with the same signature train on the same tasks under the same labels, so a checkpoint
    can continue on either; :meth:`TAD.load` compares it with the signature stored at training time.
    """
    if distribution is None:
        return None
    from tad_envs.core import jsonable

    tasks = [[task.name, jsonable(task.as_dict())] for task in distribution.tasks("train")]
    return hashlib.sha1(json.dumps(tasks, sort_keys=True).encode()).hexdigest()[:16]


def _describe_distribution(env_id: str | None, distribution: Any) -> str:
    if distribution is None:
        return f"{env_id or 'an env'} (no task distribution)"
    names = ", ".join(task.name for task in distribution.tasks("train")[:6])
    more = ", ..." if distribution.n_train > 6 else ""
    return f"{env_id or type(distribution).__name__} ({distribution.n_train} train tasks: {names}{more})"



def wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
    """SB3's wrapping (``BaseAlgorithm._wrap_env``), plus the previous-reward observation when the env lacks it."""
    if not isinstance(env, VecEnv):
        env = _patch_env(env)
        if monitor_wrapper and not is_wrapped(env, Monitor):
            env = Monitor(env)  # below the reward wrapper: it records the env's own returns
        if not is_reward_informed(env) and not isinstance(env.observation_space, spaces.Dict):
            if verbose >= 1:
                print("Wrapping the env with a `RewardObservationWrapper`")
            env = RewardObservationWrapper(env)
    env = BaseAlgorithm._wrap_env(env, verbose, monitor_wrapper)
    if not is_reward_informed(env):
        # VecEnvs, and Dict observations (their keys stay at the top level: SB3 refuses nested Dicts)
        if verbose >= 1:
            print("Wrapping the env with a `VecRewardObservation`")
        env = VecRewardObservation(env)
    return env


def check_task_labels(env: VecEnv, task_loss: str | None, n_tasks: int | None, task_param_dim: int | None) -> tuple[int, int, Any]:
    """``(n_tasks, task_param_dim, task_distribution)`` of a training env, each count inferred from its task
    distribution where None; ``ValueError`` where ``task_loss`` needs labels the env cannot give."""
    dist = _task_distribution(env)
    if n_tasks is None:
        n_tasks = int(dist.n_train) if dist is not None else 1
    if task_param_dim is None:
        task_param_dim = int(dist.param_dim) if dist is not None else 0
    if task_loss is not None and dist is None and n_tasks <= 1:
        raise ValueError(
            f"task_loss={task_loss!r} needs task labels from info['task_id'] (a tad_envs task distribution), but the "
            "env has no `task_distribution`; use task_loss=None (Dreamer), a tad_envs env, or pass "
            "task_loss_kwargs=dict(n_tasks=...) (and task_param_dim=...) for an env whose infos carry 'task_id' "
            "(and 'task_vector')"
        )
    if task_loss == "param" and task_param_dim < 1:
        raise ValueError("task_loss='param' needs a task parameter vector (task_param_dim >= 1, info['task_vector'])")
    if task_loss is not None:
        try:
            fixed = env.get_attr("fixed_task_id")
        except AttributeError:
            fixed = []
        unlisted = [i for i, task_id in enumerate(fixed) if task_id == -1]
        if unlisted:
            raise ValueError(
                f"task_loss={task_loss!r} needs labelled training tasks, but env(s) {unlisted} are pinned to "
                "explicit task parameters (gym.make(..., task={...})) that are not a listed task of their split, "
                "so info['task_id'] is -1; pin a listed task instead (gym.make(..., split='train') then "
                "reset(options={'task_id': k}) or vec_env.env_method('pin_task', k)), or use task_loss=None (Dreamer, "
                "DreamerWithReward), which trains on any task"
            )
    return int(n_tasks), int(task_param_dim), dist


def step_labels(infos: list[dict[str, Any]], task_loss: str | None, n_tasks: int) -> list[dict[str, Any]]:
    """The infos of one collection step as the replay buffer stores them.

    With a task term every info must carry ``task_id`` (``ValueError`` naming the env otherwise). Without one the
    labels only balance sampling: a task that is not a listed training task (an explicit ``task=`` pin gives
    ``task_id`` -1, a test-split env its test index) is stored as task 0.
    """
    if task_loss is not None:
        for i, info in enumerate(infos):
            if "task_id" not in info:
                raise ValueError(
                    f"task_loss={task_loss!r} needs info['task_id'] on every step, but env {i}'s info has none "
                    f"(keys: {sorted(info)}); use a tad_envs task distribution or task_loss=None"
                )
        return infos
    return [{**info, "task_id": 0} if "task_id" in info and not 0 <= int(info["task_id"]) < n_tasks else info for info in infos]


def check_same_tasks(path: Any, model: Any) -> None:
    """``ValueError`` when a loaded ``model``'s env has other training tasks than the checkpoint at ``path`` stored
    (its :func:`task_signature`); checkpoints saved before the signature existed pass."""
    saved = model.__dict__.get("_task_signature")
    if model.env is None or saved is None:
        return
    dist = _task_distribution(model.env)
    current = task_signature(dist)
    if current is not None and current != saved:
        raise ValueError(
            f"checkpoint {str(path)!r} was trained on {model.__dict__.get('_env_id') or 'another env'} "
            f"(task signature {saved}), but the env given to load is {_describe_distribution(_env_id(model.env), dist)} "
            f"(task signature {current}): its training tasks differ, so the task labels and the learned "
            "latent would not match; load with an env of the distribution it was trained on"
        )
