"""The previous reward (and optionally the previous action) in the observation.

SB3's ``predict()`` and ``evaluate_policy`` hand a policy only ``(observation, state,
episode_start)``, so the reward reaches a reward-informed policy (TAD, the "w/ r" baselines,
an RL2-style recurrent PPO) through the observation: a Dict with the original observation
under ``"obs"`` and the reward of the last step under ``"prev_reward"``, zero after reset.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

OBS_KEY = "obs"
REWARD_KEY = "prev_reward"
ACTION_KEY = "prev_action"


class RewardObservationWrapper(gym.Wrapper):
    """Dict observation ``{"obs", "prev_reward"[, "prev_action"]}``; both are zero after reset.

    A Dict observation keeps its keys at the top level instead of nesting under ``"obs"``, since
    SB3 does not support nested Dict spaces (the same layout as :class:`VecRewardObservation`).

    :param env: the environment to wrap (a Box, or a Dict without the keys this wrapper adds)
    :param include_action: also add the previous action (zeros after reset), as RL2 does
    """

    def __init__(self, env: gym.Env, include_action: bool = False) -> None:
        super().__init__(env)
        if is_reward_informed(env.observation_space):
            raise ValueError("the environment's observation already holds 'prev_reward': do not wrap it twice")
        self.include_action = include_action
        inner = env.observation_space
        members: dict[str, spaces.Space] = dict(inner.spaces) if isinstance(inner, spaces.Dict) else {OBS_KEY: inner}
        clash = {REWARD_KEY, ACTION_KEY} & set(members)
        if clash:
            raise ValueError(f"the environment's Dict observation already uses the key(s) {sorted(clash)}")
        members[REWARD_KEY] = spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
        if include_action:
            if not isinstance(env.action_space, spaces.Box):
                raise TypeError(f"include_action needs a Box action space, got {env.action_space}")
            members[ACTION_KEY] = spaces.Box(env.action_space.low, env.action_space.high, dtype=np.float32)
        self.observation_space = spaces.Dict(members)

    def _wrap(self, obs: Any, reward: float, action: np.ndarray | None) -> dict[str, Any]:
        out = dict(obs) if isinstance(obs, dict) else {OBS_KEY: obs}
        out[REWARD_KEY] = np.array([reward], dtype=np.float32)
        if self.include_action:
            shape = self.env.action_space.shape
            out[ACTION_KEY] = np.zeros(shape, np.float32) if action is None else np.asarray(action, np.float32).reshape(shape)
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._wrap(obs, 0.0, None), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        clipped = np.clip(action, self.env.action_space.low, self.env.action_space.high) if self.include_action else None
        return self._wrap(obs, float(reward), clipped), reward, terminated, truncated, info


class VecRewardObservation(VecEnvWrapper):
    """VecEnv version of :class:`tad_envs.wrappers.RewardObservationWrapper` (previous reward, 0 after reset).

    A Box observation goes under ``"obs"``; the keys of a Dict observation stay at the top level (SB3 does not
    support nested Dict spaces). ``terminal_observation`` in ``infos`` gets the reward of the final step.
    """

    def __init__(self, venv: VecEnv) -> None:
        inner = venv.observation_space
        reward_space = spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
        if isinstance(inner, spaces.Dict):
            members = dict(inner.spaces)
        else:
            members = {OBS_KEY: inner}
        members[REWARD_KEY] = reward_space
        super().__init__(venv, observation_space=spaces.Dict(members))

    def _wrap(self, obs: Any, rewards: np.ndarray) -> dict[str, np.ndarray]:
        out = dict(obs) if isinstance(obs, dict) else {OBS_KEY: obs}
        out[REWARD_KEY] = np.asarray(rewards, dtype=np.float32).reshape(-1, 1)
        return out

    def reset(self) -> dict[str, np.ndarray]:
        return self._wrap(self.venv.reset(), np.zeros(self.num_envs))

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        shown = np.where(dones, 0.0, rewards)  # done envs already show the next episode's first observation
        for i in np.flatnonzero(dones):
            terminal = infos[i].get("terminal_observation")
            if terminal is not None:
                wrapped = dict(terminal) if isinstance(terminal, dict) else {OBS_KEY: terminal}
                wrapped[REWARD_KEY] = np.array([rewards[i]], dtype=np.float32)
                infos[i]["terminal_observation"] = wrapped
        return self._wrap(obs, shown), rewards, dones, infos


def is_reward_informed(env_or_space: Any) -> bool:
    """Whether an env, VecEnv or observation space already carries the previous reward."""
    space = getattr(env_or_space, "observation_space", env_or_space)
    return isinstance(space, spaces.Dict) and REWARD_KEY in space.spaces
