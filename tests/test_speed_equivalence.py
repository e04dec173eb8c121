"""The speed work of issue 6 computes what the plain modules compute: the flat acting path, symlog/symexp,
the target critic skipping the start state, and the ``embed_size`` encoder option."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch.nn import functional as F

from sb3_tad.behavior import lambda_return
from sb3_tad.policies import TADPolicy
from sb3_tad.world_model import WorldModel, symexp, symlog

ACTION_SPACE = spaces.Box(np.array([-2.0, 0.0, -1.0], np.float32), np.array([3.0, 0.5, 1.0], np.float32))


def _obs_space(keys: int = 2) -> spaces.Dict:
    subspaces = {"obs": spaces.Box(-np.inf, np.inf, (5,), np.float32)}
    if keys > 1:
        subspaces["extra"] = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    subspaces["prev_reward"] = spaces.Box(-np.inf, np.inf, (1,), np.float32)
    return spaces.Dict(subspaces)


def _policy(
    reward_input: str | None, keys: int = 2, embed_size: int | None = None, reward_target: str = "arrival",
    actor_dist: str = "tanh_normal",
) -> TADPolicy:
    th.manual_seed(0)
    return TADPolicy(
        _obs_space(keys), ACTION_SPACE, lambda _: 1e-3, task_loss=None, reward_input=reward_input,
        deter_size=12, stoch_size=4, hidden_size=10, embed_size=embed_size, reward_target=reward_target,
        actor_dist=actor_dist,
    )  # fmt: skip


def _observation(space: spaces.Dict, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {k: (3 * rng.standard_normal((n, *sub.shape))).astype(np.float32) for k, sub in space.spaces.items()}


def _reference_step(policy: TADPolicy, obs: dict[str, np.ndarray], state, starts: np.ndarray, deterministic: bool):
    """One predict() written with plain module calls (nn.Linear, nn.GRUCell, nn.Sequential) and SB3's unscale."""
    wm, rssm, actor = policy.world_model, policy.world_model.rssm, policy.actor
    with th.no_grad():
        n = obs["prev_reward"].shape[0]
        keep = 1.0 - th.as_tensor(starts, dtype=th.float32).reshape(n, 1)
        deter, stoch, prev_a, prev_r = (th.as_tensor(x) * keep for x in state)
        reward_now = th.as_tensor(obs["prev_reward"]).reshape(n, 1)
        latent_r = prev_r if policy.reward_target == "arrival" else reward_now
        x = rssm.img_in_action(prev_a)
        if rssm.img_in_reward is not None:
            x = x + rssm.img_in_reward(symlog(latent_r))
        deter = rssm.gru(F.elu(rssm.img_in_stoch(stoch) + x), deter)
        vec = th.cat([th.as_tensor(obs[k]).reshape(n, -1) for k in wm.encoder.layout.vector_keys], -1)
        embed = wm.encoder.mlp(symlog(vec))
        y = rssm.post_in_embed(embed)
        if rssm.post_in_reward is not None:
            y = y + rssm.post_in_reward(symlog(latent_r))
        mean, raw = rssm.post_out(F.elu(rssm.post_in_deter(deter) + y)).chunk(2, -1)
        if deterministic:
            stoch = mean
            raw_mean = actor.net(th.cat([deter, stoch], -1)).chunk(2, -1)[0]
            action = {"tanh_normal": th.tanh(raw_mean), "dreamer": th.tanh(5 * th.tanh(raw_mean / 5)),
                      "bounded_normal": th.tanh(raw_mean)}[actor.dist]
        else:
            stoch = mean + (F.softplus(raw) + rssm.min_std) * th.randn_like(mean)
            action = actor(th.cat([deter, stoch], -1))[0]
    scaled = action.numpy()
    return policy.unscale_action(scaled), (deter.numpy(), stoch.numpy(), scaled, reward_now.numpy())


@pytest.mark.parametrize("reward_input", ["gru", "posterior", None])
@pytest.mark.parametrize("deterministic", [True, False])
@pytest.mark.parametrize("n_envs,keys", [(1, 1), (3, 2)])
@pytest.mark.parametrize("reward_target,actor_dist", [("arrival", "tanh_normal"), ("next", "dreamer"), ("next", "bounded_normal")])
def test_predict_is_bit_identical_to_the_module_calls(reward_input, deterministic, n_envs, keys, reward_target, actor_dist):
    policy = _policy(reward_input, keys, reward_target=reward_target, actor_dist=actor_dist)
    rng = np.random.default_rng(0)
    state = policy.initial_state(n_envs)
    ref_state = state
    for t in range(4):
        obs = _observation(policy.observation_space, n_envs, rng)  # type: ignore[arg-type]
        starts = np.zeros(n_envs, bool) if t != 2 else (np.arange(n_envs) == 0)  # a reset of env 0 mid-way
        th.manual_seed(t)
        action, state = policy.predict(obs, state, starts, deterministic=deterministic)
        th.manual_seed(t)
        ref_action, ref_state = _reference_step(policy, obs, ref_state, starts, deterministic)
        np.testing.assert_array_equal(action, ref_action)
        for got, want in zip(state, ref_state):
            np.testing.assert_array_equal(got, want)
        assert all(x.dtype == np.float32 for x in state)


def test_predict_does_not_write_into_the_given_state():
    """The state arrays are read without a copy: predict must never modify them."""
    policy = _policy("gru")
    obs = _observation(policy.observation_space, 2, np.random.default_rng(0))  # type: ignore[arg-type]
    _, state = policy.predict(obs, None, np.ones(2, bool), deterministic=True)
    before = tuple(x.copy() for x in state)
    policy.predict(obs, state, np.array([True, False]), deterministic=True)
    policy.predict(obs, state, np.zeros(2, bool), deterministic=False)
    for got, want in zip(state, before):
        np.testing.assert_array_equal(got, want)


def test_predict_sees_parameter_updates_and_replaced_layers():
    """Nothing is cached across calls: an in-place weight change and a replaced layer both change the action."""
    policy = _policy("gru")
    obs = _observation(policy.observation_space, 1, np.random.default_rng(0))  # type: ignore[arg-type]
    base, _ = policy.predict(obs, None, None, deterministic=True)
    with th.no_grad():
        policy.actor.net[-1].bias.add_(0.5)
    moved, _ = policy.predict(obs, None, None, deterministic=True)
    assert not np.allclose(base, moved)
    policy.world_model.rssm.post_out = th.nn.Linear(10, 8)
    replaced, _ = policy.predict(obs, None, None, deterministic=True)
    assert not np.allclose(moved, replaced)


def test_symlog_symexp_equal_the_sign_formulas():
    x = th.cat([th.randn(1000) * 20, th.tensor([0.0, 1e-30, -1e-30, 1e30])])
    np.testing.assert_array_equal(symlog(x).numpy(), (th.sign(x) * th.log1p(th.abs(x))).numpy())
    y = th.randn(1000) * 5
    np.testing.assert_array_equal(symexp(y).numpy(), (th.sign(y) * th.expm1(th.abs(y))).numpy())
    g = th.randn(1000)
    a, b = y.clone().requires_grad_(True), y.clone().requires_grad_(True)
    (symlog(a) * g).sum().backward()
    ((th.sign(b) * th.log1p(th.abs(b))) * g).sum().backward()
    np.testing.assert_array_equal(a.grad.numpy(), b.grad.numpy())


def test_lambda_returns_never_read_the_start_value():
    """Behavior.update runs the target critic on states 1..H only; values[0] must not matter."""
    g = th.Generator().manual_seed(0)
    rewards, values, discounts = th.randn(6, 5, generator=g), th.randn(6, 5, generator=g), th.rand(6, 5, generator=g)
    other = values.clone()
    other[0] = 1e6
    th.testing.assert_close(lambda_return(rewards, values, discounts), lambda_return(rewards, other, discounts), rtol=0, atol=0)


def test_embed_size_sets_the_state_encoder_output():
    space = _obs_space(2)
    default = WorldModel(space, action_dim=3, deter_size=12, stoch_size=4, hidden_size=10)
    assert default.encoder.out_dim == 10 and default.rssm.post_in_embed.in_features == 10
    wide = WorldModel(space, action_dim=3, deter_size=12, stoch_size=4, hidden_size=10, embed_size=64)
    assert wide.encoder.out_dim == 64 and wide.rssm.post_in_embed.in_features == 64
    assert wide.encoder.mlp[0].out_features == 10  # the hidden layer keeps hidden_size
    obs = {k: th.randn(2, 3, *sub.shape) for k, sub in space.spaces.items()}
    assert wide.encoder(obs, (2, 3)).shape == (2, 3, 64)
    for bad in (0, -4, 2.5, True):
        with pytest.raises(ValueError, match="embed_size"):
            WorldModel(space, action_dim=3, hidden_size=10, embed_size=bad)


def test_embed_size_is_a_saved_policy_argument(tmp_path):
    policy = _policy("gru", embed_size=48)
    assert policy.world_model.encoder.out_dim == 48
    policy.save(tmp_path / "policy.pth")
    loaded = TADPolicy.load(tmp_path / "policy.pth")
    assert loaded.embed_size == 48 and loaded.world_model.encoder.out_dim == 48
    obs = _observation(policy.observation_space, 1, np.random.default_rng(0))  # type: ignore[arg-type]
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert _policy("gru").embed_size is None  # the default keeps the old width (hidden_size)


def test_a_policy_file_with_the_flat_behaviour_arguments_loads(tmp_path):
    """``TADPolicy.save`` files from before ``behavior_kwargs`` (``actor_lr=...`` as arguments, ``reward_input="none"``)
    load with the arguments grouped and act like the saved policy."""
    policy = _policy(None)
    policy.save(tmp_path / "new.pth")
    saved = th.load(tmp_path / "new.pth", weights_only=False)
    data = dict(saved["data"])
    behavior = data.pop("behavior_kwargs")
    data.update({k: behavior[k] for k in ("actor_lr", "critic_lr", "actor_entropy", "target_entropy", "entropy_lr")})
    data["reward_input"] = "none"
    th.save({**saved, "data": data}, tmp_path / "old.pth")
    loaded = TADPolicy.load(tmp_path / "old.pth")
    assert loaded.reward_input is None and loaded.behavior.config.critic_lr == behavior["critic_lr"]
    obs = _observation(policy.observation_space, 1, np.random.default_rng(0))  # type: ignore[arg-type]
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


def _seeded_losses(tiny_kwargs: dict, optimizer_kwargs: dict | None, updates: int = 3) -> tuple[list[dict[str, float]], list]:
    from sb3_tad import TAD
    from tests.presets import with_settings
    from tests.toy_envs import ToySpeedEnv

    policy_kwargs = {} if optimizer_kwargs is None else {"optimizer_kwargs": optimizer_kwargs}
    model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, device="cpu", **with_settings(tiny_kwargs, policy_kwargs=policy_kwargs))
    model.learn(80)
    out = []
    for _ in range(updates):
        model.train(gradient_steps=1, batch_size=model.batch_size)
        out.append({k: float(v) for k, v in model.logger.name_to_value.items() if k.startswith("train/") and not k.endswith("_s")})
    # the entropy coefficient's Adam is SAC's own (its lr only), not built from optimizer_kwargs
    optimizers = [model.policy.wm_optimizer, model.policy.behavior.actor_optimizer, model.policy.behavior.critic_optimizer]
    return out, optimizers


def test_adam_is_fused_by_default_and_matches_the_per_tensor_step(tiny_tad_kwargs):
    """The default Adam runs its fused step (``nets.make_optimizer``); a given ``foreach`` wins; same losses."""
    fused, fused_opts = _seeded_losses(tiny_tad_kwargs, None)
    plain, plain_opts = _seeded_losses(tiny_tad_kwargs, {"eps": 1e-5, "foreach": False})
    assert all(o.param_groups[0]["fused"] for o in fused_opts)
    assert not any(o.param_groups[0]["fused"] for o in plain_opts)
    for a, b in zip(fused, plain):
        assert a.keys() == b.keys()
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-5, abs=1e-7), key
