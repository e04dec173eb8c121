"""Checkpoints are written atomically and a damaged one fails with an error that names it."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common import save_util
from tests.presets import TINY_TAD, with_settings
from tests.toy_envs import ToySpeedEnv

from sb3_tad import TAD
from tad_envs.wrappers import RewardObservationWrapper

TINY = with_settings(TINY_TAD, learning_starts=30, buffer_size=500, behavior_kwargs=dict(imagination_batch=8))


@pytest.fixture(scope="module")
def model():
    m = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
    m.learn(60)
    return m


def _move_defaults(monkeypatch, cls, **values) -> None:
    """Change the defaults of the settings dataclass ``cls`` for this test (a later release's defaults)."""
    import dataclasses

    names = [f.name for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING]
    defaults = list(cls.__init__.__defaults__)
    for field, value in values.items():
        defaults[names.index(field)] = value
    monkeypatch.setattr(cls.__init__, "__defaults__", tuple(defaults))


def _params(m):
    return {k: v.detach().clone() for k, v in m.policy.state_dict().items()}


def test_save_leaves_no_temporary_file(model, tmp_path):
    model.save(tmp_path / "ckpt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.zip"]
    loaded = TAD.load(tmp_path / "ckpt")
    for k, v in _params(model).items():
        assert (loaded.policy.state_dict()[k] == v).all(), k


def test_crash_mid_save_keeps_the_last_checkpoint(model, tmp_path, monkeypatch):
    path = tmp_path / "ckpt.zip"
    model.save(path)
    good = path.read_bytes()

    real = save_util.save_to_zip_file

    def crash_halfway(save_path, *args, **kwargs):
        real(save_path, *args, **kwargs)
        with open(save_path, "r+b") as f:  # a torn write, then the process dies
            f.truncate(100)
        raise KeyboardInterrupt("killed mid-save")

    import stable_baselines3.common.base_class as base_class

    monkeypatch.setattr(base_class, "save_to_zip_file", crash_halfway)
    with pytest.raises(KeyboardInterrupt):
        model.save(path)
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.zip"]
    TAD.load(path)  # still loadable


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_corrupt_checkpoint_names_the_problem(model, tmp_path, damage):
    path = tmp_path / "ckpt.zip"
    model.save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] if damage == "truncate" else np.random.default_rng(0).bytes(len(data)))
    with pytest.raises(ValueError, match="corrupt checkpoint"):
        TAD.load(path)


def test_missing_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        TAD.load(tmp_path / "nothing.zip")


def test_another_algorithms_checkpoint_is_named_not_called_corrupt(tmp_path):
    from stable_baselines3 import SAC

    sac = SAC("MlpPolicy", "Pendulum-v1", buffer_size=100, learning_starts=0, policy_kwargs=dict(net_arch=[8]), seed=0)
    sac.save(tmp_path / "sac.zip")
    with pytest.raises(ValueError) as info:
        TAD.load(tmp_path / "sac.zip")
    message = str(info.value)
    assert "another algorithm" in message and "stable_baselines3.sac.policies.SACPolicy" in message
    assert "sb3_tad.policies.TADPolicy" in message and "corrupt" not in message
    SAC.load(tmp_path / "sac.zip")  # the file itself is fine


def test_checkpoint_refuses_an_env_of_another_task_distribution(tmp_path):
    import gymnasium as gym

    import tad_envs  # noqa: F401  (registers the suite)

    tiny = {**TINY, "buffer_size": 100}
    TAD("TadCheetahSpeed-v0", seed=0, **tiny).save(tmp_path / "speed.zip")
    # Same observation and action shapes as TadCheetahSpeed-v0 (17 / 6); other tasks.
    for other in ("TadHalfCheetahVel-v0", "TadCheetahMix-v0", "TadCheetahSpeedB015-v0"):
        with pytest.raises(ValueError, match=f"trained on TadCheetahSpeed-v0.*{other}.*training tasks differ"):
            TAD.load(tmp_path / "speed.zip", env=gym.make(other))
    # The same distribution loads, on either split.
    for split in ("train", "test"):
        loaded = TAD.load(tmp_path / "speed.zip", env=gym.make("TadCheetahSpeed-v0", split=split))
        assert loaded.n_tasks == 4
    # A checkpoint written before the signature existed loads without the check.
    old = TAD("TadCheetahSpeed-v0", seed=0, **tiny)
    del old._task_signature, old._env_id
    old.save(tmp_path / "old.zip")
    TAD.load(tmp_path / "old.zip", env=gym.make("TadCheetahMix-v0"))


def test_checkpoints_from_before_the_behavior_module_load(tmp_path):
    """A zip whose actor, critics and their optimisers sit directly on the policy (``policy.actor.*``,
    ``policy.actor_optimizer.pth``: the layout before ``policy.behavior``) loads and acts like the model it saved."""
    import io
    import zipfile

    import torch as th

    m = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **with_settings(TINY, behavior_kwargs=dict(actor_entropy="auto_0.1")))
    m.learn(60)
    m.save(tmp_path / "new.zip")
    legacy = tmp_path / "legacy.zip"
    renames = {"policy.behavior.actor_optimizer.pth": "policy.actor_optimizer.pth",
               "policy.behavior.critic_optimizer.pth": "policy.critic_optimizer.pth",
               "policy.behavior.entropy_optimizer.pth": "entropy_coef_optimizer.pth"}  # fmt: skip
    with zipfile.ZipFile(tmp_path / "new.zip") as src, zipfile.ZipFile(legacy, "w") as dst:
        for name in src.namelist():
            raw = src.read(name)
            if name == "policy.pth":
                state = th.load(io.BytesIO(raw), weights_only=False)
                coef = state.pop("behavior.log_entropy_coef")
                state = {k.removeprefix("behavior."): v for k, v in state.items()}
                buf = io.BytesIO()
                th.save(state, buf)
                raw = buf.getvalue()
                buf = io.BytesIO()
                th.save({"log_entropy_coef": coef.detach().clone()}, buf)
                dst.writestr("pytorch_variables.pth", buf.getvalue())
            if name != "pytorch_variables.pth":
                dst.writestr(renames.get(name, name), raw)
    loaded = TAD.load(legacy)
    obs = {k: np.asarray(v, dtype=np.float32)[None] for k, v in RewardObservationWrapper(ToySpeedEnv()).reset(seed=1)[0].items()}
    for deterministic in (True,):
        want, _ = m.predict(obs, deterministic=deterministic)
        got, _ = loaded.predict(obs, deterministic=deterministic)
        np.testing.assert_array_equal(got, want)
    assert loaded.log_entropy_coef is not None and float(loaded.log_entropy_coef) == float(m.log_entropy_coef)
    assert loaded.policy.behavior.entropy_optimizer.state_dict()["state"]


def test_a_checkpoint_keeps_its_settings_when_the_defaults_change(tmp_path, monkeypatch):
    """Every setting of the loss and behaviour groups is saved resolved, not only the ones a user named."""
    from sb3_tad.behavior import BehaviorConfig
    from sb3_tad.world_model import WorldModelLossConfig

    m = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
    m.save(tmp_path / "model.zip")
    saved_behavior, saved_loss = m.policy.behavior.config, m.policy.world_model.loss_config
    _move_defaults(monkeypatch, BehaviorConfig, actor_entropy="auto_0.5")
    _move_defaults(monkeypatch, WorldModelLossConfig, free_nats=2.5)
    assert BehaviorConfig().actor_entropy == "auto_0.5" and WorldModelLossConfig().free_nats == 2.5  # new defaults
    loaded = TAD.load(tmp_path / "model.zip", env=ToySpeedEnv())
    assert loaded.policy.behavior.config == saved_behavior and loaded.policy.world_model.loss_config == saved_loss


def test_load_changes_only_the_settings_it_names(tmp_path):
    """``load(path, behavior_kwargs=...)`` (how rl_zoo3 resumes a run) keeps the checkpoint's other settings."""
    m = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **with_settings(
        TINY, behavior_kwargs=dict(actor_entropy=1e-3, lambda_=0.9), world_model_kwargs=dict(free_nats=2.0),
    ))  # fmt: skip
    m.save(tmp_path / "model.zip")
    loaded = TAD.load(tmp_path / "model.zip", env=ToySpeedEnv(), behavior_kwargs=dict(imagination_batch=4),
                      world_model_kwargs=dict(kl_scale=0.5))  # fmt: skip
    behavior, loss = loaded.policy.behavior.config, loaded.policy.world_model.loss_config
    assert (behavior.actor_entropy, behavior.lambda_, behavior.imagination_batch) == (1e-3, 0.9, 4)
    assert (loss.free_nats, loss.kl_scale) == (2.0, 0.5)


def test_a_checkpoint_saved_with_partial_behaviour_settings_keeps_the_entropy_rule_it_trained_with(tmp_path):
    """Before every setting was saved, a checkpoint held only the ones its user named; the entropy default has
    changed since (a learned coefficient), so what it does not name is the fixed weight of then."""
    import zipfile

    assert TAD("MultiInputPolicy", ToySpeedEnv(), **TINY).policy.behavior.config.actor_entropy == "auto_0.1"
    m = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **with_settings(TINY, behavior_kwargs=dict(actor_entropy=3e-4)))
    m.save(tmp_path / "new.zip")
    with zipfile.ZipFile(tmp_path / "new.zip") as src:
        members = {name: src.read(name) for name in src.namelist()}
    data = save_util.json_to_data(members["data"].decode())
    data["behavior_kwargs"] = {"imagination_batch": 8}  # what TINY names
    members["data"] = save_util.data_to_json(data).encode()
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as dst:
        for name, raw in members.items():
            dst.writestr(name, raw)
    loaded = TAD.load(tmp_path / "old.zip", env=ToySpeedEnv())
    config = loaded.policy.behavior.config
    assert (config.actor_entropy, config.entropy_lr, config.imagination_batch) == (3e-4, None, 8)
    assert loaded.policy.behavior.log_entropy_coef is None


def test_a_checkpoint_saved_with_partial_loss_settings_keeps_the_kl_it_trained_with(tmp_path, monkeypatch):
    """Checkpoints that held only the settings their user named trained with the balanced KL with 1 free nat: what
    such a checkpoint does not name is the KL of then, whatever today's defaults; one that saved every setting keeps
    its own."""
    import zipfile

    from sb3_tad.world_model import WorldModelLossConfig

    m = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
    m.save(tmp_path / "new.zip")
    saved = m.policy.world_model.loss_config
    with zipfile.ZipFile(tmp_path / "new.zip") as src:
        members = {name: src.read(name) for name in src.namelist()}
    data = save_util.json_to_data(members["data"].decode())
    data["world_model_kwargs"] = {"reward_scale": 2.0}  # a user's one named setting
    members["data"] = save_util.data_to_json(data).encode()
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as dst:
        for name, raw in members.items():
            dst.writestr(name, raw)
    _move_defaults(monkeypatch, WorldModelLossConfig, kl_form="plain", free_nats=2.5, kl_scale=0.25)  # neither's KL
    loss = TAD.load(tmp_path / "old.zip", env=ToySpeedEnv()).policy.world_model.loss_config
    assert (loss.kl_form, loss.free_nats, loss.kl_scale, loss.kl_balance, loss.reward_scale) == ("balanced", 1.0, 1.0, 0.8, 2.0)
    assert TAD.load(tmp_path / "new.zip", env=ToySpeedEnv()).policy.world_model.loss_config == saved


def test_checkpoints_with_the_flat_settings_load_them_grouped(tmp_path):
    """A zip whose ``data`` holds the flat settings of before the grouped kwargs (``free_nats``, ``actor_lr``,
    ``imagination_batch``, ``task_loss_weight``, ``reward_target``, ``exploration_noise``, ``reward_input="none"``)
    loads with each setting in its group, and acts like the model it saved."""
    import zipfile

    from stable_baselines3.common.noise import NormalActionNoise

    from sb3_tad import Dreamer

    m = Dreamer("MultiInputPolicy", ToySpeedEnv(), seed=0, **with_settings(
        TINY, world_model_kwargs=dict(free_nats=2.0), behavior_kwargs=dict(actor_lr=1e-4, lambda_=0.9, actor_entropy=3e-4),
        policy_kwargs=dict(reward_target="next"),
    ))  # fmt: skip
    m.learn(60)
    m.save(tmp_path / "new.zip")
    with zipfile.ZipFile(tmp_path / "new.zip") as src:
        members = {name: src.read(name) for name in src.namelist()}
    data = save_util.json_to_data(members["data"].decode())
    assert data["reward_input"] is None and "reward_target" not in data
    for group in ("world_model_kwargs", "task_loss_kwargs", "behavior_kwargs"):
        del data[group]
    policy_kwargs = dict(data["policy_kwargs"])
    policy_kwargs.pop("reward_target")
    data.update(
        policy_kwargs=policy_kwargs, reward_input="none", reward_target="next", exploration_noise=0.3,
        free_nats=2.0, kl_balance=0.8, kl_scale=1.0, kl_form="balanced",
        task_loss_weight=0.5, sc_temperature=0.1, sc_positives="pooled",
        actor_lr=1e-4, critic_lr=3e-4, actor_entropy=3e-4, target_entropy="auto", entropy_lr=None, lambda_=0.9,
        imagination_horizon=4, imagination_batch=8,
    )  # fmt: skip
    members["data"] = save_util.data_to_json(data).encode()
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as dst:
        for name, raw in members.items():
            dst.writestr(name, raw)

    loaded = type(m).load(tmp_path / "old.zip", env=ToySpeedEnv())
    assert loaded.reward_input is None and "free_nats" not in loaded.__dict__ and "exploration_noise" not in loaded.__dict__
    wm, behavior = loaded.policy.world_model, loaded.policy.behavior
    assert wm.loss_config.free_nats == 2.0 and wm.reward_target == "next" and wm.rssm.reward_input is None
    assert behavior.config.actor_lr == 1e-4 and behavior.config.lambda_ == 0.9 and behavior.config.imagination_batch == 8
    assert loaded.task_loss_config.weight == 0.5
    assert isinstance(loaded.action_noise, NormalActionNoise) and np.allclose(loaded.action_noise._sigma, 0.3)
    obs = {k: np.asarray(v, dtype=np.float32)[None] for k, v in RewardObservationWrapper(ToySpeedEnv()).reset(seed=1)[0].items()}
    state_m = state_l = None
    for _ in range(3):  # a few recurrent steps: the filtered latents must agree too
        want, state_m = m.predict(obs, state=state_m, deterministic=True)
        got, state_l = loaded.predict(obs, state=state_l, deterministic=True)
        np.testing.assert_array_equal(got, want)
    loaded.learn(20, reset_num_timesteps=False)  # and it trains on
    loaded.save(tmp_path / "resaved.zip")
    again = type(m).load(tmp_path / "resaved.zip")
    assert again.policy.world_model.loss_config.free_nats == 2.0 and again.reward_input is None


def test_a_checkpoint_without_a_saved_reward_timing_loads_with_arrival(tmp_path):
    """Before TAD saved the resolved ``reward_target`` in ``policy_kwargs``, every route's default was ``"arrival"``:
    such a ``"posterior"`` checkpoint must keep it (the current default of that route is ``"next"``)."""
    import zipfile

    m = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **with_settings(TINY, policy_kwargs=dict(reward_target="arrival")))
    assert m.reward_input == "posterior"
    m.learn(60)
    m.save(tmp_path / "new.zip")
    with zipfile.ZipFile(tmp_path / "new.zip") as src:
        members = {name: src.read(name) for name in src.namelist()}
    data = save_util.json_to_data(members["data"].decode())
    data["policy_kwargs"] = {k: v for k, v in data["policy_kwargs"].items() if k != "reward_target"}
    members["data"] = save_util.data_to_json(data).encode()
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as dst:
        for name, raw in members.items():
            dst.writestr(name, raw)
    loaded = TAD.load(tmp_path / "old.zip", env=ToySpeedEnv())
    assert loaded.policy.world_model.reward_target == "arrival"
    assert TAD.load(tmp_path / "new.zip").policy.world_model.reward_target == "arrival"
    obs = {k: np.asarray(v, dtype=np.float32)[None] for k, v in RewardObservationWrapper(ToySpeedEnv()).reset(seed=1)[0].items()}
    state_m = state_l = None
    for _ in range(3):
        want, state_m = m.predict(obs, state=state_m, deterministic=True)
        got, state_l = loaded.predict(obs, state=state_l, deterministic=True)
        np.testing.assert_array_equal(got, want)
