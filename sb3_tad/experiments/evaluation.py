"""Zero-shot (and few-shot) evaluation of any SB3 model on a task distribution, per task and per split.

Semantics (the paper's and the meta-RL convention):

* every task of the split is evaluated explicitly, by *pinning* it (``env.pin_task(k)``, sticky
  over the VecEnv's auto-resets); the policy never sees the task: only observations (with the
  previous reward where the model's observation space asks for it) reach ``predict``;
* a **trial** on a task starts from a fresh recurrent state (``episode_start=True``); its first
  episode is the **zero-shot** return, the paper's number;
* ``few_shot_episodes > 0`` continues the same trial for that many more episodes in the same
  task with the recurrent state (TAD's latent, an LSTM's state) *carried over*: at those episode
  boundaries ``episode_start`` stays ``False``, so the policy keeps what it inferred about the
  task, as in RL2 / VariBAD's multi-episode evaluation. For a Markov policy (SAC, PPO) these
  episodes are just more samples;
* ``n_episodes`` independent trials per task give the per-task mean and std; the split's
  aggregate is the mean over tasks of the per-task means (each task weighs the same), with
  the std over all zero-shot episodes of the split.

Command line::

    python -m sb3_tad.experiments.evaluation --algo sac --env TadCheetahSpeed-v0 -f logs --n-episodes 5
    python -m sb3_tad.experiments.evaluation --algo tad --env TadCheetahSpeed-v0 --model run/best_model.zip
    python -m sb3_tad.experiments.evaluation --algo tad --env TadHalfCheetahFwdBack-v0 -f trained   # a shipped agent
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import pickle
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize, VecTransposeImage

from sb3_tad.experiments.results import SplitResult, TaskResult, format_results
from tad_envs.core import SPLITS, check_split
from tad_envs.wrappers import ACTION_KEY, RewardObservationWrapper, is_reward_informed

EnvSpec = str | Callable[[], gym.Env]

__all__ = [
    "EnvSpec", "SplitResult", "TaskResult", "evaluate_splits", "evaluate_task_distribution", "format_results",
    "load_run", "main", "make_eval_env", "needs_reward_observation",
]  # fmt: skip


# ----------------------------------------------------------------------------- env building
def needs_reward_observation(observation_space: spaces.Space) -> bool:
    """Whether a model with this observation space expects :class:`RewardObservationWrapper`'s Dict."""
    return is_reward_informed(observation_space)


def make_eval_env(
    env: EnvSpec,
    split: str = "test",
    observation_space: spaces.Space | BaseAlgorithm | None = None,
    n_envs: int = 1,
    env_kwargs: Mapping[str, Any] | None = None,
    wrapper_class: Callable[[gym.Env], gym.Env] | None = None,
    vec_normalize: str | os.PathLike | VecNormalize | None = None,
    *,
    task_id: int | None = None,
) -> VecEnv:
    """A ``DummyVecEnv`` of ``n_envs`` copies of ``env`` on ``split``, shaped for a model.

    The one-call route to SB3's ``evaluate_policy`` for a reward-informed model (TAD, SAC w/ r...),
    whose policy needs the previous reward in its observation::

        evaluate_policy(model, make_eval_env("TadCheetahSpeed-v0", "test", model, task_id=0))

    :param env: an env id of the suite (made with ``split=split``), or a factory: called as
        ``factory(split=split)`` when it takes a ``split`` argument (an env class of the suite), else
        ``factory()`` and then it must return an env on ``split``
    :param split: ``"train"`` or ``"test"``
    :param observation_space: the model, or its observation space: when that holds
        ``prev_reward`` and the env does not, the env is wrapped in :class:`RewardObservationWrapper`
        (with the previous action when the space has it)
    :param n_envs: number of copies
    :param env_kwargs: extra ``gymnasium.make`` kwargs for an env id (``split`` is set here)
    :param wrapper_class: applied to each env first (e.g. rl_zoo3's ``env_wrapper`` of the run)
    :param vec_normalize: the training run's ``VecNormalize`` (object or ``vecnormalize.pkl``
        path); its observation statistics are applied, frozen, rewards stay raw
    :param task_id: pin every env to this task of ``split`` (sticky over resets); None samples a
        task of the split at each reset
    """
    check_split(split)
    if isinstance(observation_space, BaseAlgorithm):
        observation_space = observation_space.observation_space
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    kwargs = dict(env_kwargs or {})
    if "split" in kwargs and kwargs["split"] != split:
        kwargs.pop("split")  # the split under evaluation wins over the training run's kwargs

    def make_one() -> gym.Env:
        if isinstance(env, str):
            e = gym.make(env, split=split, **kwargs)
        elif callable(env):
            e = env(split=split) if _takes_split(env) else env()
        else:
            raise TypeError(f"env must be an env id or a callable returning a gym.Env, got {type(env).__name__}")
        if not hasattr(e.unwrapped, "task_distribution"):
            raise TypeError(f"{e.unwrapped} has no task_distribution: evaluate_task_distribution needs a tad_envs env")
        actual = getattr(e.unwrapped, "split", None)
        if actual != split:
            raise ValueError(f"the env factory made an env on split {actual!r}, but split {split!r} is being evaluated")
        if wrapper_class is not None:
            e = wrapper_class(e)
        if not is_wrapped(e, Monitor):
            e = Monitor(e)  # the env's own returns, below the reward wrapper (what evaluate_policy reports)
        if observation_space is not None and needs_reward_observation(observation_space) and not is_reward_informed(e):
            include_action = isinstance(observation_space, spaces.Dict) and ACTION_KEY in observation_space.spaces
            e = RewardObservationWrapper(e, include_action=include_action)
        return e

    venv: VecEnv = DummyVecEnv([make_one] * n_envs)
    if observation_space is not None and _needs_transpose(venv.observation_space, observation_space):
        venv = VecTransposeImage(venv)
    if vec_normalize is not None:
        if isinstance(vec_normalize, VecNormalize):
            # A copy of the statistics on the new venv (pickling drops the training venv, as save/load do).
            venv_norm: VecNormalize = pickle.loads(pickle.dumps(vec_normalize))
            venv_norm.set_venv(venv)
        else:
            venv_norm = VecNormalize.load(str(vec_normalize), venv)
        venv_norm.training = False  # frozen statistics
        venv_norm.norm_reward = False  # returns in the env's own units
        venv = venv_norm
    if task_id is not None:
        venv.env_method("pin_task", task_id)  # validates the index against the split
    return venv


def _takes_split(factory: Callable[..., gym.Env]) -> bool:
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return False
    return "split" in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def _needs_transpose(env_space: spaces.Space, model_space: spaces.Space) -> bool:
    # The model was trained behind SB3's VecTransposeImage when its image space is channel-first
    # and the env's is channel-last.
    def image_spaces(space: spaces.Space) -> list[spaces.Space]:
        if isinstance(space, spaces.Dict):
            return [s for s in space.spaces.values() if is_image_space(s, check_channels=False)]
        return [space] if is_image_space(space, check_channels=False) else []

    return any(not is_image_space_channels_first(s) for s in image_spaces(env_space)) and all(
        is_image_space_channels_first(s) for s in image_spaces(model_space)
    )


# ----------------------------------------------------------------------------- evaluation
#: most envs an evaluation steps together by default
MAX_EVAL_ENVS = 16


def default_n_envs(n_trials: int, most: int = MAX_EVAL_ENVS) -> int:
    """Envs to step ``n_trials`` trials together: the fewest waves of at most ``most`` envs, trials spread evenly
    over them (20 trials: 2 waves of 10, not 16 then 4, whose second wave would step 12 envs for nothing)."""
    if n_trials < 1 or most < 1:
        raise ValueError(f"n_trials and most must be >= 1, got {n_trials} and {most}")
    waves = -(-n_trials // most)
    return -(-n_trials // waves)


def evaluate_task_distribution(
    model: BaseAlgorithm,
    env: EnvSpec | VecEnv,
    split: str = "test",
    n_episodes: int = 1,
    few_shot_episodes: int = 0,
    deterministic: bool = True,
    seed: int = 0,
    tasks: Sequence[int] | None = None,
    n_envs: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    wrapper_class: Callable[[gym.Env], gym.Env] | None = None,
    vec_normalize: str | os.PathLike | VecNormalize | None = None,
) -> SplitResult:
    """Evaluate ``model`` on every task of ``split``; see the module docstring for the semantics.

    :param model: any SB3 model (``predict(obs, state, episode_start, deterministic)``)
    :param env: an env id of the suite, a factory of an env on ``split``, or a ready ``VecEnv``
        whose envs are all on ``split`` (then ``n_envs``, ``env_kwargs``, ``wrapper_class`` and
        ``vec_normalize`` are ignored)
    :param split: ``"train"`` or ``"test"``
    :param n_episodes: independent trials per task (fresh state each); gives mean and std
    :param few_shot_episodes: episodes after the first of each trial, state carried over
    :param deterministic: deterministic actions
    :param seed: seeds the envs (physics and initial states; trial ``i`` uses ``seed + i``) and the
        policy's action sampling; the caller's global torch / numpy random state is left untouched
    :param tasks: task indices to evaluate (default: all tasks of the split)
    :param n_envs: envs stepped together (default: :func:`default_n_envs`, one per trial in waves of at most
        16); more envs batch the policy's forward passes
    :param env_kwargs: extra ``gymnasium.make`` kwargs for an env id
    :param wrapper_class: wrapper applied to each env (the training run's ``env_wrapper``)
    :param vec_normalize: the training run's ``VecNormalize`` statistics
    :return: per-task and aggregate returns
    """
    check_split(split)
    for name, value, low in (("n_episodes", n_episodes, 1), ("few_shot_episodes", few_shot_episodes, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    if not hasattr(model, "predict") or not hasattr(model, "observation_space"):
        raise TypeError(f"model must be an SB3 model with predict() and observation_space, got {type(model).__name__}")

    vec_env: VecEnv | None
    if isinstance(env, VecEnv):
        vec_env, own_env = env, False
        env_id = str(getattr(vec_env.get_attr("spec")[0], "id", type(vec_env).__name__))
        splits_seen = set(vec_env.get_attr("split"))
        if splits_seen != {split}:
            raise ValueError(f"the VecEnv's envs are on split(s) {sorted(splits_seen)}, but split {split!r} is being evaluated")
        distribution = vec_env.get_attr("task_distribution")[0]
        fixed = vec_env.get_attr("fixed_task")[0]
    else:
        vec_env, own_env = None, True
        env_id = env if isinstance(env, str) else getattr(env, "__name__", type(env).__name__)
        probe = make_eval_env(env, split, None, 1, env_kwargs)
        distribution = probe.get_attr("task_distribution")[0]
        fixed = probe.get_attr("fixed_task")[0]
        probe.close()
    # an env made with task=... runs that one task on every split: it is the only task to evaluate
    all_tasks = [fixed] if fixed is not None else distribution.tasks(split)
    task_ids = list(range(len(all_tasks))) if tasks is None else [int(k) for k in tasks]
    for k in task_ids:
        if fixed is not None and k != 0:
            raise ValueError(f"the env runs the fixed task {fixed.as_dict()}: its only task index is 0, got {k}")
        if fixed is None:
            distribution.task(split, k)  # raises a clear error for a bad index
    slots = [(k, trial) for k in task_ids for trial in range(n_episodes)]
    if vec_env is None:
        n = default_n_envs(len(slots)) if n_envs is None else int(n_envs)
        vec_env = make_eval_env(env, split, model.observation_space, n, env_kwargs, wrapper_class, vec_normalize)  # type: ignore[arg-type]

    per_trial = 1 + few_shot_episodes
    returns = {slot: np.zeros(per_trial) for slot in slots}
    lengths = {slot: np.zeros(per_trial, dtype=np.int64) for slot in slots}
    np_state = np.random.get_state()
    try:
        # Seeded sampling that does not disturb the caller (e.g. a training run evaluating itself).
        with th.random.fork_rng(devices=[]):
            th.manual_seed(seed)
            np.random.seed(seed % 2**32)
            for start in range(0, len(slots), vec_env.num_envs):
                batch = slots[start : start + vec_env.num_envs]
                _run_batch(model, vec_env, batch, per_trial, deterministic, seed + start, returns, lengths, fixed is None)
    finally:
        np.random.set_state(np_state)
        if own_env:
            vec_env.close()

    results = []
    for k in task_ids:
        task = all_tasks[k]
        results.append(
            TaskResult(
                task_id=k,
                name=task.name,
                params=task.as_dict(),
                returns=np.stack([returns[(k, trial)] for trial in range(n_episodes)]),
                lengths=np.stack([lengths[(k, trial)] for trial in range(n_episodes)]),
            )
        )
    return SplitResult(env_id=env_id, split=split, tasks=results, deterministic=deterministic)


def _run_batch(
    model: BaseAlgorithm,
    vec_env: VecEnv,
    batch: list[tuple[int, int]],
    per_trial: int,
    deterministic: bool,
    seed: int,
    returns: dict[tuple[int, int], np.ndarray],
    lengths: dict[tuple[int, int], np.ndarray],
    pin: bool = True,
) -> None:
    """Run one trial per env (env ``i`` on ``batch[i]``'s task, pinned when ``pin``); extra envs repeat the last task."""
    n_envs = vec_env.num_envs
    task_of_env = [batch[min(i, len(batch) - 1)][0] for i in range(n_envs)]
    if pin:
        for i, k in enumerate(task_of_env):
            vec_env.env_method("pin_task", k, indices=[i])
    vec_env.seed(seed)
    obs = vec_env.reset()
    state = None
    # A fresh state for every trial; afterwards never reset it (the few-shot carry).
    episode_start = np.ones(n_envs, dtype=bool)
    done_episodes = np.zeros(n_envs, dtype=np.int64)
    active = np.arange(n_envs) < len(batch)
    ep_return = np.zeros(n_envs)
    ep_length = np.zeros(n_envs, dtype=np.int64)
    while active.any():
        action, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        obs, reward, done, infos = vec_env.step(action)
        episode_start = np.zeros(n_envs, dtype=bool)
        ep_return += reward
        ep_length += 1
        for i in np.flatnonzero(done & active):
            if pin and infos[i].get("task_id", task_of_env[i]) != task_of_env[i]:
                raise RuntimeError(
                    f"env {i} ran task {infos[i]['task_id']} while task {task_of_env[i]} was pinned: "
                    "the env does not honour pin_task"
                )
            slot = batch[i]
            returns[slot][done_episodes[i]] = ep_return[i]
            lengths[slot][done_episodes[i]] = ep_length[i]
            done_episodes[i] += 1
            if done_episodes[i] == per_trial:
                active[i] = False
        ep_return[done] = 0.0
        ep_length[done] = 0


def evaluate_splits(
    model: BaseAlgorithm,
    env: EnvSpec,
    splits: Sequence[str] = SPLITS,
    **kwargs: Any,
) -> dict[str, SplitResult]:
    """:func:`evaluate_task_distribution` on each split; keyword arguments are passed through."""
    return {split: evaluate_task_distribution(model, env, split=split, **kwargs) for split in splits}


# ----------------------------------------------------------------------------- loading a run
def load_run(
    algo: str,
    env_id: str,
    model_path: str | os.PathLike | None = None,
    folder: str | os.PathLike = "logs",
    exp_id: int = 0,
    load_best: bool = False,
    device: str = "auto",
) -> tuple[BaseAlgorithm, dict[str, Any]]:
    """Load a saved model and what its evaluation env needs (the run's wrapper, env kwargs, stats).

    :param algo: zoo name of the algorithm (``sb3_tad.experiments.zoo.ALGORITHMS`` or rl_zoo3's)
    :param env_id: environment id
    :param model_path: a ``.zip``; default: ``folder/env_id/algo.zip`` when ``folder`` holds shipped agents
        (``trained/``, :mod:`sb3_tad.experiments.trained`), else found in rl_zoo3's layout ``folder/algo/env_id_<exp>``;
        a shipped agent's own file loads as shipped (with its ``VecNormalize`` statistics)
    :param folder: rl_zoo3 log folder, or the shipped agents' ``trained/``
    :param exp_id: rl_zoo3 experiment id (0: latest)
    :param load_best: load ``best_model.zip`` instead of the final model
    :param device: torch device
    :return: ``(model, kwargs)`` with ``env_kwargs``, ``wrapper_class``, ``vec_normalize`` for
        :func:`evaluate_task_distribution`
    """
    from rl_zoo3.utils import get_model_path, get_saved_hyperparams, get_wrapper_class
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    from sb3_tad.experiments.zoo import algorithm_class, register_algorithms

    register_algorithms()
    from sb3_tad.experiments.trained import agent_path, evaluation_kwargs, is_shipped, load_agent

    if model_path is not None:  # a shipped agent named by its file is loaded as shipped (its statistics too)
        named = Path(model_path).resolve()
        shipped_folder = named.parents[1] if len(named.parents) > 1 else None
        if shipped_folder is not None and named == agent_path(shipped_folder, env_id, algo) and is_shipped(shipped_folder, env_id, algo):
            folder, model_path = shipped_folder, None
    if model_path is None and is_shipped(folder, env_id, algo):  # the shipped layout: folder/<env id>/<algo>.zip
        model = load_agent(agent_path(folder, env_id, algo), algo, device=device)
        return model, {"wrapper_class": None, **evaluation_kwargs(folder, env_id, algo)}
    if model_path is None:
        from huggingface_sb3 import EnvironmentName

        _, model_path, log_path = get_model_path(exp_id, str(folder), algo, EnvironmentName(env_id), load_best)
    else:
        if not os.path.isfile(model_path):
            raise FileNotFoundError(f"model file {model_path} does not exist")
        log_path = os.path.dirname(os.path.abspath(model_path))
    stats_path = os.path.join(log_path, env_id)
    hyperparams, maybe_stats = get_saved_hyperparams(stats_path, test_mode=True) if os.path.isdir(stats_path) else ({}, None)
    env_kwargs = dict(hyperparams.get("env_kwargs") or {})
    args_path = os.path.join(stats_path, "args.yml")
    if os.path.isfile(args_path):
        # Command-line --env-kwargs of the training run win over the YAML's, as in rl_zoo3's enjoy.
        import yaml

        with open(args_path) as f:
            loaded_args = yaml.load(f, Loader=yaml.UnsafeLoader)  # rl_zoo3 writes python objects there
        if loaded_args.get("env_kwargs"):
            env_kwargs = dict(loaded_args["env_kwargs"])
    cls = algorithm_class(algo)
    load_kwargs: dict[str, Any] = {"device": device}
    if issubclass(cls, OffPolicyAlgorithm):
        load_kwargs["buffer_size"] = getattr(cls, "enjoy_buffer_size", 1)  # no replay memory needed to evaluate
    model = cls.load(model_path, **load_kwargs)
    vec_normalize = None
    if maybe_stats is not None and os.path.isfile(os.path.join(maybe_stats, "vecnormalize.pkl")):
        vec_normalize = os.path.join(maybe_stats, "vecnormalize.pkl")
    return model, {"env_kwargs": env_kwargs, "wrapper_class": get_wrapper_class(hyperparams), "vec_normalize": vec_normalize}


def main(argv: Sequence[str] | None = None) -> dict[str, SplitResult]:
    """Evaluate a saved model on the train and test splits and print the table."""
    from rl_zoo3.utils import StoreDict

    parser = argparse.ArgumentParser(prog="python -m sb3_tad.experiments.evaluation", description=main.__doc__)
    parser.add_argument("--algo", required=True, help="zoo name: tad, sac, sac_r, recurrentppo, ...")
    parser.add_argument("--env", required=True, help="environment id of the suite")
    parser.add_argument("--model", default=None, help="path of a .zip (default: found in the rl_zoo3 log folder)")
    parser.add_argument("-f", "--folder", default="logs", help="rl_zoo3 log folder, or trained/ (the shipped agents)")
    parser.add_argument("--exp-id", type=int, default=0, help="rl_zoo3 experiment id (0: latest)")
    parser.add_argument("--load-best", action="store_true", help="load best_model.zip")
    parser.add_argument("--splits", nargs="+", default=list(SPLITS), choices=SPLITS)
    parser.add_argument("--n-episodes", type=int, default=5, help="independent zero-shot trials per task")
    parser.add_argument("--few-shot", type=int, default=0, help="extra episodes per trial with the state carried over")
    parser.add_argument("--stochastic", action="store_true", help="sample actions")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--json", default=None, help="also write all numbers to this JSON file")
    parser.add_argument(
        "--env-kwargs", type=str, nargs="+", action=StoreDict, default=None, help="env kwargs overriding the run's (key:value)"
    )
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)

    import tad_envs  # noqa: F401  (registers the suite)

    model, env_args = load_run(args.algo, args.env, args.model, args.folder, args.exp_id, args.load_best, args.device)
    if args.env_kwargs:
        env_args["env_kwargs"].update(args.env_kwargs)
    results = evaluate_splits(
        model,
        args.env,
        splits=args.splits,
        n_episodes=args.n_episodes,
        few_shot_episodes=args.few_shot,
        deterministic=not args.stochastic,
        seed=args.seed,
        **env_args,
    )
    print(f"{args.algo} on {args.env} ({'stochastic' if args.stochastic else 'deterministic'}, {args.n_episodes} trials per task)")
    print(format_results(list(results.values())))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({s: r.to_dict() for s, r in results.items()}, indent=1))
    return results


if __name__ == "__main__":
    main()
