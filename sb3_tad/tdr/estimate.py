"""Estimated Task Distribution Relevance for continuous task distributions (learned critics).

``TDR(T, s) = E_M[max_a Q*_M(s, a)] - max_a E_M[Q*_M(s, a)]`` (the TAD paper's Definition 1;
exact tabular version in :mod:`sb3_tad.tdr.exact`) needs ``Q*`` of every task. Here:

1. **One critic per task.** SB3's SAC is trained on each task separately (the task pinned at
   every reset); ``Q_M`` is the minimum of its twin critics, the value SAC itself bootstraps
   with. SAC's critic is a *soft* Q (it includes the entropy bonus of the learned policy) of a
   policy trained for a small budget: an approximation of ``Q*``, not ``Q*``.
2. **States from the tasks' visitation.** Each task's trained actor is rolled out
   (stochastically) in its own task and every ``stride``-th state is kept, the same number per
   task: states come from the mixture over tasks of the (near-)optimal visitations, the states
   where telling tasks apart matters.
3. **max_a by sampling, with a shared action set.** Every state gets the same candidate
   actions for all tasks: ``n_action_samples`` uniform draws from the action box plus every
   task's deterministic actor action. With a shared set,
   ``mean_M max_k Q_M(s, a_k) - max_k mean_M Q_M(s, a_k) >= 0`` holds exactly, as for the true
   TDR. Both terms under-estimate their true maxima.
4. **Uncertainty.** The mean over states has a percentile bootstrap CI (resampling states).
   It covers the spread over states for *these* critics only, not the seed-to-seed variance
   of SAC training nor the correlation of states within an episode (``stride`` thins that).
5. **Scale.** TDR is in units of return, and learned Qs differ in scale between
   distributions, so two ratios (ratio of means over states; their CIs bootstrap the ratio)
   are reported too:

   * normalised TDR ``mean_s TDR(s) / mean_{M,s} |max_a Q_M(s, a)|``: the fraction of the
     achievable value that a task-agnostic action loses in one step. In control suites one
     action (a few tens of ms) moves Q little, so this is small even for conflicting tasks
     (``1/(1-gamma)`` times it is the Theorem-2 loss as a fraction of the value);
   * relative TDR ``mean_s TDR(s) / mean_s A(s)`` with the action spread
     ``A(s) = E_M[max_a Q_M(s, a) - mean_{a ~ U} Q_M(s, a)]``: how much of what choosing the
     best action over a uniformly random one is worth is lost by having to choose one action
     for all tasks. ``0 <= TDR(s) <= A(s)`` (the best shared action is at least as good as a
     random one), so it lies in ``[0, 1]``: 0 when the tasks agree on the best action, 1 when
     no shared action beats a random one.

All actions are handled in SAC's squashed space ``[-1, 1]^d`` (what its critic sees); the env's
action box is mapped onto it by SB3's ``scale_action``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Optional

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_tad.tdr.results import TDREstimate, bootstrap_mean_ci, plot_tdr_histograms, tdr_from_q_values

__all__ = [
    "PinTaskWrapper",
    "TDREstimate",
    "bootstrap_mean_ci",
    "tdr_from_q_values",
    "sac_critic_q",
    "sac_actor",
    "train_task_critics",
    "collect_states",
    "estimate_tdr_from_critics",
    "estimate_tdr_from_models",
    "estimate_tdr",
    "estimate_tdr_for_env_id",
    "plot_tdr_histograms",
]

# Q(obs (N, ...), actions (N, K, d) in [-1, 1]) -> (N, K)
QFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]
# obs (N, ...) -> actions (N, d) in [-1, 1]
ActorFunction = Callable[[np.ndarray], np.ndarray]


class PinTaskWrapper(gym.Wrapper):
    """Runs one task of a ``tad_envs``-style distribution: ``task_id`` is passed at every reset.

    Passing it every time (rather than relying on sticky pins) also keeps SB3's auto-resets on
    the task. The wrapper checks ``info["task_id"]`` when the env reports it.

    :param env: an env whose ``reset(options={"task_id": k})`` selects task ``k``
    :param task_id: the task to run
    """

    def __init__(self, env: gym.Env, task_id: int) -> None:
        super().__init__(env)
        if isinstance(task_id, bool) or not isinstance(task_id, (int, np.integer)) or task_id < 0:
            raise ValueError(f"task_id must be a non-negative int, got {task_id!r}")
        self.task_id = int(task_id)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict[str, Any]] = None):
        options = {**(options or {}), "task_id": self.task_id}
        obs, info = self.env.reset(seed=seed, options=options)
        if "task_id" in info and int(info["task_id"]) != self.task_id:
            raise RuntimeError(f"asked for task {self.task_id} but the env reports task {info['task_id']}")
        return obs, info


# ------------------------------------------------------------------------ core estimator
def estimate_tdr_from_critics(
    q_functions: Sequence[QFunction],
    states: np.ndarray,
    action_dim: int,
    n_action_samples: int = 256,
    actors: Sequence[ActorFunction] = (),
    probs: Optional[np.ndarray] = None,
    rng: Optional[np.random.Generator] = None,
    batch_states: int = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """TDR at given states from one Q-function per task, ``max_a`` over a shared action sample.

    :param q_functions: ``Q_M(obs (B, ...), actions (B, K, d)) -> (B, K)``, actions in ``[-1, 1]``
    :param states: observations ``(N, ...)``
    :param action_dim: ``d``
    :param n_action_samples: uniform actions drawn per state from ``[-1, 1]^d``
    :param actors: optional ``actor(obs (B, ...)) -> (B, d)`` whose actions join the candidates
    :param probs: task probabilities (uniform by default)
    :param rng: random generator for the action samples
    :param batch_states: states evaluated per batch (bounds memory)
    :return: ``(tdr (N,), max_q (M, N), action_spread (N,))``, the spread
        ``E_M[max_k Q_M - mean_k Q_M]`` averaging over the uniform samples (over all candidates
        when there are none); it bounds the TDR from above
    """
    if len(q_functions) == 0:
        raise ValueError("need at least one Q-function")
    if n_action_samples < 0 or (n_action_samples == 0 and not actors):
        raise ValueError(f"need candidate actions: n_action_samples={n_action_samples} and {len(actors)} actors")
    states = np.asarray(states)
    rng = np.random.default_rng(0) if rng is None else rng
    tdr_parts, max_q_parts, spread_parts = [], [], []
    for start in range(0, states.shape[0], batch_states):
        obs = states[start : start + batch_states]
        b = obs.shape[0]
        cands = [rng.uniform(-1.0, 1.0, size=(b, n_action_samples, action_dim))]
        cands += [np.asarray(actor(obs), dtype=np.float64).reshape(b, 1, action_dim) for actor in actors]
        actions = np.clip(np.concatenate(cands, axis=1), -1.0, 1.0).astype(np.float32)
        q = np.stack([np.asarray(qf(obs, actions), dtype=np.float64) for qf in q_functions])
        assert q.shape == (len(q_functions), b, actions.shape[1]), q.shape
        tdr_parts.append(tdr_from_q_values(q, probs))
        max_q_parts.append(q.max(axis=2))
        p = np.full(len(q_functions), 1.0 / len(q_functions)) if probs is None else np.asarray(probs, dtype=np.float64)
        random_value = q[:, :, :n_action_samples].mean(axis=2) if n_action_samples > 0 else q.mean(axis=2)
        spread_parts.append(p @ (q.max(axis=2) - random_value))
    return np.concatenate(tdr_parts), np.concatenate(max_q_parts, axis=1), np.concatenate(spread_parts)


def sac_critic_q(model: Any) -> QFunction:
    """``Q(s, a) = min(Q_1, Q_2)`` of an SB3 SAC model as a batched numpy function."""
    policy = model.policy

    def q_fn(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        b, k, d = actions.shape
        with th.no_grad():
            obs_t, _ = policy.obs_to_tensor(obs)
            if isinstance(obs_t, dict):
                obs_rep = {key: v.repeat_interleave(k, dim=0) for key, v in obs_t.items()}
            else:
                obs_rep = obs_t.repeat_interleave(k, dim=0)
            act_t = th.as_tensor(actions.reshape(b * k, d), device=policy.device, dtype=th.float32)
            qs = th.cat(policy.critic(obs_rep, act_t), dim=1)
            return qs.min(dim=1).values.reshape(b, k).cpu().numpy()

    return q_fn


def sac_actor(model: Any) -> ActorFunction:
    """Deterministic actor action of an SB3 SAC model in ``[-1, 1]^d``."""
    policy = model.policy

    def act(obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            obs_t, _ = policy.obs_to_tensor(obs)
            return policy.actor(obs_t, deterministic=True).cpu().numpy()

    return act


# --------------------------------------------------------------------- SAC per task
def train_task_critics(
    make_env: Callable[[], gym.Env],
    task_ids: Sequence[int],
    total_timesteps: int,
    seed: int = 0,
    gamma: float = 0.99,
    learning_starts: int = 1000,
    sac_kwargs: Optional[dict[str, Any]] = None,
    device: str = "cpu",
    verbose: int = 0,
) -> list[Any]:
    """Train one SB3 SAC per task, each on an env pinned to that task.

    :param make_env: builds a fresh env of the distribution
    :param task_ids: tasks to train on
    :param total_timesteps: SAC environment steps per task
    :param seed: base seed; task ``k`` of the list uses ``seed + k``
    :param gamma: discount of the critics (the TDR's ``gamma``)
    :param learning_starts: random-action steps before the first update
    :param sac_kwargs: further SAC constructor arguments
    :param device: torch device
    :param verbose: SB3 verbosity
    :return: the trained models, in ``task_ids`` order
    """
    from stable_baselines3 import SAC

    if total_timesteps < 1:
        raise ValueError(f"total_timesteps must be positive, got {total_timesteps}")
    models = []
    for i, task_id in enumerate(task_ids):
        env = PinTaskWrapper(make_env(), task_id)
        if not isinstance(env.action_space, spaces.Box):
            raise TypeError(f"SAC needs a Box action space, got {env.action_space}")
        policy = "MultiInputPolicy" if isinstance(env.observation_space, spaces.Dict) else "MlpPolicy"
        kwargs = dict(
            gamma=gamma, learning_starts=min(learning_starts, total_timesteps), seed=seed + i, device=device, verbose=verbose
        )
        kwargs.update(sac_kwargs or {})
        model = SAC(policy, env, **kwargs)
        model.learn(total_timesteps=total_timesteps)
        models.append(model)
    return models


def collect_states(
    models: Sequence[Any],
    make_env: Callable[[], gym.Env],
    task_ids: Sequence[int],
    states_per_task: int,
    stride: int = 5,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Roll out each task's actor (stochastically) in its task, keep every ``stride``-th state.

    :return: ``(states (N, ...), state_task (N,), mean episode return per task)``; episodes are
        run to their end so that the returns are whole-episode returns
    """
    if len(models) != len(task_ids):
        raise ValueError(f"{len(models)} models for {len(task_ids)} tasks")
    if states_per_task < 1 or stride < 1:
        raise ValueError(f"states_per_task and stride must be positive, got {states_per_task}, {stride}")
    states, owners, returns = [], [], []
    for i, (model, task_id) in enumerate(zip(models, task_ids)):
        env = PinTaskWrapper(make_env(), task_id)
        kept, ep_returns, t = 0, [], 0
        obs, _ = env.reset(seed=seed + 1000 + i)
        ep_ret, done = 0.0, False
        while kept < states_per_task or not done:
            if done:
                obs, _ = env.reset()
                ep_ret, done = 0.0, False
            if kept < states_per_task and t % stride == 0:
                states.append(obs)
                owners.append(i)
                kept += 1
            action, _ = model.predict(obs, deterministic=False)
            obs, reward, terminated, truncated, _ = env.step(action)
            ep_ret += float(reward)
            t += 1
            if terminated or truncated:
                ep_returns.append(ep_ret)
                done = True
        returns.append(float(np.mean(ep_returns)))
        env.close()
    if isinstance(states[0], dict):
        stacked = {key: np.stack([s[key] for s in states]) for key in states[0]}
        return stacked, np.array(owners), returns  # type: ignore[return-value]
    return np.stack(states), np.array(owners), returns


def estimate_tdr_from_models(
    models: Sequence[Any],
    make_env: Callable[[], gym.Env],
    task_ids: Sequence[int],
    states_per_task: int = 200,
    n_action_samples: int = 256,
    stride: int = 5,
    seed: int = 0,
    env_id: str = "",
    config: Optional[dict[str, Any]] = None,
) -> TDREstimate:
    """Steps 2-4 of the estimator for already trained SAC models, one per task.

    Lets one set of critics serve several distributions that share tasks (e.g. the walker
    pairs and the walker mix): ``models[i]`` must be a critic of task ``task_ids[i]`` of
    ``make_env()``'s distribution.

    :param models: SB3 SAC models, one per task
    :param make_env: builds a fresh env of the distribution
    :param task_ids: the task of each model in that env
    :param states_per_task: states kept from each task's rollouts
    :param n_action_samples: uniform candidate actions per state
    :param stride: keep every ``stride``-th rollout state
    :param seed: seed of rollouts and action samples
    :param env_id: label for the result
    :param config: recorded with the result
    """
    task_ids = list(task_ids)
    states, owners, returns = collect_states(models, make_env, task_ids, states_per_task, stride, seed)
    if isinstance(states, dict):
        raise TypeError("Dict observations are not supported by the estimator; use the bare (state) observation")
    action_dim = int(np.prod(models[0].action_space.shape))
    tdr, max_q, spread = estimate_tdr_from_critics(
        [sac_critic_q(m) for m in models],
        states,
        action_dim,
        n_action_samples=n_action_samples,
        actors=[sac_actor(m) for m in models],
        rng=np.random.default_rng(seed),
    )
    config = dict(config or {}, states_per_task=states_per_task, n_action_samples=n_action_samples)
    config.update(stride=stride, seed=seed, task_ids=task_ids)
    return TDREstimate(env_id, tdr, max_q, owners, returns, action_spread=spread, config=config)


def estimate_tdr(
    make_env: Callable[[], gym.Env],
    task_ids: Sequence[int],
    total_timesteps: int = 5000,
    seed: int = 0,
    states_per_task: int = 200,
    n_action_samples: int = 256,
    stride: int = 5,
    gamma: float = 0.99,
    learning_starts: int = 1000,
    sac_kwargs: Optional[dict[str, Any]] = None,
    device: str = "cpu",
    verbose: int = 0,
    env_id: str = "",
) -> TDREstimate:
    """The whole estimator: a SAC critic per task, states from their rollouts, sampled ``max_a``.

    Tasks are weighted uniformly (the suite samples tasks uniformly).

    :param make_env: builds a fresh env of the distribution
    :param task_ids: the tasks of the distribution
    :param total_timesteps: SAC steps per task
    :param seed: seed of SAC, rollouts and action samples
    :param states_per_task: states kept from each task's rollouts
    :param n_action_samples: uniform candidate actions per state
    :param stride: keep every ``stride``-th rollout state
    :param gamma: discount of the critics
    :param learning_starts: SAC random steps before learning
    :param sac_kwargs: further SAC arguments
    :param device: torch device
    :param verbose: SB3 verbosity
    :param env_id: label for the result
    """
    task_ids = list(task_ids)
    if len(task_ids) < 1:
        raise ValueError("need at least one task")
    models = train_task_critics(make_env, task_ids, total_timesteps, seed, gamma, learning_starts, sac_kwargs, device, verbose)
    config = dict(total_timesteps=total_timesteps, gamma=gamma, learning_starts=learning_starts, sac_kwargs=sac_kwargs or {})
    return estimate_tdr_from_models(
        models, make_env, task_ids, states_per_task, n_action_samples, stride, seed, env_id, config
    )


def estimate_tdr_for_env_id(env_id: str, env_kwargs: Optional[dict[str, Any]] = None, **kwargs: Any) -> TDREstimate:
    """:func:`estimate_tdr` for a registered id with a task distribution (``tad_envs``).

    Uses the ``train`` split (override with ``env_kwargs={"split": ...}``) and all its tasks.

    :param env_id: e.g. ``"TadWalkerMix-v0"``
    :param env_kwargs: extra ``gymnasium.make`` arguments
    :param kwargs: passed to :func:`estimate_tdr`
    """
    try:
        import tad_envs  # noqa: F401  (registers the suite)
    except ImportError:  # pragma: no cover - other ids still work
        pass
    env_kwargs = {"split": "train", **(env_kwargs or {})}

    def make_env() -> gym.Env:
        return gym.make(env_id, **env_kwargs)

    probe = make_env()
    dist = getattr(probe.unwrapped, "task_distribution", None)
    probe.close()
    if dist is None:
        raise ValueError(f"{env_id} has no task_distribution on env.unwrapped: not a task-distribution env")
    split = env_kwargs["split"]
    n_tasks = dist.n_train if split == "train" else dist.n_test
    return estimate_tdr(make_env, range(n_tasks), env_id=env_id, **kwargs)
