"""The latent the policy acts on is the latent the world model is trained on.

``TADPolicy.predict`` filters one observation at a time from what the env hands it (the observation with its
``prev_reward``, the action it returned last); ``WorldModel.loss`` filters replayed sequences from the buffer's rows.
If the two fed the RSSM different rewards or actions at some row (a reward one step off, a reward read where the
route reads none), the actor would act on latents the model never trained on, which no loss would show.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from tests.presets import TINY_TAD, with_settings
from tests.toy_envs import ToySpeedEnv

from sb3_tad import TAD
from sb3_tad.policies import RecurrentState

ROUTES = [("gru", "arrival"), ("gru", "next"), ("posterior", "arrival"), ("posterior", "next"), (None, "arrival")]


@pytest.mark.parametrize("reward_input, reward_target", ROUTES)
def test_predict_filters_replayed_rows_as_the_world_model_does(reward_input, reward_target):
    kwargs = with_settings(TINY_TAD, policy_kwargs=dict(reward_target=reward_target))
    task_loss = "ce" if reward_input is not None else None
    model = TAD("MultiInputPolicy", ToySpeedEnv(episode_steps=12), seed=0, reward_input=reward_input, task_loss=task_loss, **kwargs)
    model.learn(300)  # collected by the policy after learning_starts, across several episode boundaries
    th.manual_seed(1)
    data = model.replay_buffer.sample(6, 10)
    assert data.is_first[:, 1:].any(), "the batch should cross an episode start"
    wm = model.policy.world_model
    with th.no_grad():
        B, T = data.rewards.shape
        embed = wm.encoder(data.observations, (B, T))
        states = wm.rssm.observe(embed, data.actions, data.rewards, data.is_first, sample=False)

    obs = {k: v.numpy() for k, v in data.observations.items()}
    actions, rewards = data.actions.numpy(), data.rewards.numpy()
    deter = np.zeros((B, T, model.policy.deter_size), np.float32)
    stoch = np.zeros((B, T, model.policy.stoch_size), np.float32)
    for b in range(B):
        # observe starts each sequence from a zero carry, but with the row's own action (mid-episode starts):
        # the same carry as a state whose latent is zero and whose last action is that action
        state = RecurrentState(
            np.zeros((1, model.policy.deter_size), np.float32), np.zeros((1, model.policy.stoch_size), np.float32),
            actions[b, :1], np.zeros((1, 1), np.float32),
        )
        for t in range(T):
            _, state = model.predict({k: v[b, t : t + 1] for k, v in obs.items()}, state, data.is_first[b, t : t + 1].numpy().astype(bool), deterministic=True)
            deter[b, t], stoch[b, t] = state.deter[0], state.stoch[0]
            np.testing.assert_array_equal(state.prev_reward[0, 0], rewards[b, t])  # the env's reward is the buffer's
            if t + 1 < T:  # act as the data did: the next row's action is the one that led there
                state = state._replace(prev_action=actions[b, t + 1 : t + 2])
    np.testing.assert_allclose(deter, states.deter.numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(stoch, states.post_mean.numpy(), rtol=1e-5, atol=1e-5)
