"""The SB3 contract of TAD and its variants: learn / predict / save / load / evaluate_policy, seeds, errors."""

from __future__ import annotations

import os
from operator import attrgetter

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv
from tests.presets import TINY_TAD, with_settings
from tests.toy_envs import TOY_ENV_ID, NoTaskEnv, NonFiniteEnv, ToyDictSpeedEnv, ToyPixelSpeedEnv, ToySpeedEnv, register_toy_envs

from sb3_tad import TAD, Dreamer, DreamerWithReward
from tad_envs.wrappers import RewardObservationWrapper, is_reward_informed

TINY = TINY_TAD

VARIANTS = {
    "tad-ce": (TAD, dict(task_loss="ce")),
    "tad-sc": (TAD, dict(task_loss="sc")),
    "tad-param": (TAD, dict(task_loss="param")),
    "tad-ce-posterior": (TAD, dict(task_loss="ce", reward_input="posterior")),
    "dreamer": (Dreamer, {}),
    "dreamer-w-r": (DreamerWithReward, {}),
}


def _obs_sequence(env: gym.Env, actions: np.ndarray) -> list[dict]:
    out = []
    obs, _ = env.reset(seed=3, options={"task_id": 1})
    for a in actions:
        out.append(obs)
        obs, *_ = env.step(a)
    return out


def _rollout(model, observations: list[dict], deterministic: bool = True) -> np.ndarray:
    state, start, acts = None, np.ones(1, dtype=bool), []
    for obs in observations:
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=deterministic)
        start = np.zeros(1, dtype=bool)
        acts.append(action)
    return np.array(acts)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_variant_learn_predict_save_load_evaluate(name, tmp_path):
    cls, flags = VARIANTS[name]
    model = cls("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY, **flags)
    model.learn(150)
    assert model.num_timesteps >= 150 and model._n_updates > 0
    eval_env = RewardObservationWrapper(ToySpeedEnv(split="test"))
    mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=2, warn=False)
    assert np.isfinite(mean)

    observations = _obs_sequence(RewardObservationWrapper(ToySpeedEnv()), np.full((6, 1), 0.5, np.float32))
    before = _rollout(model, observations)
    assert before.shape == (6, 1) and np.all(np.abs(before) <= 1.0)
    model.save(tmp_path / "model")
    loaded = cls.load(tmp_path / "model", env=ToySpeedEnv())
    assert type(loaded) is cls and loaded.task_loss == model.task_loss and loaded.reward_input == model.reward_input
    np.testing.assert_array_equal(_rollout(loaded, observations), before)
    for opt in ("wm_optimizer", "behavior.actor_optimizer", "behavior.critic_optimizer"):
        saved = attrgetter(opt)(model.policy).state_dict()["state"]
        restored = attrgetter(opt)(loaded.policy).state_dict()["state"]
        assert saved.keys() == restored.keys() and len(saved) > 0
        th.testing.assert_close(saved[0]["exp_avg"], restored[0]["exp_avg"])
    loaded.learn(40, reset_num_timesteps=False)  # learning continues after load
    assert loaded.num_timesteps >= model.num_timesteps + 40


def test_variant_flags():
    assert (Dreamer.__mro__[1], Dreamer("MultiInputPolicy", ToySpeedEnv(), **TINY).task_loss) == (TAD, None)
    d = Dreamer("MultiInputPolicy", ToySpeedEnv(), **TINY)
    assert d.reward_input is None and d.policy.world_model.task_head is None
    dr = DreamerWithReward("MultiInputPolicy", ToySpeedEnv(), **TINY)
    assert dr.reward_input == "gru" and dr.task_loss is None
    t = TAD("MultiInputPolicy", ToySpeedEnv(), **TINY)
    assert t.task_loss == "ce" and t.reward_input == "posterior" and t.n_tasks == 4
    assert t.policy.world_model.task_head.out_dim == 4
    # each route's reward timing, unless named: the authors' "next" for the posterior, "arrival" otherwise
    assert [m.policy.world_model.reward_target for m in (t, dr, d)] == ["next", "arrival", "arrival"]
    assert t.policy_kwargs["reward_target"] == "next"  # saved with the model, not re-derived on load
    named = TAD("MultiInputPolicy", ToySpeedEnv(), **with_settings(TINY, policy_kwargs=dict(reward_target="arrival")))
    assert named.policy.world_model.reward_target == "arrival"


def test_pixel_env(tmp_path):
    model = TAD("CnnPolicy", ToyPixelSpeedEnv(episode_steps=10), seed=0, **{**TINY, "learning_starts": 40, "train_freq": 20})
    model.learn(80)
    assert model._n_updates > 0
    env = RewardObservationWrapper(ToyPixelSpeedEnv(episode_steps=10))
    mean, _ = evaluate_policy(model, env, n_eval_episodes=1, warn=False)
    assert np.isfinite(mean)
    model.save(tmp_path / "pix")
    loaded = TAD.load(tmp_path / "pix")
    observations = _obs_sequence(env, np.zeros((4, 1), np.float32))
    np.testing.assert_array_equal(_rollout(loaded, observations), _rollout(model, observations))


def test_dict_observation_env():
    """A Dict observation (image + state) keeps its keys at the top level next to the previous reward."""
    model = TAD("MultiInputPolicy", ToyDictSpeedEnv(episode_steps=10), seed=0, **{**TINY, "learning_starts": 40, "train_freq": 20})
    assert set(model.observation_space.spaces) == {"pixels", "state", "prev_reward"}
    layout = model.policy.world_model.encoder.layout
    assert layout.image_keys == ("pixels",) and layout.vector_keys == ("state",)
    model.learn(60)
    assert model._n_updates > 0
    obs = model.env.reset()
    actions, state = model.predict(obs, episode_start=np.ones(1, bool))
    assert actions.shape == (1, 1) and np.isfinite(actions).all()


def test_env_id_vecenv_and_wrapping():
    register_toy_envs()
    model = TAD(TOY_ENV_ID, **TINY)  # an env id alone: SB3 users' shortest form
    assert is_reward_informed(model.env) and model.n_tasks == 4
    venv = DummyVecEnv([ToySpeedEnv, ToySpeedEnv])
    model = TAD("MultiInputPolicy", venv, **TINY)
    assert model.n_envs == 2 and is_reward_informed(model.env)
    model.learn(120)
    actions, state = model.predict(model.env.reset(), episode_start=np.ones(2, bool), deterministic=True)
    assert actions.shape == (2, 1) and state[0].shape == (2, 16)
    # an env that already carries the reward is not wrapped twice
    wrapped = TAD("MultiInputPolicy", RewardObservationWrapper(ToySpeedEnv()), **TINY)
    assert set(wrapped.observation_space.spaces) == {"obs", "prev_reward"}


def test_predict_state_contract():
    model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
    env = RewardObservationWrapper(ToySpeedEnv())
    obs, _ = env.reset(seed=0)
    action, state = model.predict(obs, deterministic=True)  # state=None: start of an episode
    assert action.shape == (1,) and len(state) == 4
    h, s, a, r = state
    assert h.shape == (1, 16) and s.shape == (1, 4) and a.shape == (1, 1) and r.shape == (1, 1)
    obs2, *_ = env.step(action)
    _, state2 = model.predict(obs2, state=state, episode_start=np.zeros(1, bool), deterministic=True)
    assert not np.allclose(state2[0], state[0])
    # episode_start resets: same as starting from scratch
    a_reset, s_reset = model.predict(obs2, state=state2, episode_start=np.ones(1, bool), deterministic=True)
    a_fresh, s_fresh = model.predict(obs2, state=None, deterministic=True)
    np.testing.assert_array_equal(a_reset, a_fresh)
    np.testing.assert_array_equal(s_reset[0], s_fresh[0])
    with pytest.raises(ValueError, match="RewardObservationWrapper"):
        model.predict(np.zeros(1, np.float32))


def test_same_seed_same_losses_and_actions():
    def run():
        model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
        model.learn(100)
        logs = dict(model.logger.name_to_value)
        obs = _obs_sequence(RewardObservationWrapper(ToySpeedEnv()), np.zeros((3, 1), np.float32))
        return logs, _rollout(model, obs, deterministic=False)

    (logs1, acts1), (logs2, acts2) = run(), run()
    assert logs1["train/world_model_loss"] == logs2["train/world_model_loss"]
    assert logs1["train/actor_loss"] == logs2["train/actor_loss"]
    np.testing.assert_array_equal(acts1, acts2)


def test_logging_callbacks_progress_bar_tensorboard(tmp_path):
    calls = []

    class Count(BaseCallback):
        def _on_step(self) -> bool:
            calls.append(self.num_timesteps)
            return True

    model = TAD("MultiInputPolicy", ToySpeedEnv(), tensorboard_log=str(tmp_path), **TINY)
    model.learn(100, callback=Count(), progress_bar=True)
    assert len(calls) == model.num_timesteps >= 100  # SB3 collects whole train_freq chunks
    logs = model.logger.name_to_value
    for key in ("world_model_loss", "recon_loss", "kl", "reward_loss", "task_loss", "task_accuracy",
                "actor_loss", "critic_loss", "imagined_return", "return_scale"):
        assert f"train/{key}" in logs, key
    events = [f for _, _, files in os.walk(tmp_path) for f in files if f.startswith("events.out")]
    assert events


def test_replay_buffer_save_load(tmp_path):
    model = TAD("MultiInputPolicy", ToySpeedEnv(), **TINY)
    model.learn(70)
    model.save_replay_buffer(tmp_path / "buffer")
    other = TAD("MultiInputPolicy", ToySpeedEnv(), **TINY)
    other.load_replay_buffer(tmp_path / "buffer")
    assert other.replay_buffer.size() == model.replay_buffer.size() > 0


def test_stop_training_from_callback():
    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps < 30

    model = TAD("MultiInputPolicy", ToySpeedEnv(), **TINY)
    model.learn(500, callback=Stop())
    assert model.num_timesteps == 30


# ----------------------------------------------------------------------------- bad input
def test_discrete_actions_are_refused():
    with pytest.raises(TypeError, match="continuous \\(Box\\) action"):
        TAD("MultiInputPolicy", "CartPole-v1", task_loss=None)


def test_task_term_needs_task_labels():
    with pytest.raises(ValueError, match="task_id"):
        TAD("MultiInputPolicy", "Pendulum-v1", task_loss="ce")
    Dreamer("MultiInputPolicy", "Pendulum-v1", **TINY).learn(70)  # no task term: fine without labels
    model = TAD("MultiInputPolicy", NoTaskEnv(), **TINY)
    with pytest.raises(ValueError, match="info\\['task_id'\\]"):
        model.learn(10)


def test_unencodable_observation_space():
    class DiscreteObs(gym.Env):
        observation_space = spaces.Discrete(4)
        action_space = spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            return 0, {}

        def step(self, action):
            return 0, 0.0, False, False, {}

    with pytest.raises(TypeError, match="cannot encode observation key 'obs'"):
        Dreamer("MultiInputPolicy", DiscreteObs())


def test_non_finite_loss_names_the_loss():
    model = Dreamer("MultiInputPolicy", NonFiniteEnv(), **TINY)  # Dreamer's policy never sees the (inf) reward
    with pytest.raises(RuntimeError, match="world-model loss 'reward' became non-finite .* at update 0"):
        model.learn(200)


def test_non_finite_actions_are_refused():
    model = TAD("MultiInputPolicy", NonFiniteEnv(), **{**TINY, "learning_starts": 0})
    with pytest.raises(RuntimeError, match="non-finite action"):
        model.learn(50)


def test_bad_flags():
    with pytest.raises(ValueError, match="task_loss"):
        TAD("MultiInputPolicy", ToySpeedEnv(), task_loss="kl")
    with pytest.raises(ValueError, match="reward_input"):
        TAD("MultiInputPolicy", ToySpeedEnv(), reward_input="decoder")
    with pytest.raises(ValueError, match="seq_len"):
        TAD("MultiInputPolicy", ToySpeedEnv(), seq_len=0)
    with pytest.raises(ValueError, match="sc_positives must be one of .*'per-step'"):
        TAD("MultiInputPolicy", ToySpeedEnv(), task_loss="sc", task_loss_kwargs=dict(sc_positives="per-step"))
    with pytest.raises(ValueError, match="reward_input must be one of .*None turns the reward input off"):
        TAD("MultiInputPolicy", ToySpeedEnv(), reward_input="none")  # the old "off" value


@pytest.mark.parametrize(
    "group,key",
    [("behavior_kwargs", "imagination_steps"), ("world_model_kwargs", "free_nat"), ("task_loss_kwargs", "task_loss_weight")],
)
def test_unknown_setting_names_the_key_and_the_valid_ones(group, key):
    with pytest.raises(ValueError, match=rf"unknown key '{key}' in {group}.*valid keys: "):
        TAD("MultiInputPolicy", ToySpeedEnv(), **with_settings(TINY, **{group: {key: 1}}))
    with pytest.raises(ValueError, match=r"unknown key 'imagination_horizn' in behavior_kwargs \(did you mean 'imagination_horizon'\?\); valid keys: actor_lr, "):
        TAD("MultiInputPolicy", ToySpeedEnv(), behavior_kwargs={"imagination_horizn": 3})


def test_settings_groups_accept_their_dataclass_and_reach_their_units():
    from sb3_tad.world_model import WorldModelLossConfig

    model = TAD(
        "MultiInputPolicy", ToySpeedEnv(), **with_settings(
            TINY, world_model_kwargs=WorldModelLossConfig(free_nats=2.0), behavior_kwargs=dict(critic_lr=1e-3),
            task_loss_kwargs=dict(weight=0.5), policy_kwargs=dict(reward_target="next"),
        ),
    )  # fmt: skip
    assert model.policy.world_model.loss_config.free_nats == 2.0
    assert model.policy.behavior.config.critic_lr == 1e-3 and model.policy.behavior.config.imagination_batch == 16
    assert model.policy.behavior.critic_optimizer.param_groups[0]["lr"] == 1e-3
    assert model.task_loss_config.weight == 0.5 and model.policy.world_model.reward_target == "next"


@pytest.mark.parametrize("positives", ["pooled", "per_step"])
def test_sc_positives_picks_the_supcon_form(positives, monkeypatch, tmp_path):
    import sb3_tad.tad as tad_module
    from sb3_tad.task_losses import supervised_contrastive_loss

    real, seen = tad_module.task_term, []

    def spy(kind, head_output, task_id=None, *args, **kwargs):
        loss, metrics = real(kind, head_output, task_id, *args, **kwargs)
        with th.no_grad():
            forms = {p: supervised_contrastive_loss(head_output, task_id, 0.1, positives=p).item() for p in ("pooled", "per_step")}
        seen.append((loss.item(), forms))
        return loss, metrics

    monkeypatch.setattr(tad_module, "task_term", spy)
    model = TAD("MultiInputPolicy", ToySpeedEnv(), task_loss="sc", seed=0, **with_settings(TINY, task_loss_kwargs=dict(sc_positives=positives)))
    model.learn(100)
    assert seen
    other = "pooled" if positives == "per_step" else "per_step"
    for loss, forms in seen:
        assert loss == pytest.approx(forms[positives], rel=1e-5) and loss != pytest.approx(forms[other], rel=1e-5)
    model.save(tmp_path / "m.zip")
    assert TAD.load(tmp_path / "m.zip").task_loss_config.sc_positives == positives


@pytest.mark.pixels
def test_suite_pixel_env(tmp_path):
    """One API round on a suite id with pixels (skipped where MuJoCo cannot render)."""
    import tad_envs  # noqa: F401

    try:
        env = gym.make("TadCheetahSpeed-v0", obs_type="pixels")
        env.reset(seed=0)
    except Exception as exc:  # no GL backend (set MUJOCO_GL=egl or osmesa)
        pytest.skip(f"MuJoCo rendering unavailable: {exc}")
    model = TAD("MultiInputPolicy", env, seed=0, **{**TINY, "learning_starts": 40, "train_freq": 20})
    model.learn(60)
    assert model._n_updates > 0
    model.save(tmp_path / "cheetah")
    loaded = TAD.load(tmp_path / "cheetah")
    eval_env = RewardObservationWrapper(gym.make("TadCheetahSpeed-v0", obs_type="pixels", split="test"))
    obs = _obs_sequence(eval_env, np.zeros((3, 6), np.float32))
    np.testing.assert_array_equal(_rollout(loaded, obs), _rollout(model, obs))


def test_actor_act_draws_what_forward_draws():
    """Acting skips the log-probability but samples the same action from the same random stream."""
    model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
    actor = model.policy.actor
    feat = th.randn(5, 20, generator=th.Generator().manual_seed(0))
    th.manual_seed(3)
    sampled, _ = actor(feat)
    th.manual_seed(3)
    th.testing.assert_close(actor.act(feat), sampled)
    th.testing.assert_close(actor.act(feat, deterministic=True), actor(feat, deterministic=True)[0])


def test_predict_obs_errors_and_pixel_strides():
    model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
    env = RewardObservationWrapper(ToySpeedEnv())
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="'obs'"):
        model.predict({"prev_reward": obs["prev_reward"]})
    reversed_obs = {k: np.ascontiguousarray(v[::-1])[::-1] for k, v in obs.items()}  # negative strides
    np.testing.assert_array_equal(model.predict(reversed_obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_predict_state_does_not_alias_the_observation():
    model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
    obs, _ = RewardObservationWrapper(ToySpeedEnv()).reset(seed=0)
    obs = {k: np.array(v, dtype=np.float32) for k, v in obs.items()}
    obs["prev_reward"][:] = 0.25
    _, state = model.predict(obs, deterministic=True)
    obs["prev_reward"][:] = 7.0  # an env that reuses its observation buffer
    assert state[3][0, 0] == np.float32(0.25)


def test_auto_entropy_coefficient_follows_the_target_and_round_trips(tmp_path):
    # A target far above any reachable entropy: the learned coefficient must grow; far below: it must shrink.
    up = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **with_settings(TINY, behavior_kwargs=dict(actor_entropy="auto_0.1", target_entropy=50.0)))
    down = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **with_settings(TINY, behavior_kwargs=dict(actor_entropy="auto_0.1", target_entropy=-50.0)))
    for model in (up, down):
        assert np.isclose(model.policy.behavior.entropy_coef, 0.1)
        model.learn(150)
    assert up.policy.behavior.entropy_coef > 0.1 > down.policy.behavior.entropy_coef
    assert TAD("MultiInputPolicy", ToySpeedEnv(), **with_settings(TINY, behavior_kwargs=dict(actor_entropy="auto"))).policy.behavior.target_entropy == -1.0  # -action_dim

    up.save(tmp_path / "auto")
    loaded = TAD.load(tmp_path / "auto", env=ToySpeedEnv())
    b_up, b_loaded = up.policy.behavior, loaded.policy.behavior
    th.testing.assert_close(b_loaded.log_entropy_coef, b_up.log_entropy_coef)
    assert b_loaded.entropy_optimizer.state_dict()["state"][0]["step"] == b_up.entropy_optimizer.state_dict()["state"][0]["step"]
    loaded.learn(40, reset_num_timesteps=False)
    assert b_loaded.log_entropy_coef.requires_grad and b_loaded.target_entropy == 50.0
    assert b_loaded.entropy_coef != b_up.entropy_coef  # the loaded coefficient is the one its optimiser moves


def test_fixed_entropy_weight_has_no_learned_coefficient():
    model = TAD("MultiInputPolicy", ToySpeedEnv(), **with_settings(TINY, behavior_kwargs=dict(actor_entropy=1e-3)))
    behavior = model.policy.behavior
    assert behavior.log_entropy_coef is None and behavior.entropy_coef == 1e-3 and "entropy_optimizer" not in behavior.optimizers()


@pytest.mark.parametrize("bad", ["autox", "auto_0", "auto_-1", -0.1, "high"])
def test_bad_actor_entropy(bad):
    with pytest.raises(ValueError, match="actor_entropy must be"):
        TAD("MultiInputPolicy", ToySpeedEnv(), **with_settings(TINY, behavior_kwargs=dict(actor_entropy=bad)))


def test_entropy_lr_sets_the_coefficient_rate():
    # A 10x larger coefficient lr moves the (far-from-target) coefficient about 10x further in the same updates.
    moved = {}
    for lr in (1e-4, 1e-3):
        model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **with_settings(TINY, behavior_kwargs=dict(actor_entropy="auto_0.1", target_entropy=50.0, entropy_lr=lr)))
        assert model.policy.behavior.entropy_optimizer.param_groups[0]["lr"] == lr
        model.learn(150)
        moved[lr] = model.policy.behavior.log_entropy_coef.item() - np.log(0.1)
    assert moved[1e-3] > 5 * moved[1e-4] > 0
    with pytest.raises(ValueError, match="entropy_lr must be"):
        TAD("MultiInputPolicy", ToySpeedEnv(), **with_settings(TINY, behavior_kwargs=dict(actor_entropy="auto", entropy_lr=0.0)))


def test_learn_warns_when_no_update_can_happen():
    model = Dreamer("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY)
    with pytest.warns(UserWarning, match="trains nothing.*learning_starts=60"):
        model.learn(56)
    assert model._n_updates == 0
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a run past learning_starts trains and does not warn
        model.learn(40, reset_num_timesteps=False)
    assert model._n_updates > 0


def test_misspelt_env_id_says_so_with_a_suggestion():
    import tad_envs  # noqa: F401  (registers the suite)

    with pytest.raises(ValueError, match="neither a policy.*nor a registered gymnasium env id.*did you mean 'TadCheetahSpeed-v0'"):
        TAD("TadCheetahSpeeed-v0")
    with pytest.raises(ValueError, match="did you mean 'MultiInputPolicy'"):
        TAD("MultiInputPolcy", ToySpeedEnv())


def test_unlisted_pinned_task_trains_without_task_term_and_is_refused_with_one():
    # gym.make(id, task={...}) with parameters that are not a listed task: info["task_id"] is -1.
    env = ToySpeedEnv(task={"goal": 0.3})
    assert env.fixed_task_id == -1 and env.reset(seed=0)[1]["task_id"] == -1
    for cls in (Dreamer, DreamerWithReward):
        model = cls("MultiInputPolicy", ToySpeedEnv(task={"goal": 0.3}), seed=0, **TINY)
        model.learn(100)
        assert model._n_updates > 0
        np.testing.assert_array_equal(model.replay_buffer.steps_per_task()[1:], 0)  # one unlabelled task, stored as 0
    for task_loss in ("ce", "sc", "param"):
        with pytest.raises(ValueError, match="needs labelled training tasks.*task_id'\\] is -1"):
            TAD("MultiInputPolicy", ToySpeedEnv(task={"goal": 0.3}), task_loss=task_loss, **TINY)
    # A listed task pinned by its parameters is labelled: the task term accepts it.
    TAD("MultiInputPolicy", ToySpeedEnv(task={"goal": 0.5}), task_loss="ce", **TINY)


def test_verbose_run_prints_the_torch_thread_count_once(capsys, monkeypatch):
    import sb3_tad.tad as tad_module

    monkeypatch.setattr(tad_module, "_THREADS_LOGGED", False)
    model = Dreamer("MultiInputPolicy", ToySpeedEnv(), seed=0, verbose=1, **{**TINY, "learning_starts": 0})
    model.learn(8)
    model.learn(8)
    out = capsys.readouterr().out
    assert out.count(f"torch uses {th.get_num_threads()} CPU thread(s)") == 1 and "torch.set_num_threads" in out
    monkeypatch.setattr(tad_module, "_THREADS_LOGGED", False)
    Dreamer("MultiInputPolicy", ToySpeedEnv(), seed=0, verbose=0, **{**TINY, "learning_starts": 0}).learn(8)
    assert "torch uses" not in capsys.readouterr().out  # verbose=0 stays quiet
