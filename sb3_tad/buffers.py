"""
Sequence replay for TAD: one ring of rows per env stream, a task index per row and
task-balanced sampling of contiguous sequences.

Layout (DreamerV3-style rows, so every observation is stored exactly once): row ``t`` of a
stream holds ``obs_t``, the action ``a_{t-1}`` that led to it, the reward ``r_{t-1}``
received on arriving at it, ``is_first`` (episode start: the model resets its carry),
``is_terminal`` (true termination, not a time-limit truncation), ``task_id`` and
``task_params`` of the episode the row belongs to.

The TAD paper keeps one buffer per training task and draws every batch evenly across
tasks; here a single ring keeps, per task, the set of rows that belong to it, updated
incrementally when rows are written or overwritten, so a balanced batch costs
``O(batch_size * seq_len)`` and never scans the buffer.
"""

import warnings
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.utils import get_device

from sb3_tad.sequence_sampling import _BOX_KEY, TaskBalancedSampling, TaskSequenceSamples
from tad_envs.wrappers import ACTION_KEY, REWARD_KEY

__all__ = ["PREV_ACTION_KEY", "TaskSequenceReplayBuffer", "TaskSequenceSamples"]

try:
    import psutil
except ImportError:  # pragma: no cover
    psutil = None

PREV_ACTION_KEY = ACTION_KEY  # the observation key of the previous action (tad_envs.wrappers names it)


class TaskSequenceReplayBuffer(TaskBalancedSampling, ReplayBuffer):
    """
    Sequence replay buffer with a task label per step and task-balanced sampling.

    It plugs into SB3's ``OffPolicyAlgorithm`` (``replay_buffer_class=TaskSequenceReplayBuffer``,
    ``replay_buffer_kwargs=dict(n_tasks=...)``): ``add`` has ``ReplayBuffer.add``'s signature and reads
    ``infos[i]["task_id"]``, ``infos[i]["task_vector"]`` and ``infos[i]["TimeLimit.truncated"]``.
    It subclasses ``ReplayBuffer`` only so that ``OffPolicyAlgorithm.load_replay_buffer`` accepts it;
    none of ``ReplayBuffer``'s arrays are allocated.

    Sampling is ``sample(batch_size, seq_len)``: sequence start tasks are spread as evenly as possible
    over the tasks that have a valid start, then a start is drawn uniformly among that task's rows.
    Sequences are contiguous in one env stream, may cross episode boundaries (``is_first`` marks them)
    and never cross the stream's write head. Randomness comes from ``np.random`` so SB3's
    ``set_random_seed`` makes sampling reproducible.

    :param buffer_size: Max number of rows over all envs (each env stream gets ``buffer_size // n_envs``);
        an episode of ``L`` steps takes ``L + 1`` rows
    :param observation_space: Observation space: a Box, or a Dict of Boxes (e.g. from the tad_envs reward
        wrapper with keys ``obs``, ``prev_reward``, ``prev_action``)
    :param action_space: Action space
    :param device: PyTorch device of the sampled tensors
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Must be False: rows already store every observation once, and SB3's
        trajectory truncation for that mode writes to ``ReplayBuffer.dones``, which this buffer does not have
    :param handle_timeout_termination: Must be True: truncations are always kept apart from terminations
    :param n_tasks: Number of training tasks; ``info["task_id"]`` must lie in ``[0, n_tasks)``
    :param task_param_dim: Length of ``info["task_vector"]`` (0: no task parameters are stored)
    :param reconstruct_prev_keys: For Dict spaces, do not store ``prev_reward``/``prev_action`` (they repeat
        the row's reward and action) and rebuild them on sampling; ``add`` checks that they agree. Set to
        False to store them like any other key (e.g. when a wrapper transforms them)
    """

    observation_space: spaces.Box | spaces.Dict

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        *,
        n_tasks: int,
        task_param_dim: int = 0,
        reconstruct_prev_keys: bool = True,
    ):
        if optimize_memory_usage:
            raise ValueError(
                "TaskSequenceReplayBuffer stores every observation once already (rows hold obs_t with the action "
                "and reward that led to it); pass optimize_memory_usage=False."
            )
        if not handle_timeout_termination:
            raise ValueError(
                "TaskSequenceReplayBuffer always keeps time-limit truncations apart from terminations; "
                "handle_timeout_termination=False is not supported."
            )
        if not isinstance(n_tasks, (int, np.integer)) or n_tasks < 1:
            raise ValueError(f"n_tasks must be a positive int, got {n_tasks!r}")
        if not isinstance(task_param_dim, (int, np.integer)) or task_param_dim < 0:
            raise ValueError(f"task_param_dim must be a non-negative int, got {task_param_dim!r}")
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        if isinstance(observation_space, spaces.Dict):
            for key, subspace in observation_space.spaces.items():
                if not isinstance(subspace, spaces.Box):
                    raise TypeError(
                        f"TaskSequenceReplayBuffer supports Dict observation spaces of Box subspaces; "
                        f"key {key!r} is {type(subspace).__name__}"
                    )
        elif not isinstance(observation_space, spaces.Box):
            raise TypeError(
                f"TaskSequenceReplayBuffer supports Box or Dict observation spaces, got {type(observation_space).__name__}"
            )

        # Deliberately skip ReplayBuffer.__init__: it allocates (obs, next_obs) arrays this layout does not use.
        self.buffer_size = buffer_size
        self.observation_space = observation_space
        self.action_space = action_space
        self.action_dim = get_action_dim(action_space)
        self.device = get_device(device)
        self.n_envs = n_envs
        self.optimize_memory_usage = False
        self.handle_timeout_termination = True
        self.n_tasks = int(n_tasks)
        self.task_param_dim = int(task_param_dim)

        # Rows per env stream, like ReplayBuffer's `buffer_size // n_envs`.
        self.capacity = max(buffer_size // n_envs, 1)
        n_rows = self.capacity * n_envs
        # Flat storage: env e's stream occupies rows [e * capacity, (e + 1) * capacity).
        index_dtype = np.int32 if n_rows < 2**31 else np.int64
        self._index_dtype = index_dtype

        # Which obs keys are stored, and which are rebuilt from the row's reward/action on sampling.
        self._is_dict = isinstance(observation_space, spaces.Dict)
        self._rebuilt_keys: list[str] = []
        if self._is_dict:
            obs_spaces = dict(observation_space.spaces)
            if reconstruct_prev_keys:
                if REWARD_KEY in obs_spaces and int(np.prod(obs_spaces[REWARD_KEY].shape)) == 1:
                    self._rebuilt_keys.append(REWARD_KEY)
                if PREV_ACTION_KEY in obs_spaces and int(np.prod(obs_spaces[PREV_ACTION_KEY].shape)) == self.action_dim:
                    self._rebuilt_keys.append(PREV_ACTION_KEY)
            stored_spaces = {k: s for k, s in obs_spaces.items() if k not in self._rebuilt_keys}
        else:
            stored_spaces = {_BOX_KEY: observation_space}
        self.observations: dict[str, np.ndarray] = {
            key: np.zeros((n_rows, *space.shape), dtype=space.dtype) for key, space in stored_spaces.items()
        }
        self.actions = np.zeros((n_rows, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros((n_rows,), dtype=np.float32)
        self.is_first = np.zeros((n_rows,), dtype=bool)
        self.is_terminal = np.zeros((n_rows,), dtype=bool)
        self.task_id = np.zeros((n_rows,), dtype=np.int16 if self.n_tasks <= np.iinfo(np.int16).max else np.int32)
        self.task_params = np.zeros((n_rows, self.task_param_dim), dtype=np.float32)

        # SB3 stores normalised actions in [-1, 1] for Box spaces; the policy sees env-space actions in
        # obs["prev_action"], so rebuilding it needs the inverse of `policy.scale_action`.
        self._action_low: np.ndarray | None = None
        self._action_high: np.ndarray | None = None
        bounded = isinstance(action_space, spaces.Box) and np.all(np.isfinite(action_space.low))
        if bounded and np.all(np.isfinite(action_space.high)):  # type: ignore[union-attr]
            self._action_low = action_space.low.astype(np.float32).reshape(-1)
            self._action_high = action_space.high.astype(np.float32).reshape(-1)

        self._check_memory(n_rows)
        self.reset()

    # ------------------------------------------------------------------ bookkeeping
    def reset(self) -> None:
        """Forget every stored row (arrays are kept and overwritten) and start every stream at an episode start."""
        # SB3's BaseBuffer attributes, kept meaningful: `pos` is env 0's write row, `full` that every ring wrapped.
        self.pos = 0
        self.full = False
        # Next row to write and number of valid rows, per env stream.
        self._stream_pos = np.zeros(self.n_envs, dtype=np.int64)
        self._stream_count = np.zeros(self.n_envs, dtype=np.int64)
        # True where the next `add` must first write the episode's is_first row from `obs`.
        self._at_episode_start = np.ones(self.n_envs, dtype=bool)
        # Per task: the flat rows holding it (first `_member_count[t]` entries of `_members[t]`), and for
        # each row its slot in that list, so removal on overwrite is an O(1) swap with the last entry.
        self._members: list[np.ndarray] = [np.zeros(0, dtype=self._index_dtype) for _ in range(self.n_tasks)]
        self._member_count = np.zeros(self.n_tasks, dtype=np.int64)
        self._slot = np.zeros(self.capacity * self.n_envs, dtype=self._index_dtype)

    def size(self) -> int:
        """:return: Number of rows currently stored, over all env streams."""
        return int(self._stream_count.sum())

    def steps_per_task(self) -> np.ndarray:
        """:return: ``(n_tasks,)`` int64 number of stored rows of each task."""
        return self._member_count.copy()

    @property
    def bytes_per_step(self) -> int:
        """Bytes of row data (observations, action, reward, flags, task labels) stored per row."""
        arrays = [*self.observations.values(), self.actions, self.rewards, self.is_first, self.is_terminal]
        arrays += [self.task_id, self.task_params]
        return int(sum(arr.itemsize * int(np.prod(arr.shape[1:])) for arr in arrays))

    @property
    def nbytes(self) -> int:
        """Total bytes of all stored arrays: row data plus the per-task index."""
        data = self.bytes_per_step * self.capacity * self.n_envs
        index = self._slot.nbytes + sum(members.nbytes for members in self._members) + self._member_count.nbytes
        return int(data + index)

    def _check_memory(self, n_rows: int) -> None:
        if psutil is None:  # pragma: no cover
            return
        # Rough: row data plus slot and member entries.
        needed = n_rows * (self.bytes_per_step + 2 * np.dtype(self._index_dtype).itemsize)
        available = psutil.virtual_memory().available
        if needed > available:
            warnings.warn(
                "This system does not have apparently enough memory to store the complete "
                f"replay buffer {needed / 1e9:.2f}GB > {available / 1e9:.2f}GB"
            )

    def _index_add(self, row: int, task: int) -> None:
        members = self._members[task]
        count = self._member_count[task]
        if count == len(members):
            grown = np.zeros(max(16, 2 * len(members)), dtype=self._index_dtype)
            grown[:count] = members[:count]
            self._members[task] = members = grown
        members[count] = row
        self._slot[row] = count
        self._member_count[task] = count + 1

    def _index_remove(self, row: int, task: int) -> None:
        members = self._members[task]
        last = self._member_count[task] - 1
        slot = self._slot[row]
        moved = members[last]
        members[slot] = moved
        self._slot[moved] = slot
        self._member_count[task] = last

    # ------------------------------------------------------------------ pickling
    #: per-row arrays besides ``observations`` (``_slot`` is the row's position in its task's index)
    _ROW_ARRAYS = ("actions", "rewards", "is_first", "is_terminal", "task_id", "task_params", "_slot")

    @staticmethod
    def _filled(capacity: int, stream_count: np.ndarray) -> np.ndarray:
        """Flat rows holding data: a stream fills its rows from 0 and wraps only once all are written."""
        return np.concatenate(
            [env * capacity + np.arange(int(count), dtype=np.int64) for env, count in enumerate(stream_count)]
        )

    def __getstate__(self) -> dict[str, Any]:
        """Pickle only the rows written so far (``save_replay_buffer`` of a young run stays small).

        Unpickling restores the full ``capacity``: the buffer samples, and keeps filling, exactly as the pickled one.
        """
        state = self.__dict__.copy()
        rows = self._filled(self.capacity, self._stream_count)
        state["observations"] = {key: arr[rows] for key, arr in self.observations.items()}
        for name in self._ROW_ARRAYS:
            state[name] = getattr(self, name)[rows]
        state["_members"] = [members[:count].copy() for members, count in zip(self._members, self._member_count)]
        state["_filled_rows_only"] = True
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        if state.pop("_filled_rows_only", False):
            n_rows = state["capacity"] * state["n_envs"]
            rows = self._filled(state["capacity"], state["_stream_count"])

            def full(arr: np.ndarray) -> np.ndarray:
                out = np.zeros((n_rows, *arr.shape[1:]), dtype=arr.dtype)
                out[rows] = arr
                return out

            state["observations"] = {key: full(arr) for key, arr in state["observations"].items()}
            for name in self._ROW_ARRAYS:
                state[name] = full(state[name])
        self.__dict__.update(state)

    # ------------------------------------------------------------------ writing
    def _write_row(
        self,
        env_idx: int,
        obs: dict[str, np.ndarray],
        action: np.ndarray | None,
        reward: float,
        is_first: bool,
        is_terminal: bool,
        task: int,
        task_params: np.ndarray,
    ) -> None:
        local = int(self._stream_pos[env_idx])
        row = env_idx * self.capacity + local
        if self._stream_count[env_idx] == self.capacity:
            # The ring wrapped: this row's old content leaves its task's index.
            self._index_remove(row, int(self.task_id[row]))
        else:
            self._stream_count[env_idx] += 1
            if self._stream_count[env_idx] == self.capacity:
                self.full = bool(np.all(self._stream_count == self.capacity))
        for key, arr in self.observations.items():
            arr[row] = obs[key]
        if action is None:
            self.actions[row] = 0.0
        else:
            self.actions[row] = action
        self.rewards[row] = reward
        self.is_first[row] = is_first
        self.is_terminal[row] = is_terminal
        self.task_id[row] = task
        self.task_params[row] = task_params
        self._index_add(row, task)
        self._stream_pos[env_idx] = (local + 1) % self.capacity

    def _task_labels(self, info: dict[str, Any], env_idx: int) -> tuple[int, np.ndarray]:
        if "task_id" in info:
            task = info["task_id"]
            if not isinstance(task, (int, np.integer)) or isinstance(task, bool):
                raise TypeError(f"info['task_id'] must be an int, got {task!r} (env {env_idx})")
            task = int(task)
            if not 0 <= task < self.n_tasks:
                raise ValueError(f"info['task_id']={task} (env {env_idx}) is outside [0, n_tasks={self.n_tasks})")
        elif self.n_tasks == 1:
            task = 0
        else:
            raise ValueError(
                f"TAD's task term needs info['task_id'] from a tad_envs task distribution, but env {env_idx}'s info "
                f"has no 'task_id' (n_tasks={self.n_tasks}); wrap the env in a tad_envs task distribution or set n_tasks=1."
            )
        if self.task_param_dim == 0:
            return task, np.zeros(0, dtype=np.float32)
        vector = info.get("task_vector")
        if vector is None:
            raise ValueError(
                f"task_param_dim={self.task_param_dim} but env {env_idx}'s info has no 'task_vector' "
                "(the tad_envs task parameter vector); set task_param_dim=0 to store none."
            )
        vector = np.asarray(vector, dtype=np.float32).reshape(-1)
        if vector.shape[0] != self.task_param_dim:
            raise ValueError(
                f"info['task_vector'] of env {env_idx} has {vector.shape[0]} entries, "
                f"expected task_param_dim={self.task_param_dim}"
            )
        return task, vector

    def _split_obs(self, obs: np.ndarray | dict[str, np.ndarray], name: str) -> dict[str, np.ndarray]:
        """Check the batch layout ``(n_envs, ...)`` and return a dict keyed like ``self.observations``."""
        if self._is_dict:
            if not isinstance(obs, dict):
                raise TypeError(f"{name} must be a dict for a Dict observation space, got {type(obs).__name__}")
            out = {}
            for key, space in self.observation_space.spaces.items():  # type: ignore[union-attr]
                if key not in obs:
                    raise ValueError(f"{name} lacks key {key!r} of the observation space")
                value = np.asarray(obs[key])
                out[key] = value.reshape((self.n_envs, *space.shape))
            return out
        value = np.asarray(obs)
        if value.shape != (self.n_envs, *self.observation_space.shape):
            raise ValueError(
                f"{name} has shape {value.shape}, expected (n_envs={self.n_envs}, *{self.observation_space.shape})"
            )
        return {_BOX_KEY: value}

    def _unscale_action(self, action: np.ndarray) -> np.ndarray:
        """Inverse of SB3's ``policy.scale_action``: buffer action in [-1, 1] -> env-space action."""
        if self._action_low is None:
            return action
        return self._action_low + 0.5 * (action + 1.0) * (self._action_high - self._action_low)

    def _check_prev_keys(self, env_idx: int, next_obs: dict[str, np.ndarray], action: np.ndarray, reward: float) -> None:
        # Rebuilding prev_* on sampling is only right if they equal the row's reward/action.
        if REWARD_KEY in self._rebuilt_keys:
            seen = float(np.asarray(next_obs[REWARD_KEY][env_idx]).reshape(-1)[0])
            if not np.isclose(seen, reward, rtol=1e-4, atol=1e-5):
                raise ValueError(
                    f"next_obs['{REWARD_KEY}']={seen} of env {env_idx} differs from the stored reward {reward}; "
                    "the buffer rebuilds it from the reward, so the reward wrapper must be the last reward change "
                    "(or pass reconstruct_prev_keys=False to store it as is)."
                )
        if PREV_ACTION_KEY in self._rebuilt_keys:
            seen_action = np.asarray(next_obs[PREV_ACTION_KEY][env_idx], dtype=np.float32).reshape(-1)
            expected = self._unscale_action(action)
            if not np.allclose(seen_action, expected, rtol=1e-4, atol=1e-5):
                raise ValueError(
                    f"next_obs['{PREV_ACTION_KEY}'] of env {env_idx} is {seen_action}, but the stored (SB3-normalised) "
                    f"action maps to {expected} in the action space; pass reconstruct_prev_keys=False to store it as is."
                )

    def add(
        self,
        obs: np.ndarray | dict[str, np.ndarray],
        next_obs: np.ndarray | dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """
        Store one vectorised step, as called by ``OffPolicyAlgorithm._store_transition``.

        :param obs: ``(n_envs, ...)`` observation the action was taken in (the reset observation at an episode start)
        :param next_obs: ``(n_envs, ...)`` observation reached (the terminal observation for done envs, as SB3 passes it)
        :param action: ``(n_envs, action_dim)`` action as SB3 stores it (normalised to [-1, 1] for Box spaces)
        :param reward: ``(n_envs,)`` reward of the step
        :param done: ``(n_envs,)`` episode ended (terminated or truncated)
        :param infos: per-env infos with ``task_id`` (required when ``n_tasks > 1``), ``task_vector`` (when
            ``task_param_dim > 0``) and ``TimeLimit.truncated``
        """
        obs_d = self._split_obs(obs, "obs")
        next_obs_d = self._split_obs(next_obs, "next_obs")
        action = np.asarray(action, dtype=np.float32).reshape((self.n_envs, self.action_dim))
        reward = np.asarray(reward, dtype=np.float32).reshape(self.n_envs)
        done = np.asarray(done).reshape(self.n_envs)
        if len(infos) != self.n_envs:
            raise ValueError(f"got {len(infos)} infos for n_envs={self.n_envs}")

        # Validate every env before writing any, so a bad step leaves the buffer untouched.
        labels = [self._task_labels(infos[env_idx], env_idx) for env_idx in range(self.n_envs)]
        if self._rebuilt_keys:
            for env_idx in range(self.n_envs):
                self._check_prev_keys(env_idx, next_obs_d, action[env_idx], float(reward[env_idx]))

        for env_idx in range(self.n_envs):
            info = infos[env_idx]
            task, params = labels[env_idx]
            if not self._at_episode_start[env_idx] and not self._continues_stream(env_idx, obs_d):
                # `obs` is not the last stored observation: the env was reset outside `add` (e.g. a new
                # `learn()` call); the cut-off episode ends as a truncation and a new one starts here.
                self._at_episode_start[env_idx] = True
            if self._at_episode_start[env_idx]:
                first = {key: obs_d[key][env_idx] for key in self.observations}
                self._write_row(env_idx, first, None, 0.0, True, False, task, params)
            truncated = bool(info.get("TimeLimit.truncated", False))
            terminal = bool(done[env_idx]) and not truncated
            row_obs = {key: next_obs_d[key][env_idx] for key in self.observations}
            self._write_row(env_idx, row_obs, action[env_idx], float(reward[env_idx]), False, terminal, task, params)
            self._at_episode_start[env_idx] = bool(done[env_idx])

        self.pos = int(self._stream_pos[0])

    def _continues_stream(self, env_idx: int, obs_d: dict[str, np.ndarray]) -> bool:
        if self._stream_count[env_idx] == 0:
            return False
        last = env_idx * self.capacity + (int(self._stream_pos[env_idx]) - 1) % self.capacity
        return all(bool((arr[last] == obs_d[key][env_idx]).all()) for key, arr in self.observations.items())

    def start_new_episodes(self, env_indices: np.ndarray | list[int] | None = None) -> None:
        """
        Mark streams as being at an episode start: the next ``add`` writes its ``obs`` as an ``is_first`` row.
        Call it after resetting envs outside SB3's collection loop (``add`` also detects it when ``obs`` is not
        the last stored observation).

        :param env_indices: envs to mark (all when None)
        """
        if env_indices is None:
            self._at_episode_start[:] = True
        else:
            self._at_episode_start[np.asarray(env_indices, dtype=np.int64)] = True
