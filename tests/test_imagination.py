"""Imagination and the reward routes: which reward each latent reads, what the reward head predicts, and where the
actor's gradient goes. Each test fails on a specific broken algorithm (named in its docstring)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from tests.toy_envs import ToySpeedEnv

from sb3_tad import TAD
from sb3_tad.world_model import WorldModel, run_mlp, symlog

B, T, A, H = 3, 7, 2, 5
ROUTES = [(r, t) for r in ("gru", "posterior", None) for t in ("arrival", "next")]


def _space() -> spaces.Dict:
    return spaces.Dict(
        {"obs": spaces.Box(-np.inf, np.inf, (4,), np.float32), "prev_reward": spaces.Box(-np.inf, np.inf, (1,), np.float32)}
    )


def _model(reward_input: str, reward_target: str) -> WorldModel:
    th.manual_seed(0)
    return WorldModel(_space(), A, deter_size=8, stoch_size=4, hidden_size=16, reward_input=reward_input, reward_target=reward_target)  # type: ignore[arg-type]


def _batch(seed: int = 0):
    g = th.Generator().manual_seed(seed)
    obs = {"obs": th.randn(B, T, 4, generator=g), "prev_reward": th.zeros(B, T, 1)}
    actions = th.rand(B, T, A, generator=g) * 2 - 1
    rewards = th.randn(B, T, generator=g) + 1.0
    is_first = th.zeros(B, T)
    is_first[:, 0] = 1
    is_first[1, 4] = 1  # an episode start inside one sequence
    actions[is_first.bool()] = 0
    rewards[is_first.bool()] = 0
    return obs, actions, rewards, is_first


def _head_outputs(wm: WorldModel, obs, actions, rewards, is_first) -> th.Tensor:
    embed = wm.encoder(obs, (B, T))
    states = wm.rssm.observe(embed, actions, rewards, is_first, sample=False)
    return run_mlp(wm.reward_head, wm.features(states.deter, states.stoch)).squeeze(-1)


@pytest.mark.parametrize("reward_input,reward_target", ROUTES)
def test_reward_head_never_sees_its_own_target(reward_input, reward_target):
    """The head's output at every row has zero gradient w.r.t. the reward it is trained on (fails if a latent reads
    its row's target, e.g. the posterior reading rewards[:, t] while the head predicts rewards[:, t]); and the loss's
    reward term is the head regressing exactly that target (arrival: rewards[:, t]; next: rewards[:, t + 1])."""
    wm = _model(reward_input, reward_target)
    obs, actions, rewards, is_first = _batch()
    rewards.requires_grad_(True)
    out = _head_outputs(wm, obs, actions, rewards, is_first)
    shift = 0 if reward_target == "arrival" else 1
    reads_rewards = False
    for t in range(T - shift):
        (g,) = th.autograd.grad(out[:, t].sum(), rewards, retain_graph=True, allow_unused=True)
        g = th.zeros_like(rewards) if g is None else g
        assert float(g[:, t + shift].abs().max()) == 0.0, f"row {t}'s head output depends on its target rewards[:, {t + shift}]"
        reads_rewards = reads_rewards or bool(g.abs().sum() > 0)
    assert reads_rewards == (reward_input is not None), "a reward-informed latent must read some earlier reward"

    # the loss regresses the head on that target, masked where it does not exist
    with th.no_grad():
        th.manual_seed(1)
        loss = wm.loss(obs, actions, rewards.detach(), is_first, th.zeros(B, T)).terms["reward"]
        th.manual_seed(1)  # the same posterior samples as inside loss()
        embed = wm.encoder(obs, (B, T))
        states = wm.rssm.observe(embed, actions, rewards.detach(), is_first)
        pred = run_mlp(wm.reward_head, wm.features(states.deter, states.stoch)).squeeze(-1)
    r = rewards.detach()
    if reward_target == "arrival":
        target, valid = r, 1.0 - is_first
    else:
        target = th.cat([r[:, 1:], th.zeros(B, 1)], 1)
        valid = th.cat([1.0 - is_first[:, 1:], th.zeros(B, 1)], 1)
    expected = 0.5 * (((pred - symlog(target)) ** 2) * valid).sum() / valid.sum()
    th.testing.assert_close(loss, expected)


def _imagine(wm: WorldModel, seed: int = 0, feedback_grad: bool = False):
    """Imagine H steps from random starts with a Gaussian linear actor; records the actor's actions and the reward
    tensors handed to each RSSM step."""
    g = th.Generator().manual_seed(seed)
    n = 6
    deter, stoch = th.randn(n, wm.rssm.deter_size, generator=g), th.randn(n, wm.rssm.stoch_size, generator=g)
    start_reward = th.rand(n, generator=g) * 2
    weight = (th.randn(wm.feat_dim, A, generator=g) * 0.3).requires_grad_(True)
    actions, fed = [], []

    def actor(feat: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        action = th.tanh(feat @ weight)
        actions.append(action)
        return action, th.zeros(feat.shape[0])

    original = wm.rssm.img_step

    def img_step(deter, stoch, action, reward, noise):
        fed.append(reward)
        return original(deter, stoch, action, reward, noise)

    wm.rssm.img_step = img_step  # type: ignore[method-assign]
    try:
        out = wm.imagine(deter, stoch, start_reward, actor, H, noise=th.zeros(H, n, wm.rssm.stoch_size), feedback_grad=feedback_grad)
    finally:
        del wm.rssm.img_step
    return out, start_reward, actions, fed


@pytest.mark.parametrize("reward_target", ["arrival", "next"])
def test_imagined_gru_reward_inputs_are_the_previous_heads(reward_target):
    """Each imagined GRU step reads the reward the head predicted for the state it leaves (arrival: the start row's
    replay reward at the first step); fails if the start reward is zeroed or predictions are not fed back."""
    wm = _model("gru", reward_target)
    out, start_reward, _, fed = _imagine(wm)
    assert len(fed) == H and out.reward_inputs is not None
    heads = wm.predict_reward(out.feats)  # (H + 1, n)
    first = start_reward if reward_target == "arrival" else heads[0]
    th.testing.assert_close(fed[0].squeeze(-1), first)
    for k in range(1, H):
        th.testing.assert_close(fed[k].squeeze(-1), heads[k])
    th.testing.assert_close(out.reward_inputs, th.stack([f.squeeze(-1) for f in fed]))
    # the returns' rewards: the reward of arriving at state k
    if reward_target == "arrival":
        th.testing.assert_close(out.rewards[1:], heads[1:])
    else:
        th.testing.assert_close(out.rewards[1:], heads[:-1])


@pytest.mark.parametrize("reward_input,reward_target", ROUTES)
def test_actor_gradient_reaches_earlier_actions_through_the_dynamics(reward_input, reward_target):
    """The last imagined reward depends on the first action through the learned dynamics, for every route."""
    wm = _model(reward_input, reward_target)
    out, _, actions, _ = _imagine(wm)
    (g,) = th.autograd.grad(out.rewards[-1].sum(), actions[0])
    assert float(g.abs().sum()) > 0


@pytest.mark.parametrize("reward_target", ["arrival", "next"])
def test_fed_back_rewards_keep_their_gradient_when_asked(reward_target):
    """With reward_input="gru" and feedback_grad=True the reward fed to step k (k >= 1) is the head's output with its
    graph, so it depends on the first action; fails if the fed-back prediction is detached anyway."""
    wm = _model("gru", reward_target)
    _, _, actions, fed = _imagine(wm, feedback_grad=True)
    for k in range(1, H):
        (g,) = th.autograd.grad(fed[k].sum(), actions[0], retain_graph=True, allow_unused=True)
        assert g is not None and float(g.abs().sum()) > 0, f"the reward fed to step {k} has no gradient to the first action"


@pytest.mark.parametrize("reward_input,reward_target", [("gru", "arrival"), ("gru", "next"), ("posterior", "arrival")])
def test_tad_imagines_from_the_start_rows_reward(reward_input, reward_target, tiny_tad_kwargs, toy_env):
    """TAD's update starts imagination from posterior states of the replayed batch, each with the reward of its
    own row; fails if the start rewards are zeroed, shuffled or taken from another row."""
    tiny_tad_kwargs["policy_kwargs"]["reward_target"] = reward_target
    model = TAD("MultiInputPolicy", toy_env, seed=0, reward_input=reward_input, **tiny_tad_kwargs)
    model.learn(100)
    wm = model.policy.world_model
    seen: dict = {}
    loss, imagine = wm.loss, wm.imagine

    def loss_spy(observations, actions, rewards, *args, **kwargs):
        out = loss(observations, actions, rewards, *args, **kwargs)
        seen["deter"], seen["rewards"] = out.states.deter.detach().reshape(-1, out.states.deter.shape[-1]), rewards
        return out

    def imagine_spy(deter, stoch, start_reward, *args, **kwargs):
        seen["start_deter"], seen["start_reward"] = deter, start_reward
        return imagine(deter, stoch, start_reward, *args, **kwargs)

    wm.loss, wm.imagine = loss_spy, imagine_spy  # type: ignore[method-assign]
    model.train(gradient_steps=1, batch_size=model.batch_size)
    rows = seen["rewards"].reshape(-1)
    assert float(rows.abs().max()) > 0, "the toy batch must hold rewarded rows"
    match = (seen["start_deter"][:, None, :] == seen["deter"][None, :, :]).all(-1)  # (n, B * T)
    assert bool(match.any(1).all()), "every start state is a posterior state of the batch"
    idx = match.float().argmax(1)
    th.testing.assert_close(seen["start_reward"], rows[idx].float())


@pytest.mark.parametrize("reward_target", ["arrival", "next"])
def test_detached_feedback_cuts_only_the_gru_path(reward_target):
    """By default (feedback_grad=False) the rewards fed to the GRU carry no gradient, the returns' rewards keep theirs;
    and TAD's default behaviour learner asks for that."""
    assert TAD("MultiInputPolicy", ToySpeedEnv(), learning_starts=10).policy.behavior.reward_feedback_grad is False
    wm = _model("gru", reward_target)
    g = th.Generator().manual_seed(0)
    n = 4
    deter, stoch = th.randn(n, 8, generator=g), th.randn(n, 4, generator=g)
    weight = (th.randn(wm.feat_dim, A, generator=g) * 0.3).requires_grad_(True)

    def actor(feat):
        return th.tanh(feat @ weight), th.zeros(feat.shape[0])

    out = wm.imagine(deter, stoch, th.rand(n, generator=g), actor, H, noise=th.zeros(H, n, 4))  # the default
    assert out.reward_inputs is not None and not out.reward_inputs.requires_grad
    (grad,) = th.autograd.grad(out.rewards[-1].sum(), weight)
    assert float(grad.abs().sum()) > 0
