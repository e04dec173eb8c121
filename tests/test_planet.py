"""PlaNet: the CEM planner on models whose reward is known, seeds, save / load, errors, learning and the zoo path."""

from __future__ import annotations

import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.noise import NormalActionNoise
from tests.toy_envs import TOY_ENV_ID, ToySpeedEnv, register_toy_envs

from sb3_tad import TAD, PlaNet
from sb3_tad.planet import PLANET_NOISE_STD, PlannerSettings, cem_plan, planner_settings
from sb3_tad.world_model import WorldModel
from tad_envs.wrappers import RewardObservationWrapper

SMALL_PLANNER = dict(horizon=4, iterations=3, candidates=64, top_k=8)


@pytest.fixture
def tiny(tiny_tad_kwargs):
    return {**tiny_tad_kwargs, "planner_kwargs": SMALL_PLANNER}


class KnownRewardModel:
    """A stand-in world model whose imagined reward is known: ``-|a_k - target|^2`` per step, the target of each start
    state in its ``deter[:, 0]`` (the same for every action dimension), plus ``bonus * a_0[0]`` on the first step."""

    def __init__(self, bonus: float = 0.0) -> None:
        self.rssm = SimpleNamespace(stoch_size=2)
        self.bonus = bonus
        self.calls = 0

    def imagine(self, deter, stoch, start_reward, actor, horizon, noise=None):
        self.calls += 1
        assert noise is not None and noise.shape == (horizon, deter.shape[0], 2)  # the planner's own draws
        target = deter[:, :1]
        feat = th.cat([deter, stoch], -1)
        rewards = [start_reward]
        for k in range(horizon):
            action, _ = actor(feat)
            reward = -((action - target) ** 2).sum(-1)
            if k == 0:
                reward = reward + self.bonus * action[:, 0]
            rewards.append(reward)
        return SimpleNamespace(rewards=th.stack(rewards))


def _plan(model, targets, settings=PlannerSettings(horizon=3, iterations=6, candidates=300, top_k=30), action_dim=2, seed=0):
    deter = th.tensor(targets, dtype=th.float32).reshape(-1, 1).repeat(1, 3)
    stoch = th.zeros(deter.shape[0], 2)
    gen = th.Generator().manual_seed(seed)
    return cem_plan(model, deter, stoch, th.zeros(deter.shape[0]), action_dim, settings, gen)


# ----------------------------------------------------------------------------- the planner
def test_cem_finds_the_best_action_of_a_known_reward_per_start_state():
    model = KnownRewardModel()
    plan = _plan(model, [0.6, -0.3])
    # two start states planned in one batch: each gets its own optimum, in every action dimension
    np.testing.assert_allclose(plan.numpy(), [[0.6, 0.6], [-0.3, -0.3]], atol=0.05)
    assert model.calls == 6  # one batched rollout per iteration


def test_cem_prefers_the_better_first_action():
    # the first step pays 4 * a_0[0] on top of the target term: the optimum of a_0[0] moves from 0 to +1 (clipped),
    # the other dimension stays at the target; a worse plan is what a broken elite selection returns
    plan = _plan(KnownRewardModel(bonus=4.0), [0.0])
    assert plan[0, 0] > 0.9 and abs(float(plan[0, 1])) < 0.1
    plan = _plan(KnownRewardModel(bonus=-4.0), [0.0])
    assert plan[0, 0] < -0.9


def test_cem_plans_each_start_state_as_if_alone():
    together = _plan(KnownRewardModel(), [0.6, -0.3, 0.1])
    for i, target in enumerate([0.6, -0.3, 0.1]):
        assert th.equal(together[i : i + 1], _plan(KnownRewardModel(), [target]))


def test_cem_is_reproducible_from_its_generator():
    a, b, c = (_plan(KnownRewardModel(), [0.2], seed=s) for s in (1, 1, 2))
    assert th.equal(a, b) and not th.equal(a, c)


def test_planner_feeds_the_imagined_reward_back_on_the_gru_route():
    from gymnasium import spaces

    space = spaces.Dict({"obs": spaces.Box(-1, 1, (3,)), "prev_reward": spaces.Box(-np.inf, np.inf, (1,))})
    th.manual_seed(0)
    wm = WorldModel(space, 2, deter_size=8, stoch_size=4, hidden_size=8, reward_input="gru")
    seen_inputs, predicted = [], []
    img_step, predict_reward = wm.rssm.img_step, wm.predict_reward

    def spy_img_step(deter, stoch, action, reward, noise):
        seen_inputs.append(reward.squeeze(-1).clone())
        return img_step(deter, stoch, action, reward, noise)

    def spy_predict_reward(feat):
        out = predict_reward(feat)
        predicted.append(out.clone())
        return out

    wm.rssm.img_step, wm.predict_reward = spy_img_step, spy_predict_reward
    start_reward = th.tensor([0.5, -2.0])
    settings = PlannerSettings(horizon=3, iterations=1, candidates=5, top_k=2)
    cem_plan(wm, th.randn(2, 8), th.randn(2, 4), start_reward, 2, settings, th.Generator().manual_seed(0))
    assert len(seen_inputs) == 3 and len(predicted) == 3
    th.testing.assert_close(seen_inputs[0], start_reward.repeat_interleave(5))  # the row's own reward first
    for k in (1, 2):  # then the head's prediction at the state the previous step reached
        th.testing.assert_close(seen_inputs[k], predicted[k - 1])


# ----------------------------------------------------------------------------- the algorithm
def test_planet_learns_a_fixed_task_and_evaluates(tiny):
    # goal +1: the reward d * v pays for running forward; a planner in a learned model finds it within 300 steps
    env = ToySpeedEnv(task={"goal": 1.0})
    model = PlaNet("MultiInputPolicy", env, seed=0, **tiny)
    model.learn(300)
    assert model._n_updates > 0
    eval_env = RewardObservationWrapper(ToySpeedEnv(task={"goal": 1.0}))
    mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=2, warn=False)
    assert mean > 10.0  # of at most 20 (a = +1 on every step); a random or a backward policy gets <= 0


def test_planet_has_no_behaviour_learner_and_checkpoints_only_the_world_model(tiny, tmp_path):
    model = PlaNet("MultiInputPolicy", ToySpeedEnv(), seed=0, **tiny)
    rssm = model.policy.world_model.rssm
    assert model.task_loss is None and rssm.img_in_reward is None and rssm.post_in_reward is None  # Dreamer's: no reward input
    assert all(k.startswith("world_model.") for k in model.policy.state_dict())
    with pytest.raises(AttributeError, match="no actor"):
        model.policy.actor
    assert isinstance(model.action_noise, NormalActionNoise)
    np.testing.assert_allclose(model.action_noise._sigma, [PLANET_NOISE_STD])
    assert PlaNet("MultiInputPolicy", ToySpeedEnv(), action_noise=None, **tiny).action_noise is None
    model.learn(100)
    model.save(tmp_path / "planet")
    with zipfile.ZipFile(tmp_path / "planet.zip") as archive:
        names = archive.namelist()
    assert sorted(n for n in names if n.endswith(".pth")) == ["policy.pth", "policy.wm_optimizer.pth", "pytorch_variables.pth"]


def _observations(n: int = 6):
    env = RewardObservationWrapper(ToySpeedEnv())
    obs, _ = env.reset(seed=1, options={"task_id": 2})
    out = []
    rng = np.random.default_rng(0)
    for _ in range(n):
        out.append(obs)
        obs, *_ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
    return out


def _rollout(model, observations, deterministic):
    state, start, actions = None, np.ones(1, dtype=bool), []
    for obs in observations:
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=deterministic)
        start = np.zeros(1, dtype=bool)
        actions.append(action)
    return np.array(actions), state


def test_seeded_planning_is_reproducible(tiny):
    obs = _observations()
    runs = []
    for seed in (0, 0, 1):
        model = PlaNet("MultiInputPolicy", ToySpeedEnv(), seed=seed, **tiny)
        model.learn(120)  # collection plans too (from step 60): the same seed collects the same data
        runs.append((model.replay_buffer.actions[:120].copy(), _rollout(model, obs, False)[0], _rollout(model, obs, True)[0]))
    for a, b in zip(runs[0], runs[1]):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(runs[0][1], runs[2][1])
    # a deterministic plan is a function of the observations and the state: the same again
    model = PlaNet("MultiInputPolicy", ToySpeedEnv(), seed=0, **tiny)
    first, state = _rollout(model, obs, True)
    again, state_again = _rollout(model, obs, True)
    np.testing.assert_array_equal(first, again)
    assert all(np.array_equal(x, y) for x, y in zip(state, state_again))
    assert np.all(np.abs(first) <= 1.0) and state.prev_action.shape == (1, 1)


def test_deterministic_plans_do_not_depend_on_the_envs_beside_them(tiny):
    from sb3_tad.experiments.evaluation import evaluate_task_distribution

    # reward-informed: each task's rewards lead its env to other states, so the rows of a batch plan differently
    model = PlaNet("MultiInputPolicy", ToySpeedEnv(), seed=0, reward_input="gru", **tiny)
    model.learn(100)
    alone, together = (
        evaluate_task_distribution(model, ToySpeedEnv, split="train", n_episodes=2, n_envs=n) for n in (1, None)
    )
    for a, b in zip(alone.tasks, together.tasks):
        np.testing.assert_allclose(a.returns, b.returns, atol=1e-4)


def test_save_load_reproduces_plans(tiny, tmp_path):
    model = PlaNet("MultiInputPolicy", ToySpeedEnv(), seed=3, reward_input="gru", **tiny)
    model.learn(100)
    obs = _observations()
    model.save(tmp_path / "m.zip")
    loaded = PlaNet.load(tmp_path / "m.zip", env=ToySpeedEnv())
    assert loaded.policy.planner == model.policy.planner == planner_settings(SMALL_PLANNER)
    assert loaded.policy.world_model.rssm.reward_input == "gru" and loaded.policy.planner_seed == 3
    np.testing.assert_array_equal(_rollout(loaded, obs, True)[0], _rollout(model, obs, True)[0])
    model.policy.seed_planner(7)
    loaded.policy.seed_planner(7)
    np.testing.assert_array_equal(_rollout(loaded, obs, False)[0], _rollout(model, obs, False)[0])
    # the planner's sizes can change at load time (a cheaper evaluation planner, say)
    cheap = PlaNet.load(tmp_path / "m.zip", planner_kwargs=dict(candidates=16, top_k=4))
    assert cheap.policy.planner == PlannerSettings(candidates=16, top_k=4)
    loaded.learn(20, reset_num_timesteps=False)  # and training goes on


def test_errors(tiny, tmp_path):
    with pytest.raises(TypeError, match="continuous \\(Box\\) action.*cross-entropy"):
        PlaNet("MultiInputPolicy", "CartPole-v1")
    with pytest.raises(ValueError, match="unknown planner_kwargs \\['samples'\\]"):
        PlaNet("MultiInputPolicy", ToySpeedEnv(), planner_kwargs=dict(samples=10))
    with pytest.raises(ValueError, match="'iterations'\\] must be a positive int"):
        PlaNet("MultiInputPolicy", ToySpeedEnv(), planner_kwargs=dict(iterations=0))
    with pytest.raises(ValueError, match="top_k \\(200\\) must not exceed candidates \\(100\\)"):
        PlaNet("MultiInputPolicy", ToySpeedEnv(), planner_kwargs=dict(candidates=100, top_k=200))
    with pytest.raises(ValueError, match="not inside policy_kwargs"):
        PlaNet("MultiInputPolicy", ToySpeedEnv(), policy_kwargs=dict(planner_kwargs={}))
    with pytest.raises(ValueError, match="reward_input"):
        PlaNet("MultiInputPolicy", ToySpeedEnv(), reward_input="decoder")
    model = PlaNet("MultiInputPolicy", ToySpeedEnv(), **tiny)
    obs, _ = RewardObservationWrapper(ToySpeedEnv()).reset(seed=0)
    with pytest.raises(ValueError, match="prev_reward"):
        model.predict({"obs": obs["obs"]})
    tad = TAD("MultiInputPolicy", ToySpeedEnv(), **{k: v for k, v in tiny.items() if k != "planner_kwargs"})
    tad.save(tmp_path / "tad.zip")
    with pytest.raises(ValueError, match="another algorithm, not of PlaNet"):
        PlaNet.load(tmp_path / "tad.zip")


# ----------------------------------------------------------------------------- zoo and harness
def test_planet_trains_through_the_zoo_on_a_toy_env(tmp_path):
    from sb3_tad.experiments import zoo

    register_toy_envs()
    conf = {TOY_ENV_ID: {
        "policy": "MultiInputPolicy", "n_timesteps": 300, "learning_starts": 60, "buffer_size": 2000, "batch_size": 4,
        "seq_len": 8, "train_freq": 8, "policy_kwargs": "dict(deter_size=16, stoch_size=4, hidden_size=16)",
        "planner_kwargs": SMALL_PLANNER,
        "env_wrapper": [{"tad_envs.wrappers.RewardObservationWrapper": {"include_action": False}}],
    }}  # fmt: skip
    conf_file = tmp_path / "planet.yml"
    conf_file.write_text(yaml.safe_dump(conf))
    zoo.train(["--algo", "planet", "--env", TOY_ENV_ID, "--seed", "0", "-f", str(tmp_path), "--conf-file", str(conf_file),
               "--eval-freq", "150", "--eval-episodes", "1", "--verbose", "0"])
    run = sorted((tmp_path / "planet").glob(f"{TOY_ENV_ID}_*"))[-1]
    assert (run / "evaluations.npz").is_file()
    model = PlaNet.load(run / f"{TOY_ENV_ID}.zip")
    assert model.num_timesteps >= 300 and model._n_updates > 0 and model.policy.planner == planner_settings(SMALL_PLANNER)


def test_planet_job_through_the_harness(tmp_path):
    from sb3_tad.experiments import jobs

    hyper = {"learning_starts": 20, "buffer_size": 500, "batch_size": 2, "seq_len": 4, "train_freq": 10,
             "policy_kwargs": "dict(deter_size=16, stoch_size=4, hidden_size=16)",
             "planner_kwargs": dict(horizon=3, iterations=2, candidates=16, top_k=4)}  # fmt: skip
    job = jobs.Job("planet", 0, "TadPendulumAngle-v0", 40, str(tmp_path), eval_freq=20, eval_episodes=1, final_episodes=1,
                   hyperparams=hyper, env_kwargs={"episode_steps": 20})  # fmt: skip
    result = jobs.run_job(job)
    assert "error" not in result and result["timesteps"] >= 40
    assert len(result["final"]["train"]["tasks"]) == 4 and len(result["final"]["test"]["tasks"]) == 2
    assert Path(result["model_path"]).is_file()


def test_predict_cost_benchmark_writes_its_rows(tmp_path):
    import json

    from benchmarks import planet_predict

    out = tmp_path / "planet_predict.json"
    planet_predict.main(["--env", "TadHalfCheetahFwdBack-v0", "--presets", "zoo", "--steps", "2", "--warmup", "0",
                         "--updates", "1", "--out", str(out)])  # fmt: skip
    result = json.loads(out.read_text())
    assert result["machine"]["cpu"] and result["machine"]["cpu_capability"]  # which machine measured it
    (row,) = result["rows"]
    assert row["planner"] == {"horizon": 12, "iterations": 5, "candidates": 300, "top_k": 30}
    assert row["predict_s"] > 0 and row["update_s"] > 0 and row["zoo_run_hours_estimate"] > 0
