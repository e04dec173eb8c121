"""World model and imagination units: RSSM shapes, masking at episode starts, reward routing, lambda-returns."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_tad.behavior import ReturnNormalizer, lambda_return
from sb3_tad.world_model import RSSM, WorldModel, gaussian_kl, observation_layout, symexp, symlog

B, T, A, E = 3, 6, 2, 5


def _vector_space(dim: int = 4) -> spaces.Dict:
    return spaces.Dict(
        {"obs": spaces.Box(-np.inf, np.inf, (dim,), np.float32), "prev_reward": spaces.Box(-np.inf, np.inf, (1,), np.float32)}
    )


def _inputs(seed: int = 0):
    g = th.Generator().manual_seed(seed)
    embed = th.randn(B, T, E, generator=g)
    actions = th.rand(B, T, A, generator=g) * 2 - 1
    rewards = th.randn(B, T, generator=g)
    is_first = th.zeros(B, T)
    is_first[:, 0] = 1
    actions[:, 0] = 0
    rewards[:, 0] = 0
    return embed, actions, rewards, is_first


@pytest.mark.parametrize("reward_input", ["gru", "posterior", None])
def test_rssm_shapes(reward_input):
    rssm = RSSM(A, E, deter_size=7, stoch_size=4, hidden_size=8, reward_input=reward_input)
    out = rssm.observe(*_inputs())
    assert out.deter.shape == (B, T, 7)
    for x in (out.stoch, out.post_mean, out.post_std, out.prior_mean, out.prior_std):
        assert x.shape == (B, T, 4)
    assert bool((out.post_std >= 0.1).all()) and bool((out.prior_std >= 0.1).all())
    assert rssm.feat_dim == 11


@pytest.mark.parametrize("reward_input", ["gru", "posterior", None])
def test_is_first_resets_the_carry(reward_input):
    """After an is_first row the states equal those of a sequence that starts there: nothing leaks across episodes."""
    th.manual_seed(0)
    rssm = RSSM(A, E, deter_size=7, stoch_size=4, hidden_size=8, reward_input=reward_input)
    embed, actions, rewards, is_first = _inputs()
    cut = 3
    is_first[:, cut] = 1
    actions[:, cut] = 0
    rewards[:, cut] = 0
    full = rssm.observe(embed, actions, rewards, is_first, sample=False)
    tail = rssm.observe(embed[:, cut:], actions[:, cut:], rewards[:, cut:], is_first[:, cut:], sample=False)
    th.testing.assert_close(full.deter[:, cut:], tail.deter)
    th.testing.assert_close(full.post_mean[:, cut:], tail.post_mean)
    # and changing the first episode changes nothing after the cut
    embed2 = embed.clone()
    embed2[:, :cut] += 1.0
    again = rssm.observe(embed2, actions, rewards, is_first, sample=False)
    th.testing.assert_close(again.deter[:, cut:], full.deter[:, cut:])
    assert not th.allclose(again.deter[:, :cut], full.deter[:, :cut])


def _changed_steps(reward_input: str, t: int, reward_lag: int = 1) -> np.ndarray:
    """Which steps' features change when only rewards[:, t] changes."""
    th.manual_seed(0)
    rssm = RSSM(A, E, deter_size=7, stoch_size=4, hidden_size=8, reward_input=reward_input, reward_lag=reward_lag)
    embed, actions, rewards, is_first = _inputs()
    base = rssm.observe(embed, actions, rewards, is_first, sample=False)
    rewards2 = rewards.clone()
    rewards2[:, t] += 3.0
    new = rssm.observe(embed, actions, rewards2, is_first, sample=False)
    feat = th.cat([base.deter, base.post_mean], -1)
    feat2 = th.cat([new.deter, new.post_mean], -1)
    return (feat - feat2).detach().abs().amax((0, 2)).numpy() > 1e-6


@pytest.mark.parametrize("reward_input", ["gru", "posterior"])
def test_reward_routing_lag_one_reads_one_row_back(reward_input):
    """reward_target="arrival": the reward of row t (the head's target at t) reaches the latent at t + 1, never at t."""
    changed = _changed_steps(reward_input, t=2, reward_lag=1)
    assert list(changed) == [False, False, False, True, True, True]


@pytest.mark.parametrize("reward_input", ["gru", "posterior"])
def test_reward_routing_lag_zero_reads_the_rows_reward(reward_input):
    """reward_target="next": the latent at row t reads rewards[:, t], the reward that arrives with o_t (Eq. 5)."""
    changed = _changed_steps(reward_input, t=2, reward_lag=0)
    assert list(changed) == [False, False, True, True, True, True]


def test_reward_routing_none_ignores_rewards():
    assert not _changed_steps(None, t=2).any()
    assert not _changed_steps(None, t=2, reward_lag=0).any()


def test_gaussian_kl_matches_torch():
    g = th.Generator().manual_seed(1)
    mq, mp = th.randn(4, 3, generator=g), th.randn(4, 3, generator=g)
    sq, sp = th.rand(4, 3, generator=g) + 0.2, th.rand(4, 3, generator=g) + 0.2
    ref = th.distributions.kl_divergence(th.distributions.Normal(mq, sq), th.distributions.Normal(mp, sp)).sum(-1)
    th.testing.assert_close(gaussian_kl(mq, sq, mp, sp), ref)


def test_symlog_roundtrip():
    x = th.tensor([-100.0, -3.0, -0.5, 0.0, 0.5, 10.0])
    th.testing.assert_close(symexp(symlog(x)), x)
    assert float(symlog(th.tensor(np.e - 1.0))) == pytest.approx(1.0)


def test_lambda_return_hand_computed():
    # H = 2, one trajectory: r = [_, 1, 2], v = [_, 10, 20], d = [_, 0.5, 0.9], lambda = 0.5
    rewards = th.tensor([[0.0], [1.0], [2.0]])
    values = th.tensor([[0.0], [10.0], [20.0]])
    discounts = th.tensor([[0.0], [0.5], [0.9]])
    out = lambda_return(rewards, values, discounts, lambda_=0.5)
    r1 = 2.0 + 0.9 * 20.0  # R_1 = r_2 + d_2 * v_2 (R_2 = v_2)
    r0 = 1.0 + 0.5 * (0.5 * 10.0 + 0.5 * r1)
    th.testing.assert_close(out, th.tensor([[r0], [r1]]))
    # lambda = 1: discounted Monte-Carlo with bootstrap; lambda = 0: one-step TD targets
    mc = lambda_return(rewards, values, discounts, lambda_=1.0)
    th.testing.assert_close(mc[0], th.tensor([1.0 + 0.5 * r1]))
    td = lambda_return(rewards, values, discounts, lambda_=0.0)
    th.testing.assert_close(td[:, 0], th.tensor([1.0 + 0.5 * 10.0, r1]))


def test_lambda_return_rejects_bad_shapes():
    with pytest.raises(ValueError, match="share a shape"):
        lambda_return(th.zeros(3, 2), th.zeros(3, 2), th.zeros(2, 2))


def test_return_normalizer_percentiles_and_floor():
    norm = ReturnNormalizer(decay=0.5)
    norm.update(th.linspace(0, 100, 101))  # 5th..95th percentile range = 90
    assert float(norm.scale) == pytest.approx(90.0)
    norm.update(th.linspace(0, 10, 101))  # range 9 -> EMA 0.5 * 90 + 0.5 * 9
    assert float(norm.scale) == pytest.approx(49.5)
    small = ReturnNormalizer()
    small.update(th.linspace(0, 0.1, 11))
    assert float(small.scale) == 1.0  # max(1, S): small returns are not scaled up


def test_world_model_loss_terms_and_backward():
    th.manual_seed(0)
    wm = WorldModel(_vector_space(), A, deter_size=8, stoch_size=4, hidden_size=16)
    obs = {"obs": th.randn(B, T, 4), "prev_reward": th.randn(B, T, 1)}
    _, actions, rewards, is_first = _inputs()
    out = wm.loss(obs, actions, rewards, is_first, th.zeros(B, T))
    assert set(out.terms) == {"recon", "reward", "continue", "kl"}
    assert out.total.dim() == 0 and bool(th.isfinite(out.total))
    out.total.backward()
    assert wm.encoder.mlp[0].weight.grad is not None and wm.reward_head[0].weight.grad is not None


def test_kl_forms_hand_computed():
    """balanced: 0.8 KL(sg q || p) + 0.2 max(KL(q || sg p), free); plain: max(KL(q || p), free), zero gradient below."""
    th.manual_seed(0)
    wm = WorldModel(_vector_space(), A, deter_size=8, stoch_size=4, hidden_size=16)
    obs = {"obs": th.randn(B, T, 4), "prev_reward": th.randn(B, T, 1)}
    _, actions, rewards, is_first = _inputs()
    th.manual_seed(1)
    out = wm.loss(obs, actions, rewards, is_first, th.zeros(B, T), config=dict(free_nats=0.5, kl_form="plain"))
    st = out.states
    kl = gaussian_kl(st.post_mean, st.post_std, st.prior_mean, st.prior_std)
    th.testing.assert_close(out.terms["kl"], kl.clamp(min=0.5).mean())
    th.manual_seed(1)
    bal = wm.loss(obs, actions, rewards, is_first, th.zeros(B, T), config=dict(free_nats=0.5, kl_balance=0.8, kl_form="balanced"))
    kl_b = gaussian_kl(bal.states.post_mean, bal.states.post_std, bal.states.prior_mean, bal.states.prior_std)
    th.testing.assert_close(bal.terms["kl"], 0.8 * kl_b.mean() + 0.2 * kl_b.clamp(min=0.5).mean())
    # plain: far above the KL, no gradient reaches the prior; balanced: the prior's share still trains it
    for form, expect_grad in (("plain", False), ("balanced", True)):
        wm.zero_grad()
        wm.loss(obs, actions, rewards, is_first, th.zeros(B, T), config=dict(free_nats=1e6, kl_form=form)).terms["kl"].backward()
        grad = wm.rssm.prior_net[0].weight.grad
        assert (grad is not None and float(grad.abs().sum()) > 0) == expect_grad, form
    with pytest.raises(ValueError, match="kl_form"):
        wm.loss(obs, actions, rewards, is_first, th.zeros(B, T), config=dict(kl_form="other"))


def test_pixel_world_model_shapes():
    space = spaces.Dict(
        {"obs": spaces.Box(0, 255, (3, 64, 64), np.uint8), "prev_reward": spaces.Box(-np.inf, np.inf, (1,), np.float32)}
    )
    wm = WorldModel(space, A, deter_size=8, stoch_size=4, hidden_size=16, cnn_depth=4)
    obs = {"obs": th.randint(0, 256, (2, 3, 3, 64, 64), dtype=th.uint8), "prev_reward": th.zeros(2, 3, 1)}
    assert wm.encoder(obs, (2, 3)).shape == (2, 3, wm.encoder.out_dim)
    feat = th.randn(2, 3, wm.feat_dim)
    assert wm.decoder.loss(feat, obs).shape == (2, 3)


def test_observation_layout_errors_name_the_problem():
    with pytest.raises(TypeError, match="Dict observation"):
        observation_layout(spaces.Box(-1, 1, (3,)))
    with pytest.raises(TypeError, match="'obs'.*Discrete"):
        observation_layout(spaces.Dict({"obs": spaces.Discrete(3), "prev_reward": spaces.Box(-1, 1, (1,))}))
    with pytest.raises(ValueError, match="64x64"):
        observation_layout(spaces.Dict({"obs": spaces.Box(0, 255, (32, 32, 3), np.uint8), "prev_reward": spaces.Box(-1, 1, (1,))}))
    with pytest.raises(ValueError, match="nothing to encode"):
        observation_layout(spaces.Dict({"prev_reward": spaces.Box(-1, 1, (1,))}))
    layout = observation_layout(
        spaces.Dict(
            {
                "pixels": spaces.Box(0, 255, (64, 64, 3), np.uint8),
                "state": spaces.Box(-1, 1, (5,)),
                "prev_reward": spaces.Box(-1, 1, (1,)),
                "prev_action": spaces.Box(-1, 1, (2,)),
            }
        )
    )
    assert layout.image_keys == ("pixels",) and layout.vector_keys == ("state",) and layout.vector_dim == 5


# --------------------------------------------------------------------------- fast paths (issue 6): same arithmetic
@pytest.mark.parametrize("rows", [2, 300])  # below and above the exp-based ELU's size threshold
def test_elu_matches_torch_values_and_gradients(rows):
    from sb3_tad.world_model import elu

    x = (th.randn(rows, 128, generator=th.Generator().manual_seed(0)) * 3).requires_grad_(True)
    x.data[0, :4] = th.tensor([0.0, -1e-8, 1e-8, -30.0])  # the kink, tiny values either side, saturation
    grad = th.randn(rows, 128, generator=th.Generator().manual_seed(1))
    out = elu(x)
    (got,) = th.autograd.grad(out, x, grad)
    ref = th.nn.functional.elu(x)
    (want,) = th.autograd.grad(ref, x, grad)
    th.testing.assert_close(out, ref, rtol=0, atol=1e-7)
    th.testing.assert_close(got, want, rtol=1e-6, atol=1e-6)
    assert bool((out[x > 0] == x[x > 0]).all()), "the positive side must be exactly the identity"


def test_run_mlp_equals_module_call():
    from sb3_tad.world_model import mlp, run_mlp

    net = mlp(6, 3, 200, 2)
    x = th.randn(40, 6, generator=th.Generator().manual_seed(0))
    th.testing.assert_close(run_mlp(net, x), net(x), rtol=1e-6, atol=1e-6)
    other = th.nn.Sequential(th.nn.Linear(6, 5), th.nn.Tanh(), th.nn.Linear(5, 2))  # other layers go through __call__
    th.testing.assert_close(run_mlp(other, x), other(x))


def _reference_observe(rssm: RSSM, embed, actions, rewards, is_first):
    """observe() written step by step with module calls and per-step indexing (the straightforward form)."""
    B_, T_, _ = embed.shape
    deter, stoch = th.zeros(B_, rssm.deter_size), th.zeros(B_, rssm.stoch_size)
    prev_r = th.zeros(B_, 1)
    deters, means = [], []
    for t in range(T_):
        k = 1.0 - is_first[:, t : t + 1]
        deter, stoch, prev_r = deter * k, stoch * k, prev_r * k
        latent_r = prev_r if rssm.reward_lag else rewards[:, t : t + 1] * k
        x = rssm.img_in_stoch(stoch) + rssm.img_in_action(actions[:, t] * k)
        if rssm.reward_input == "gru":
            x = x + rssm.img_in_reward(symlog(latent_r))
        deter = rssm.gru(th.nn.functional.elu(x), deter)
        y = rssm.post_in_deter(deter) + rssm.post_in_embed(embed[:, t])
        if rssm.reward_input == "posterior":
            y = y + rssm.post_in_reward(symlog(latent_r))
        mean, _ = rssm.post_out(th.nn.functional.elu(y)).chunk(2, -1)
        stoch = mean
        prev_r = rewards[:, t : t + 1]
        deters.append(deter)
        means.append(mean)
    return th.stack(deters, 1), th.stack(means, 1)


@pytest.mark.parametrize("reward_lag", [1, 0])
@pytest.mark.parametrize("reward_input", ["gru", "posterior", None])
def test_observe_matches_step_by_step_reference(reward_input, reward_lag):
    """The batched/unbound/skipped-reset filtering computes what the plain per-step loop computes, and its
    gradients reach the embedding of every step."""
    th.manual_seed(0)
    rssm = RSSM(A, E, deter_size=7, stoch_size=4, hidden_size=8, reward_input=reward_input, reward_lag=reward_lag)
    embed, actions, rewards, is_first = _inputs()
    is_first[1, 3] = 1  # a mid-sequence episode start in one row only
    actions[1, 3] = 0
    rewards[1, 3] = 0
    embed.requires_grad_(True)
    out = rssm.observe(embed, actions, rewards, is_first, sample=False)
    deter, mean = _reference_observe(rssm, embed, actions, rewards, is_first)
    th.testing.assert_close(out.deter, deter)
    th.testing.assert_close(out.post_mean, mean)
    (g,) = th.autograd.grad(out.post_mean.sum(), embed)
    (g_ref,) = th.autograd.grad(mean.sum(), embed)
    th.testing.assert_close(g, g_ref)
    assert bool((g.abs().sum(-1) > 0).all())
