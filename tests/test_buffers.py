import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl

from sb3_tad.buffers import TaskSequenceReplayBuffer, TaskSequenceSamples

OBS_DIM, ACT_DIM = 17, 6
STATE_SPACE = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
ACTION_SPACE = spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)


def wrapper_space(action_space=ACTION_SPACE):
    # What the tad_envs reward wrapper exposes: the env observation plus the previous reward and action.
    return spaces.Dict(
        {
            "obs": STATE_SPACE,
            "prev_reward": spaces.Box(-np.inf, np.inf, (1,), np.float32),
            "prev_action": action_space,
        }
    )


class FakeCollector:
    """Drives `add` the way OffPolicyAlgorithm._store_transition does, over a VecEnv-like loop.

    Every observation is a running counter (unique per row), episodes last `episode_len` steps and end
    by termination or truncation, and each env keeps its episode's task.
    """

    def __init__(self, buffer, n_envs, episode_len, tasks, rng, space="state", truncate=True, task_params=False):
        self.buffer, self.n_envs, self.episode_len, self.tasks, self.rng = buffer, n_envs, episode_len, tasks, rng
        self.space, self.truncate, self.task_params = space, truncate, task_params
        self.counter = 0
        self.t = np.zeros(n_envs, dtype=int)
        self.task = np.array([self._next_task(i) for i in range(n_envs)])
        self.obs = self._stack([self._make_obs(0.0, np.zeros(ACT_DIM)) for _ in range(n_envs)])

    def _next_task(self, env_idx):
        return int(self.rng.choice(self.tasks))

    def _make_obs(self, prev_reward, prev_action):
        self.counter += 1
        if self.space == "state":
            return np.full(OBS_DIM, self.counter, dtype=np.float32)
        if self.space == "pixels":
            return np.full((8, 8, 3), self.counter % 256, dtype=np.uint8)
        return {
            "obs": np.full(OBS_DIM, self.counter, dtype=np.float32),
            "prev_reward": np.array([prev_reward], dtype=np.float32),
            "prev_action": np.asarray(prev_action, dtype=np.float32),
        }

    def _stack(self, items):
        if isinstance(items[0], dict):
            return {k: np.stack([it[k] for it in items]) for k in items[0]}
        return np.stack(items)

    def step(self):
        action = self.rng.uniform(-1, 1, size=(self.n_envs, ACT_DIM)).astype(np.float32)
        reward = self.rng.normal(size=self.n_envs).astype(np.float32)
        self.t += 1
        done = self.t >= self.episode_len
        next_items, reset_items, infos = [], [], []
        for i in range(self.n_envs):
            info = {"task_id": int(self.task[i])}
            if self.task_params:
                info["task_vector"] = np.array([self.task[i], -self.task[i]], dtype=np.float32)
            nxt = self._make_obs(float(reward[i]), action[i])
            next_items.append(nxt)
            if done[i]:
                info["TimeLimit.truncated"] = self.truncate
                info["terminal_observation"] = nxt
                reset_items.append(self._make_obs(0.0, np.zeros(ACT_DIM)))
                self.t[i] = 0
                self.task[i] = self._next_task(i)
            else:
                reset_items.append(nxt)
            infos.append(info)
        # SB3 hands `add` the terminal observation as next_obs for done envs.
        self.buffer.add(self.obs, self._stack(next_items), action, reward, done, infos)
        self.obs = self._stack(reset_items)


def obs_counter(samples: TaskSequenceSamples) -> np.ndarray:
    obs = samples.observations["obs"] if isinstance(samples.observations, dict) else samples.observations
    return obs.reshape(*obs.shape[:2], -1)[..., 0].numpy().astype(np.int64)


@pytest.mark.parametrize("n_envs", [1, 3])
@pytest.mark.parametrize("space", ["state", "dict", "pixels"])
def test_add_sample_shapes(space, n_envs):
    obs_space = {
        "state": STATE_SPACE,
        "dict": wrapper_space(),
        "pixels": spaces.Box(0, 255, (8, 8, 3), np.uint8),
    }[space]
    buffer = TaskSequenceReplayBuffer(600, obs_space, ACTION_SPACE, device="cpu", n_envs=n_envs, n_tasks=4, task_param_dim=2)
    collector = FakeCollector(buffer, n_envs, 13, range(4), np.random.default_rng(0), space=space, task_params=True)
    for _ in range(60):
        collector.step()
    samples = buffer.sample(8, 10)
    B, T = 8, 10
    if space == "dict":
        assert set(samples.observations) == {"obs", "prev_reward", "prev_action"}
        assert samples.observations["obs"].shape == (B, T, OBS_DIM)
        assert samples.observations["prev_reward"].shape == (B, T, 1)
        assert samples.observations["prev_action"].shape == (B, T, ACT_DIM)
        # prev_* are not stored: they are the row's reward and action.
        assert set(buffer.observations) == {"obs"}
    elif space == "pixels":
        assert samples.observations.shape == (B, T, 8, 8, 3)
        assert samples.observations.dtype == th.uint8
        # The image is stored once per row, as uint8.
        assert [arr.dtype for arr in buffer.observations.values()] == [np.uint8]
        assert buffer.bytes_per_step == 8 * 8 * 3 + 4 * ACT_DIM + 4 + 1 + 1 + 2 + 4 * 2
    else:
        assert samples.observations.shape == (B, T, OBS_DIM)
        assert samples.observations.dtype == th.float32
    assert samples.actions.shape == (B, T, ACT_DIM) and samples.actions.dtype == th.float32
    assert samples.rewards.shape == (B, T) and samples.rewards.dtype == th.float32
    assert samples.is_first.shape == (B, T) and samples.is_terminal.shape == (B, T)
    assert samples.task_id.shape == (B, T) and samples.task_id.dtype == th.int64
    assert samples.task_params.shape == (B, T, 2)
    # Task labels follow each row's episode.
    assert th.equal(samples.task_params[..., 0].long(), samples.task_id)
    assert th.equal(samples.task_params[..., 1], -samples.task_params[..., 0])
    # Each episode of 13 steps takes 14 rows per env.
    assert buffer.size() == n_envs * (60 + 60 // 13 + 1)


def test_rows_reconstruct_hand_made_episodes():
    buffer = TaskSequenceReplayBuffer(50, wrapper_space(), ACTION_SPACE, device="cpu", n_tasks=3)

    def obs(x, prev_r=0.0, prev_a=0.0):
        return {
            "obs": np.full((1, OBS_DIM), x, np.float32),
            "prev_reward": np.array([[prev_r]], np.float32),
            "prev_action": np.full((1, ACT_DIM), prev_a, np.float32),
        }

    # Episode A (task 2): reset 10, three steps, terminates. Episode B (task 1): reset 20, two steps, truncated.
    # (next obs, action, reward, done, extra info, task)
    steps = [
        (11, 0.1, 1.0, False, {}, 2),
        (12, 0.2, 2.0, False, {}, 2),
        (13, 0.3, 3.0, True, {"TimeLimit.truncated": False}, 2),
        (21, -0.1, -1.0, False, {}, 1),
        (22, -0.2, -2.0, True, {"TimeLimit.truncated": True}, 1),
    ]
    resets = iter([10, 20])
    current = obs(next(resets))
    for o_next, a, r, done, extra, task in steps:
        next_obs = obs(o_next, r, a)
        buffer.add(current, next_obs, np.full((1, ACT_DIM), a), np.array([r]), np.array([done]), [{"task_id": task, **extra}])
        current = obs(next(resets)) if done and o_next == 13 else next_obs

    assert buffer.size() == 7
    samples = buffer.sample(1, 7)  # the only valid start: the whole stream
    np.testing.assert_array_equal(obs_counter(samples)[0], [10, 11, 12, 13, 20, 21, 22])
    np.testing.assert_allclose(samples.actions[0, :, 0].numpy(), [0, 0.1, 0.2, 0.3, 0, -0.1, -0.2], rtol=1e-6)
    np.testing.assert_allclose(samples.rewards[0].numpy(), [0, 1, 2, 3, 0, -1, -2])
    np.testing.assert_array_equal(samples.is_first[0].numpy(), [1, 0, 0, 0, 1, 0, 0])
    # Termination is terminal; the time-limit truncation is not.
    np.testing.assert_array_equal(samples.is_terminal[0].numpy(), [0, 0, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(samples.task_id[0].numpy(), [2, 2, 2, 2, 1, 1, 1])
    # The rebuilt prev_* keys are what the policy saw in each observation.
    np.testing.assert_allclose(samples.observations["prev_reward"][0, :, 0].numpy(), [0, 1, 2, 3, 0, -1, -2])
    prev_action = samples.observations["prev_action"][0, :, 0].numpy()
    np.testing.assert_allclose(prev_action, [0, 0.1, 0.2, 0.3, 0, -0.1, -0.2], rtol=1e-6)
    np.testing.assert_array_equal(buffer.steps_per_task(), [0, 3, 4])


def test_prev_action_rebuilt_in_env_units_and_checked():
    # SB3 stores actions scaled to [-1, 1]; the wrapper shows env-space actions to the policy.
    action_space = spaces.Box(-0.4, 0.4, (2,), np.float32)
    buffer = TaskSequenceReplayBuffer(20, wrapper_space(action_space), action_space, device="cpu", n_tasks=1)
    def obs(x, prev_r, prev_a):
        return {
            "obs": np.full((1, OBS_DIM), x, np.float32),
            "prev_reward": np.full((1, 1), prev_r, np.float32),
            "prev_action": np.array([prev_a], np.float32),
        }

    first, nxt = obs(0.0, 0.0, [0.0, 0.0]), obs(1.0, 0.5, [0.4, -0.2])
    buffer.add(first, nxt, np.array([[1.0, -0.5]]), np.array([0.5]), np.array([False]), [{}])
    samples = buffer.sample(1, 2)
    np.testing.assert_allclose(samples.actions[0, 1].numpy(), [1.0, -0.5])
    np.testing.assert_allclose(samples.observations["prev_action"][0].numpy(), [[0, 0], [0.4, -0.2]], atol=1e-6)

    wrong = dict(nxt, prev_reward=np.full((1, 1), 7.0, np.float32), obs=np.full((1, OBS_DIM), 2.0, np.float32))
    with pytest.raises(ValueError, match="prev_reward"):
        buffer.add(nxt, wrong, np.array([[1.0, -0.5]]), np.array([0.5]), np.array([False]), [{}])
    wrong = dict(nxt, obs=np.full((1, OBS_DIM), 2.0, np.float32))
    with pytest.raises(ValueError, match="prev_action"):
        buffer.add(nxt, wrong, np.array([[0.0, 0.0]]), np.array([0.5]), np.array([False]), [{}])

    # Opting out stores the keys verbatim instead.
    stored = TaskSequenceReplayBuffer(
        20, wrapper_space(action_space), action_space, device="cpu", n_tasks=1, reconstruct_prev_keys=False
    )
    assert set(stored.observations) == {"obs", "prev_reward", "prev_action"}
    stored.add(nxt, wrong, np.array([[0.0, 0.0]]), np.array([0.5]), np.array([False]), [{}])
    np.testing.assert_allclose(stored.sample(1, 2).observations["prev_action"][0, 1].numpy(), [0.4, -0.2])


@pytest.mark.parametrize("n_envs", [1, 3])
def test_sequences_never_cross_write_head_after_wrap(n_envs):
    capacity = 23
    buffer = TaskSequenceReplayBuffer(capacity * n_envs, STATE_SPACE, ACTION_SPACE, device="cpu", n_envs=n_envs, n_tasks=3)
    collector = FakeCollector(buffer, n_envs, 7, range(3), np.random.default_rng(1))
    np.random.seed(0)
    for step in range(120):
        collector.step()
        if step >= 10:
            samples = buffer.sample(6, 9)
            counters = obs_counter(samples)
            # Rows are written in counter order within a stream (each env's counters increase), so a sequence
            # that wrapped past the head would step back to an older (smaller) counter.
            assert np.all(np.diff(counters, axis=1) > 0), counters
    assert buffer.full and buffer.size() == capacity * n_envs
    # The per-task index agrees with the stored labels after many overwrites.
    np.testing.assert_array_equal(buffer.steps_per_task(), np.bincount(buffer.task_id, minlength=3))
    for task in range(3):
        members = buffer._members[task][: buffer._member_count[task]]
        assert len(set(members.tolist())) == len(members)
        assert np.all(buffer.task_id[members] == task)


def test_sequence_spans_whole_stream_only_from_oldest_row():
    # With the ring full, the only start of a capacity-long sequence is the oldest row.
    buffer = TaskSequenceReplayBuffer(10, STATE_SPACE, ACTION_SPACE, device="cpu", n_tasks=1)
    collector = FakeCollector(buffer, 1, 4, [0], np.random.default_rng(2))
    for _ in range(17):
        collector.step()
    counters = obs_counter(buffer.sample(5, 10))
    assert np.all(counters == counters[0]) and np.all(np.diff(counters[0]) > 0)
    with pytest.raises(ValueError, match="seq_len"):
        buffer.sample(1, 11)


def test_balanced_over_tasks_even_with_unequal_data():
    buffer = TaskSequenceReplayBuffer(4000, STATE_SPACE, ACTION_SPACE, device="cpu", n_envs=2, n_tasks=4)
    # Task 0 gets ~70% of the episodes.
    rng = np.random.default_rng(3)
    collector = FakeCollector(buffer, 2, 20, [0] * 14 + [1, 1, 2, 2, 3, 3], rng)
    for _ in range(1500):
        collector.step()
    counts = buffer.steps_per_task()
    assert counts[0] > 3 * counts[1:].max()
    np.random.seed(0)
    for _ in range(20):
        start_tasks = buffer.sample(16, 8).task_id[:, 0].numpy()
        np.testing.assert_array_equal(np.bincount(start_tasks, minlength=4), [4, 4, 4, 4])
    for _ in range(20):
        per_task = np.bincount(buffer.sample(18, 8).task_id[:, 0].numpy(), minlength=4)
        assert sorted(per_task.tolist()) == [4, 4, 5, 5]


def test_balance_only_over_tasks_present():
    buffer = TaskSequenceReplayBuffer(1000, STATE_SPACE, ACTION_SPACE, device="cpu", n_tasks=5)
    collector = FakeCollector(buffer, 1, 10, [1, 3], np.random.default_rng(4))
    for _ in range(200):
        collector.step()
    start_tasks = buffer.sample(16, 5).task_id[:, 0].numpy()
    np.testing.assert_array_equal(np.bincount(start_tasks, minlength=5), [0, 8, 0, 8, 0])


def test_task_with_few_valid_starts():
    # A task whose only rows sit near the write head: its valid starts are found exactly.
    buffer = TaskSequenceReplayBuffer(200, STATE_SPACE, ACTION_SPACE, device="cpu", n_tasks=2)
    collector = FakeCollector(buffer, 1, 30, [0], np.random.default_rng(5))
    for _ in range(60):
        collector.step()
    collector.task[0] = 1  # the running episode switches label (as a new episode would)
    collector.tasks = [1]
    for _ in range(30):
        collector.step()
    # Task 1 has one episode of 30 steps (31 rows, at the end of the stream): 2 starts of 30 rows are valid.
    assert buffer.steps_per_task()[1] == 31
    # (Every task-0 row is a valid start: its sequences may run on into task 1's episode.)
    np.testing.assert_array_equal(buffer.valid_starts_per_task(30), [buffer.steps_per_task()[0], 2])
    starts = buffer.sample(16, 30)
    task1 = starts.task_id[:, 0] == 1
    assert int(task1.sum()) == 8
    first_counters = obs_counter(starts)[task1.numpy(), 0]
    newest = obs_counter(buffer._get_samples(np.array([[buffer._stream_pos[0] - 1]])))[0, 0]
    assert np.all(first_counters <= newest - 29)


def test_hundred_tasks_draws_distinct_tasks():
    buffer = TaskSequenceReplayBuffer(20000, STATE_SPACE, ACTION_SPACE, device="cpu", n_envs=4, n_tasks=100)
    collector = FakeCollector(buffer, 4, 10, range(100), np.random.default_rng(6))
    for _ in range(2000):
        collector.step()
    assert np.count_nonzero(buffer.steps_per_task()) == 100
    np.random.seed(1)
    seen = set()
    for _ in range(10):
        start_tasks = buffer.sample(16, 5).task_id[:, 0].numpy()
        assert len(set(start_tasks.tolist())) == 16
        seen |= set(start_tasks.tolist())
    assert len(seen) > 60


def test_missing_task_id():
    buffer = TaskSequenceReplayBuffer(100, STATE_SPACE, ACTION_SPACE, device="cpu", n_tasks=4)
    o = np.zeros((1, OBS_DIM), np.float32)
    with pytest.raises(ValueError, match=r"info\['task_id'\]"):
        buffer.add(o, o + 1, np.zeros((1, ACT_DIM)), np.zeros(1), np.array([False]), [{}])
    with pytest.raises(ValueError, match="outside"):
        buffer.add(o, o + 1, np.zeros((1, ACT_DIM)), np.zeros(1), np.array([False]), [{"task_id": 4}])
    with pytest.raises(ValueError, match="task_vector"):
        with_params = TaskSequenceReplayBuffer(100, STATE_SPACE, ACTION_SPACE, device="cpu", n_tasks=4, task_param_dim=2)
        with_params.add(o, o + 1, np.zeros((1, ACT_DIM)), np.zeros(1), np.array([False]), [{"task_id": 1}])
    # With several envs, one bad info rejects the whole step: nothing is written.
    two = TaskSequenceReplayBuffer(100, STATE_SPACE, ACTION_SPACE, device="cpu", n_envs=2, n_tasks=4)
    o2 = np.zeros((2, OBS_DIM), np.float32)
    with pytest.raises(ValueError, match="env 1"):
        two.add(o2, o2 + 1, np.zeros((2, ACT_DIM)), np.zeros(2), np.array([False, False]), [{"task_id": 0}, {}])
    assert two.size() == 0
    # A single task needs no label.
    single = TaskSequenceReplayBuffer(100, STATE_SPACE, ACTION_SPACE, device="cpu", n_tasks=1)
    single.add(o, o + 1, np.zeros((1, ACT_DIM)), np.zeros(1), np.array([False]), [{}])
    np.testing.assert_array_equal(single.steps_per_task(), [2])


def test_bad_construction_and_sampling_errors():
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        TaskSequenceReplayBuffer(100, STATE_SPACE, ACTION_SPACE, optimize_memory_usage=True, n_tasks=2)
    with pytest.raises(ValueError, match="n_tasks"):
        TaskSequenceReplayBuffer(100, STATE_SPACE, ACTION_SPACE, n_tasks=0)
    with pytest.raises(TypeError, match="Discrete"):
        TaskSequenceReplayBuffer(100, spaces.Discrete(3), ACTION_SPACE, n_tasks=2)
    buffer = TaskSequenceReplayBuffer(100, STATE_SPACE, ACTION_SPACE, device="cpu", n_envs=2, n_tasks=2)
    with pytest.raises(ValueError, match="no env stream"):
        buffer.sample(4, 8)
    o = np.zeros((1, OBS_DIM), np.float32)
    with pytest.raises(ValueError, match="n_envs=2"):
        buffer.add(o, o, np.zeros((1, ACT_DIM)), np.zeros(1), np.array([False]), [{"task_id": 0}])


def test_env_reset_outside_add_starts_new_episode():
    buffer = TaskSequenceReplayBuffer(100, STATE_SPACE, ACTION_SPACE, device="cpu", n_tasks=1)
    o = lambda x: np.full((1, OBS_DIM), x, np.float32)  # noqa: E731
    a, r, nd = np.zeros((1, ACT_DIM)), np.ones(1), np.array([False])
    buffer.add(o(0), o(1), a, r, nd, [{}])
    buffer.add(o(1), o(2), a, r, nd, [{}])
    # e.g. a second learn() reset the env: obs is not the last stored observation.
    buffer.add(o(5), o(6), a, r, nd, [{}])
    samples = buffer.sample(1, 5)
    np.testing.assert_array_equal(obs_counter(samples)[0], [0, 1, 2, 5, 6])
    np.testing.assert_array_equal(samples.is_first[0].numpy(), [1, 0, 0, 1, 0])
    np.testing.assert_array_equal(samples.is_terminal[0].numpy(), [0, 0, 0, 0, 0])


def test_pickle_and_sb3_save_load(tmp_path):
    buffer = TaskSequenceReplayBuffer(300, wrapper_space(), ACTION_SPACE, device="cpu", n_envs=3, n_tasks=4, task_param_dim=2)
    collector = FakeCollector(buffer, 3, 9, range(4), np.random.default_rng(7), space="dict", task_params=True)
    for _ in range(150):  # wraps
        collector.step()

    def same_samples(a, b):
        np.random.seed(3)
        sa = a.sample(8, 6)
        np.random.seed(3)
        sb = b.sample(8, 6)
        for key in sa.observations:
            assert th.equal(sa.observations[key], sb.observations[key])
        for field in ("actions", "rewards", "is_first", "is_terminal", "task_id", "task_params"):
            assert th.equal(getattr(sa, field), getattr(sb, field))

    restored = pickle.loads(pickle.dumps(buffer))
    same_samples(buffer, restored)
    save_to_pkl(tmp_path / "buffer.pkl", buffer)
    loaded = load_from_pkl(tmp_path / "buffer.pkl")
    same_samples(buffer, loaded)
    # The restored buffer keeps collecting where the original left off.
    collector.buffer = loaded
    for _ in range(20):
        collector.step()
    assert np.all(np.diff(obs_counter(loaded.sample(8, 6)), axis=1) > 0)


def test_pickle_stores_only_filled_rows_and_restores_capacity(tmp_path):
    # A young run's buffer: 100k rows of capacity, 3 x ~60 written. The pickle holds the written rows only.
    buffer = TaskSequenceReplayBuffer(
        100_000, wrapper_space(), ACTION_SPACE, device="cpu", n_envs=3, n_tasks=4, task_param_dim=2
    )
    collector = FakeCollector(buffer, 3, 9, range(4), np.random.default_rng(5), space="dict", task_params=True)
    for _ in range(60):
        collector.step()
    save_to_pkl(tmp_path / "buffer.pkl", buffer)
    filled_bytes = buffer.size() * buffer.bytes_per_step
    assert (tmp_path / "buffer.pkl").stat().st_size < 4 * filled_bytes + 20_000  # not the 100k-row arrays
    loaded = load_from_pkl(tmp_path / "buffer.pkl")
    assert loaded.capacity == buffer.capacity and loaded.actions.shape == buffer.actions.shape
    assert loaded.size() == buffer.size()
    np.testing.assert_array_equal(loaded.steps_per_task(), buffer.steps_per_task())
    for seed in range(3):
        np.random.seed(seed)
        sa = buffer.sample(8, 6)
        np.random.seed(seed)
        sb = loaded.sample(8, 6)
        for key in sa.observations:
            assert th.equal(sa.observations[key], sb.observations[key])
        for name in ("actions", "rewards", "is_first", "is_terminal", "task_id", "task_params"):
            assert th.equal(getattr(sa, name), getattr(sb, name))
    # Both keep filling identically (same rows written, same index).
    twin = pickle.loads(pickle.dumps(collector))  # same counters, episode state and random stream
    twin.buffer = loaded
    for _ in range(30):
        collector.step()
        twin.step()
    for key in buffer.observations:
        np.testing.assert_array_equal(buffer.observations[key], loaded.observations[key])
    np.testing.assert_array_equal(buffer.steps_per_task(), loaded.steps_per_task())


class TaskPendulum(gym.Wrapper):
    """Pendulum with a task label in info, as a tad_envs distribution provides."""

    def __init__(self):
        super().__init__(gym.make("Pendulum-v1", max_episode_steps=25))
        self.task = 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.task = (self.task + 1) % 3
        return obs, {**info, "task_id": self.task}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "task_id": self.task}


def test_plugs_into_off_policy_algorithm(tmp_path):
    # SAC's own train() samples transitions; learning_starts keeps it out, so this checks collection and IO.
    model = SAC(
        "MlpPolicy",
        TaskPendulum(),
        buffer_size=500,
        learning_starts=10_000,
        replay_buffer_class=TaskSequenceReplayBuffer,
        replay_buffer_kwargs=dict(n_tasks=3),
        device="cpu",
        seed=0,
    )
    model.learn(100)
    buffer = model.replay_buffer
    assert isinstance(buffer, TaskSequenceReplayBuffer)
    # 4 episodes of 25 steps, each with its is_first row.
    assert buffer.size() == 104
    samples = buffer.sample(3, 26)
    assert samples.observations.shape == (3, 26, 3)
    assert th.all(samples.is_first.sum(dim=1) >= 1) and th.all(samples.is_terminal == 0)
    np.testing.assert_array_equal(buffer.steps_per_task(), [26, 52, 26])
    model.save_replay_buffer(tmp_path / "rb.pkl")
    model.replay_buffer = None
    model.load_replay_buffer(tmp_path / "rb.pkl")
    assert isinstance(model.replay_buffer, TaskSequenceReplayBuffer) and model.replay_buffer.size() == 104
    # A second learn() resets the env: the buffer starts a new episode rather than gluing them.
    model.learn(10, reset_num_timesteps=True)
    assert model.replay_buffer.size() == 115
    assert model.replay_buffer.is_first.sum() == 5


def test_nbytes_state_config():
    buffer = TaskSequenceReplayBuffer(1000, STATE_SPACE, ACTION_SPACE, device="cpu", n_tasks=4, task_param_dim=2)
    # obs float32 + action float32 + reward float32 + is_first, is_terminal bool + task_id int16 + params float32.
    expected_per_step = 4 * OBS_DIM + 4 * ACT_DIM + 4 + 1 + 1 + 2 + 4 * 2
    assert buffer.bytes_per_step == expected_per_step == 108
    collector = FakeCollector(buffer, 1, 50, range(4), np.random.default_rng(8), task_params=True)
    for _ in range(1200):
        collector.step()
    # Data plus the per-task index (a slot and a member entry per row, members grown by doubling).
    index_bytes = buffer.nbytes - expected_per_step * 1000
    assert 4 * 1000 <= index_bytes <= 4 * 1000 + 4 * 2 * 1000 + 4 * 16 * 4 + 8 * 4
    per_step = buffer.nbytes / 1000
    assert per_step * 1_000_000 < 0.5e9
