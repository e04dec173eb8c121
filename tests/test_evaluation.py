"""Zero-shot / few-shot evaluation per task and split, against hand-computed returns."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3 import SAC
from sb3_tad.experiments.evaluation import (
    SplitResult,
    default_n_envs,
    evaluate_splits,
    evaluate_task_distribution,
    format_results,
    main,
)
from tad_envs.core import Task, TaskDistribution, TaskDistributionEnv
from tad_envs.wrappers import REWARD_KEY

STEPS = 20  # episode length used here
TRAIN_SPEEDS = (0.2, 0.4, 0.6, 0.8, 1.0)
TEST_SPEEDS = (0.3, 0.5, 0.7, 0.9)


class PointSpeedEnv(TaskDistributionEnv):
    """The action is the next velocity, the observation is the velocity, the reward ``-|v - v*|``.

    The target speed ``v*`` shows only in the reward (also used by test_harness.py).
    """

    def __init__(self, split: str = "train", task=None, episode_steps: int = STEPS, render_mode=None) -> None:
        distribution = TaskDistribution(
            [Task(f"speed={v:g}", {"speed": v}) for v in TRAIN_SPEEDS],
            [Task(f"speed={v:g}", {"speed": v}) for v in TEST_SPEEDS],
            param_names=("speed",), param_low=(0.0,), param_high=(1.0,),
        )
        super().__init__(distribution, split=split, task=task, episode_steps=episode_steps, render_mode=render_mode)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._v = self._target = 0.0

    def _apply_task(self, task: Task) -> None:
        self._target = float(task.params["speed"])

    def _reset_world(self) -> np.ndarray:
        self._v = 0.0
        return self._observation()

    def _step_world(self, action: np.ndarray) -> tuple[float, bool]:
        self._v = float(np.clip(action[0], -1.0, 1.0))
        return -abs(self._v - self._target), False

    def _observation(self) -> np.ndarray:
        return np.array([self._v], dtype=np.float32)


class PixelPointSpeedEnv(PointSpeedEnv):
    """:class:`PointSpeedEnv` seen as a 64x64 RGB image: a bright column at ``x = (v + 1) / 2``."""

    def __init__(self, split: str = "train", task=None, episode_steps: int = STEPS, render_mode=None) -> None:
        super().__init__(split, task, episode_steps, render_mode)
        self.observation_space = spaces.Box(0, 255, shape=(64, 64, 3), dtype=np.uint8)

    def _observation(self) -> np.ndarray:
        img = np.zeros((64, 64, 3), dtype=np.uint8)
        col = int(round((self._v + 1.0) / 2.0 * 59))
        img[:, col : col + 5] = 255
        return img


toy = PointSpeedEnv  # a factory taking split=


def toy_train() -> PointSpeedEnv:
    return toy(split="train")


def toy_test() -> PointSpeedEnv:
    return toy(split="test")


def reward(action: float, speed: float) -> float:
    """The toy env's reward for holding ``action`` in the task of target ``speed`` (read off the env itself)."""
    env = toy(task={"speed": speed})
    env.reset(seed=0)
    return float(env.step(np.array([action], dtype=np.float32))[1])


class ScriptedModel:
    """A recurrent "model" with SB3's predict signature.

    The state counts steps since the last ``episode_start``; the action is ``first`` during the first
    episode of a trial and ``later`` after it, so returns reveal whether the state was carried over.
    """

    def __init__(self, first: float, later: float | None = None) -> None:
        self.first, self.later = first, first if later is None else later
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.seen_obs: list[np.ndarray] = []

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        n = obs.shape[0]
        count = np.zeros(n, dtype=np.int64) if state is None else state.copy()
        count[np.asarray(episode_start, dtype=bool)] = 0
        self.seen_obs.append(obs)
        action = np.where(count < STEPS, self.first, self.later).astype(np.float32).reshape(n, 1)
        return action, count + 1


class RewardReader:
    """A reward-informed scripted policy: act 0, then hold ``a = clip(1 + r_0)`` where ``r_0`` is the first reward."""

    observation_space = spaces.Dict(
        {"obs": spaces.Box(-1.0, 1.0, (1,), np.float32), REWARD_KEY: spaces.Box(-np.inf, np.inf, (1,), np.float32)}
    )

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        assert isinstance(obs, dict) and set(obs) == {"obs", REWARD_KEY}, "the evaluation must add the reward wrapper"
        n = obs[REWARD_KEY].shape[0]
        # state: (steps seen, held action); the first reward (seen at step 1) fixes the action for good
        steps, held = (np.zeros(n), np.zeros(n, np.float32)) if state is None else (state[0].copy(), state[1].copy())
        fresh = np.asarray(episode_start, dtype=bool)
        steps[fresh], held[fresh] = 0, 0.0
        held = np.where(steps == 1, np.clip(1.0 + obs[REWARD_KEY][:, 0], -1.0, 1.0), held).astype(np.float32)
        return held.reshape(n, 1), (steps + 1, held)


def test_every_task_is_pinned_and_scored_exactly():
    result = evaluate_task_distribution(ScriptedModel(0.05), toy_train, split="train", n_episodes=3)
    assert [t.task_id for t in result.tasks] == list(range(len(TRAIN_SPEEDS)))
    expected = [STEPS * reward(0.05, v) for v in TRAIN_SPEEDS]
    assert len(set(np.round(expected, 6))) == len(TRAIN_SPEEDS)  # tasks are told apart by their returns
    for task, v, ret in zip(result.tasks, TRAIN_SPEEDS, expected):
        assert task.params == {"speed": v}
        np.testing.assert_allclose(task.zero_shot, [ret] * 3, atol=1e-4)
        assert task.std == pytest.approx(0.0, abs=1e-6)
        assert task.lengths.tolist() == [[STEPS]] * 3
    assert result.mean == pytest.approx(np.mean(expected), abs=1e-4)
    assert result.std == pytest.approx(np.std(expected), abs=1e-4)  # pooled over all episodes


def test_few_shot_episodes_carry_the_state_and_zero_shot_starts_fresh():
    model = ScriptedModel(first=0.0, later=1.0)
    result = evaluate_task_distribution(model, toy_test, split="test", n_episodes=2, few_shot_episodes=2)
    for task, v in zip(result.tasks, TEST_SPEEDS):
        # every trial starts fresh (0.0 for its first episode) and keeps counting through episodes 2 and 3
        np.testing.assert_allclose(task.returns[:, 0], [STEPS * reward(0.0, v)] * 2, atol=1e-4)
        np.testing.assert_allclose(task.returns[:, 1:], [[STEPS * reward(1.0, v)] * 2] * 2, atol=1e-4)
        assert task.few_shot_means == pytest.approx([STEPS * reward(1.0, v)] * 2, abs=1e-4)
    assert result.few_shot_means[0] == pytest.approx(np.mean([STEPS * reward(1.0, v) for v in TEST_SPEEDS]), abs=1e-4)


def test_batches_of_envs_give_the_same_numbers_as_one_env():
    model = ScriptedModel(first=0.0, later=1.0)
    one = evaluate_task_distribution(model, toy_test, split="test", n_episodes=2, few_shot_episodes=1, n_envs=1)
    three = evaluate_task_distribution(model, toy_test, split="test", n_episodes=2, few_shot_episodes=1, n_envs=3)
    for a, b in zip(one.tasks, three.tasks):
        np.testing.assert_allclose(a.returns, b.returns, atol=1e-6)


def test_trials_are_spread_evenly_over_the_fewest_waves_of_envs():
    assert [default_n_envs(n) for n in (1, 10, 16, 17, 20, 30, 40)] == [1, 10, 16, 9, 10, 15, 14]
    # 5 train tasks x 4 trials: two waves of 10 envs (16 then 4 would plan 32 episodes for 20)
    model = ScriptedModel(0.05)
    result = evaluate_task_distribution(model, toy_train, split="train", n_episodes=4)
    assert [o.shape[0] for o in model.seen_obs] == [10] * (2 * STEPS)
    expected = [STEPS * reward(0.05, v) for v in TRAIN_SPEEDS]
    for task, ret in zip(result.tasks, expected):
        np.testing.assert_allclose(task.zero_shot, [ret] * 4, atol=1e-4)


def test_the_policy_sees_observations_only_and_the_reward_through_the_wrapper():
    model = ScriptedModel(0.3)
    evaluate_task_distribution(model, toy_train, split="train", n_episodes=1)
    assert all(isinstance(o, np.ndarray) and o.shape[1:] == (1,) for o in model.seen_obs)  # no info, no task
    result = evaluate_task_distribution(RewardReader(), toy_test, split="test", n_episodes=1)
    for task, v in zip(result.tasks, TEST_SPEEDS):
        held = float(np.clip(1.0 + reward(0.0, v), -1.0, 1.0))  # what the policy makes of the first reward
        assert task.mean == pytest.approx(reward(0.0, v) + (STEPS - 1) * reward(held, v), abs=1e-4)


def test_tasks_subset_and_bad_input_are_named():
    result = evaluate_task_distribution(ScriptedModel(0.5), toy_train, split="train", tasks=[3, 1])
    assert [t.task_id for t in result.tasks] == [3, 1]
    with pytest.raises(ValueError, match="unknown split 'val'"):
        evaluate_task_distribution(ScriptedModel(0.5), toy_train, split="val")
    with pytest.raises(ValueError, match="n_episodes must be an int >= 1"):
        evaluate_task_distribution(ScriptedModel(0.5), toy_train, split="train", n_episodes=0)
    with pytest.raises(ValueError, match="out of range"):
        evaluate_task_distribution(ScriptedModel(0.5), toy_train, split="train", tasks=[99])
    with pytest.raises(ValueError, match="made an env on split 'train', but split 'test'"):
        evaluate_task_distribution(ScriptedModel(0.5), toy_train, split="test")
    with pytest.raises(TypeError, match="no task_distribution"):
        evaluate_task_distribution(ScriptedModel(0.5), lambda: gym.make("Pendulum-v1"), split="train")
    with pytest.raises(TypeError, match="SB3 model"):
        evaluate_task_distribution(object(), toy_train, split="train")


def test_results_round_trip_and_table():
    results = evaluate_splits(ScriptedModel(0.0, 1.0), toy, n_episodes=2, few_shot_episodes=1)
    assert set(results) == {"train", "test"}
    for r in results.values():
        back = SplitResult.from_dict(json.loads(json.dumps(r.to_dict())))
        assert back.mean == pytest.approx(r.mean) and back.few_shot_means == pytest.approx(r.few_shot_means)
    table = format_results(list(results.values()))
    lines = table.splitlines()
    assert lines[0].startswith("| split | task | zero-shot") and "ep 2 (few-shot)" in lines[0]
    assert len(lines) == 2 + len(TRAIN_SPEEDS) + len(TEST_SPEEDS) + 2
    assert f"| test | 0: speed=0.3 | {STEPS * reward(0.0, 0.3):.1f} ± 0.0 | {STEPS * reward(1.0, 0.3):.1f} |" in table


def test_seeded_evaluation_of_an_sb3_model_reproduces():
    model = SAC("MlpPolicy", toy_train(), learning_starts=10, buffer_size=200, seed=0, policy_kwargs={"net_arch": [16]})
    model.learn(40)
    a = evaluate_task_distribution(model, toy_test, split="test", n_episodes=2, deterministic=False, seed=3)
    b = evaluate_task_distribution(model, toy_test, split="test", n_episodes=2, deterministic=False, seed=3)
    np.testing.assert_array_equal(a.tasks[0].returns, b.tasks[0].returns)


def test_command_prints_the_table_for_a_tiny_saved_model(tmp_path, capsys):
    import tad_envs  # noqa: F401

    env_id = "TadPendulumAngle-v0"
    model = SAC("MlpPolicy", gym.make(env_id, episode_steps=20), learning_starts=10, buffer_size=200, seed=0,
                policy_kwargs={"net_arch": [16]})
    model.learn(30)
    model.save(tmp_path / "sac.zip")
    out_json = tmp_path / "eval.json"
    main(["--algo", "sac", "--env", env_id, "--model", str(tmp_path / "sac.zip"), "--n-episodes", "2",
          "--few-shot", "1", "--env-kwargs", "episode_steps:20", "--json", str(out_json)])
    out = capsys.readouterr().out
    assert "| **train** | **all 4 tasks** |" in out and "| **test** | **all 2 tasks** |" in out
    data = json.loads(out_json.read_text())
    assert [len(data[s]["tasks"]) for s in ("train", "test")] == [4, 2]
    assert all(np.array(t["lengths"]).tolist() == [[10, 10]] * 2 for t in data["test"]["tasks"])  # 20 / repeat 2


def test_tad_is_evaluated_through_its_reward_observation():
    from sb3_tad.tad import TAD

    model = TAD("MultiInputPolicy", toy_train(), learning_starts=10, batch_size=2, seq_len=4,
                behavior_kwargs=dict(imagination_batch=4, imagination_horizon=2), buffer_size=200, seed=0,
                policy_kwargs={"deter_size": 8, "stoch_size": 4, "hidden_size": 8})
    result = evaluate_task_distribution(model, toy, split="test", n_episodes=1, few_shot_episodes=1)
    assert [t.returns.shape for t in result.tasks] == [(1, 2)] * len(TEST_SPEEDS)
    for t, v in zip(result.tasks, TEST_SPEEDS):
        worst = STEPS * min(reward(-1.0, v), reward(1.0, v))  # actions lie in [-1, 1]
        assert np.all(t.returns <= 0) and np.all(t.returns >= worst - 1e-4)


def test_results_print_as_the_table_and_one_trial_reads_n1():
    one = evaluate_task_distribution(ScriptedModel(0.0), toy, split="test", n_episodes=1)
    text = str(one)
    assert "array(" not in text and "SplitResult(" not in text
    assert text.splitlines()[0] == "PointSpeedEnv, test split (deterministic actions)"
    assert text.splitlines()[1:] == format_results([one]).splitlines()
    # One trial per task: no "± 0.0", which would read as a measured spread of zero.
    assert f"| test | 0: speed=0.3 | {STEPS * reward(0.0, 0.3):.1f} (n=1) |" in text
    assert all("±" not in line for line in text.splitlines() if line.startswith("| test |"))
    assert str(one.tasks[0]) == f"task 0 (speed=0.3): zero-shot return {STEPS * reward(0.0, 0.3):.1f} (n=1)"
    two = evaluate_task_distribution(ScriptedModel(0.0), toy, split="test", n_episodes=2)
    assert "(n=1)" not in str(two) and "± 0.0" in str(two)


def test_make_eval_env_is_the_one_call_route_to_evaluate_policy():
    import warnings

    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from sb3_tad.experiments.evaluation import make_eval_env
    from sb3_tad.tad import TAD

    model = TAD("MultiInputPolicy", toy_train(), learning_starts=10, batch_size=2, seq_len=4,
                behavior_kwargs=dict(imagination_batch=4, imagination_horizon=2), buffer_size=200, seed=0,
                policy_kwargs={"deter_size": 8, "stoch_size": 4, "hidden_size": 8})
    with pytest.raises(ValueError, match="RewardObservationWrapper.*make_eval_env"):
        evaluate_policy(model, Monitor(toy_test()), n_eval_episodes=1)  # the bare env lacks the previous reward
    env = make_eval_env(toy, "test", model, task_id=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Monitor-wrapped: evaluate_policy has nothing to warn about
        mean, _ = evaluate_policy(model, env, n_eval_episodes=2)
    assert env.get_attr("task_id") == [2] and env.get_attr("split") == ["test"]
    assert STEPS * min(reward(-1.0, 0.7), reward(1.0, 0.7)) - 1e-4 <= mean <= 0
    with pytest.raises(ValueError, match="out of range"):
        make_eval_env(toy, "test", model, task_id=9)


@pytest.mark.parametrize("split", ["train", "test"])
def test_an_env_made_with_task_evaluates_that_one_task(split):
    """``env_kwargs={"task": ...}`` runs one fixed task on every split: the table has that task alone (listed as
    index 0), and no pin is attempted (a pin would be ignored by the env and flagged as not honoured)."""
    model = SAC("MlpPolicy", "TadHalfCheetahFwdBack-v0", policy_kwargs=dict(net_arch=[8]), seed=0)
    result = evaluate_task_distribution(model, "TadHalfCheetahFwdBack-v0", split, n_episodes=1, env_kwargs={"task": {"direction": -1}})
    assert [(t.task_id, t.params) for t in result.tasks] == [(0, {"direction": -1})]
    with pytest.raises(ValueError, match="fixed task"):
        evaluate_task_distribution(model, "TadHalfCheetahFwdBack-v0", split, tasks=[1], env_kwargs={"task": {"direction": -1}})
