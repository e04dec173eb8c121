"""RewardObservationWrapper: previous reward (and action) in a Dict observation, usable by SB3."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from stable_baselines3 import SAC
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv

import tad_envs
from tad_envs import ACTION_KEY, OBS_KEY, REWARD_KEY, RewardObservationWrapper, is_reward_informed

ENV_ID = "TadHalfCheetahVel-v0"


def wrapped(include_action: bool = False, **kwargs) -> RewardObservationWrapper:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return RewardObservationWrapper(gym.make(ENV_ID, **kwargs), include_action=include_action)


@pytest.mark.parametrize("include_action", [False, True])
def test_space_layout(include_action):
    env = wrapped(include_action)
    space = env.observation_space
    assert isinstance(space, spaces.Dict)
    expected = {OBS_KEY, REWARD_KEY} | ({ACTION_KEY} if include_action else set())
    assert set(space.spaces) == expected
    assert space[OBS_KEY] == env.env.observation_space
    assert space[REWARD_KEY].shape == (1,) and space[REWARD_KEY].dtype == np.float32
    if include_action:
        assert space[ACTION_KEY].shape == env.action_space.shape
    assert is_reward_informed(env) and is_reward_informed(space) and not is_reward_informed(env.env)


@pytest.mark.parametrize("include_action", [False, True])
def test_previous_reward_and_action_follow_the_steps(include_action):
    env = wrapped(include_action, episode_steps=20)
    env.action_space.seed(0)
    for episode in range(2):
        obs, info = env.reset(seed=episode)
        assert env.observation_space.contains(obs)
        assert obs[REWARD_KEY].tolist() == [0.0]
        if include_action:
            np.testing.assert_array_equal(obs[ACTION_KEY], np.zeros(env.action_space.shape, np.float32))
        done = False
        while not done:
            # Out-of-bounds actions: the observation shows the action the env applied (clipped).
            action = 2.0 * env.action_space.sample()
            obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            assert env.observation_space.contains(obs)
            assert obs[REWARD_KEY].dtype == np.float32
            assert obs[REWARD_KEY][0] == np.float32(reward)
            if include_action:
                np.testing.assert_array_equal(obs[ACTION_KEY], np.clip(action, -1.0, 1.0).astype(np.float32))
        assert truncated and "task_id" in info


def test_inner_observation_is_unchanged():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bare = gym.make(ENV_ID)
    env = wrapped()
    obs_bare, _ = bare.reset(seed=3)
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs[OBS_KEY], obs_bare)
    action = np.full(env.action_space.shape, 0.3, dtype=np.float32)
    obs_bare, r_bare, *_ = bare.step(action)
    obs, r, *_ = env.step(action)
    np.testing.assert_array_equal(obs[OBS_KEY], obs_bare)
    assert r == r_bare


def test_double_wrapping_refused():
    env = wrapped()
    with pytest.raises(ValueError, match="prev_reward"):
        RewardObservationWrapper(env)


@pytest.mark.parametrize("include_action", [False, True])
def test_sb3_check_env(include_action):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(wrapped(include_action), warn=False)


def test_sac_multi_input_policy_runs():
    env = DummyVecEnv([lambda: wrapped(episode_steps=40)])
    model = SAC(
        "MultiInputPolicy",
        env,
        learning_starts=32,
        batch_size=16,
        buffer_size=200,
        policy_kwargs={"net_arch": [16]},
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=64)
    assert model.num_timesteps == 64 and model._n_updates > 0
    obs = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1, *env.action_space.shape)


def test_recurrent_ppo_lstm_policy_runs():
    env = DummyVecEnv([lambda: wrapped(include_action=True, episode_steps=40)])
    model = RecurrentPPO(
        "MultiInputLstmPolicy",
        env,
        n_steps=32,
        batch_size=16,
        n_epochs=1,
        policy_kwargs={"net_arch": [16], "lstm_hidden_size": 8},
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=64)
    assert model.num_timesteps == 64
    obs = env.reset()
    action, state = model.predict(obs, state=None, episode_start=np.ones(1, dtype=bool), deterministic=True)
    assert action.shape == (1, *env.action_space.shape)
    assert state[0].shape == (1, 1, 8)  # (lstm layers, envs, hidden): the recurrent carry


def test_every_id_can_be_wrapped():
    for env_id in tad_envs.ENV_IDS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = RewardObservationWrapper(gym.make(env_id))
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs) and obs[REWARD_KEY][0] == 0.0
        obs, reward, *_ = env.step(env.action_space.sample())
        assert obs[REWARD_KEY][0] == np.float32(reward)
        env.close()


def test_dict_observation_keys_stay_at_top_level():
    """SB3 refuses nested Dict spaces, so a Dict env's keys are merged with the reward key."""
    import gymnasium as gym
    import numpy as np
    from gymnasium import spaces

    from tad_envs.wrappers import REWARD_KEY, RewardObservationWrapper

    class DictEnv(gym.Env):
        observation_space = spaces.Dict({"image": spaces.Box(0, 255, (8, 8, 3), np.uint8), "pos": spaces.Box(-1, 1, (2,), np.float32)})
        action_space = spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.5, False, False, {}

    env = RewardObservationWrapper(DictEnv())
    assert set(env.observation_space.spaces) == {"image", "pos", REWARD_KEY}
    obs, _ = env.reset(seed=0)
    assert obs[REWARD_KEY][0] == 0.0 and env.observation_space.contains(obs)
    obs, *_ = env.step(np.zeros(1, np.float32))
    assert obs[REWARD_KEY][0] == 0.5 and env.observation_space.contains(obs)
