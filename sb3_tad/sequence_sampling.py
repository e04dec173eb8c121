"""Task-balanced sampling of contiguous sequences from :class:`sb3_tad.buffers.TaskSequenceReplayBuffer`.

A sequence may start at any row of a stream whose next ``seq_len - 1`` rows are written (the newest rows of each
stream cannot start one); the sequences are spread evenly over the tasks that have a valid start, each drawn from the
per-task row sets the buffer keeps up to date, so a batch never scans the buffer.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from tad_envs.wrappers import ACTION_KEY, REWARD_KEY

# Internal key under which a (non-Dict) Box observation is stored.
_BOX_KEY = "__obs__"

class TaskSequenceSamples(NamedTuple):
    """
    A batch of ``B`` contiguous sequences of ``T`` rows, as torch tensors on the buffer's device.

    :param observations: ``(B, T, *obs_shape)`` tensor (stored dtype, e.g. uint8 pixels) or, for Dict
        spaces, a dict with every key of the observation space (``prev_reward``/``prev_action``
        rebuilt from the row's reward/action, so it matches what the policy saw)
    :param actions: ``(B, T, action_dim)`` float32, the action that led to the row's observation
        (zeros on ``is_first`` rows)
    :param rewards: ``(B, T)`` float32, the reward received on arriving at the row's observation
        (zero on ``is_first`` rows)
    :param is_first: ``(B, T)`` float32 in {0, 1}, episode starts (reset the recurrent carry there)
    :param is_terminal: ``(B, T)`` float32 in {0, 1}, true terminations (not time-limit truncations)
    :param task_id: ``(B, T)`` int64 task index of each row
    :param task_params: ``(B, T, task_param_dim)`` float32 task parameter vector of each row
    """

    observations: th.Tensor | dict[str, th.Tensor]
    actions: th.Tensor
    rewards: th.Tensor
    is_first: th.Tensor
    is_terminal: th.Tensor
    task_id: th.Tensor
    task_params: th.Tensor


class TaskBalancedSampling:
    """The sampling half of :class:`sb3_tad.buffers.TaskSequenceReplayBuffer` (its storage and bookkeeping are
    there); the attributes read here (``capacity``, ``_stream_pos``, ``_members``, ...) are set by that class."""

    def _valid_start(self, rows: np.ndarray, seq_len: int) -> np.ndarray:
        """Rows from which ``seq_len`` stored rows follow without reaching the stream's write head."""
        env = rows // self.capacity
        local = rows % self.capacity
        count = self._stream_count[env]
        oldest = (self._stream_pos[env] - count) % self.capacity
        age = (local - oldest) % self.capacity
        return age <= count - seq_len

    def _tail_rows(self, seq_len: int) -> np.ndarray:
        """Flat rows among each stream's last ``seq_len - 1``: stored, but too close to the head to start a sequence."""
        tails = []
        for env in range(self.n_envs):
            n_tail = int(min(seq_len - 1, self._stream_count[env]))
            if n_tail == 0:
                continue
            back = np.arange(1, n_tail + 1)
            tails.append(env * self.capacity + (self._stream_pos[env] - back) % self.capacity)
        if not tails:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate(tails)

    def valid_starts_per_task(self, seq_len: int) -> np.ndarray:
        """:return: ``(n_tasks,)`` number of rows of each task from which a ``seq_len`` sequence can start."""
        tail_tasks = self.task_id[self._tail_rows(seq_len)]
        return self._member_count - np.bincount(tail_tasks, minlength=self.n_tasks)

    def _sample_task_starts(self, task: int, n: int, n_valid: int, seq_len: int) -> np.ndarray:
        members = self._members[task][: self._member_count[task]]
        if 2 * n_valid >= len(members):
            # At least half of the task's rows are valid starts: rejection sampling needs < 2 rounds on average.
            chosen = np.zeros(0, dtype=np.int64)
            while len(chosen) < n:
                candidates = members[np.random.randint(0, len(members), size=2 * (n - len(chosen)) + 2)]
                chosen = np.concatenate([chosen, candidates[self._valid_start(candidates, seq_len)]])
            return chosen[:n]
        # Fewer than half are valid, so the task has < 2 * n_envs * (seq_len - 1) rows: enumerate them.
        valid = members[self._valid_start(members, seq_len)]
        return valid[np.random.randint(0, len(valid), size=n)]

    def sample(  # type: ignore[override]
        self,
        batch_size: int,
        seq_len: int,
        env: VecNormalize | None = None,
    ) -> TaskSequenceSamples:
        """
        Sample ``batch_size`` contiguous sequences of ``seq_len`` rows, balanced over tasks.

        Start tasks are spread as evenly as possible over the tasks with a valid start (``batch_size // m``
        each for ``m`` such tasks, the remainder to distinct tasks drawn without replacement; with more tasks
        than sequences, ``batch_size`` distinct tasks), then each start is uniform among its task's valid rows.
        A sequence takes its task from its first row; it may run into the next episode (``is_first`` marks it).

        :param batch_size: Number of sequences ``B``
        :param seq_len: Rows per sequence ``T``
        :param env: VecNormalize to normalise observations and rewards with (as SB3 buffers do)
        :return: TaskSequenceSamples of ``(B, T, ...)`` tensors
        """
        if batch_size < 1 or seq_len < 1:
            raise ValueError(f"batch_size and seq_len must be >= 1, got {batch_size} and {seq_len}")
        if seq_len > self.capacity:
            raise ValueError(f"seq_len={seq_len} exceeds the rows per env stream ({self.capacity})")
        n_valid = self.valid_starts_per_task(seq_len)
        tasks = np.flatnonzero(n_valid > 0)
        if len(tasks) == 0:
            raise ValueError(
                f"no env stream holds {seq_len} rows yet ({self.size()} rows stored over {self.n_envs} envs); "
                "collect more steps (learning_starts) before sampling"
            )
        per_task = np.full(len(tasks), batch_size // len(tasks), dtype=np.int64)
        remainder = batch_size % len(tasks)
        if remainder:
            per_task[np.random.choice(len(tasks), size=remainder, replace=False)] += 1
        starts = np.concatenate(
            [
                self._sample_task_starts(int(task), int(n), int(n_valid[task]), seq_len)
                for task, n in zip(tasks, per_task)
                if n > 0
            ]
        )
        env_of = starts // self.capacity
        local = starts % self.capacity
        rows = env_of[:, None] * self.capacity + (local[:, None] + np.arange(seq_len)[None, :]) % self.capacity
        return self._get_samples(rows, env=env)

    def _get_samples(self, rows: np.ndarray, env: VecNormalize | None = None) -> TaskSequenceSamples:  # type: ignore[override]
        """Gather ``(B, T)`` flat row indices into tensors."""
        actions = self.actions[rows]
        rewards = self.rewards[rows]
        if self._is_dict:
            obs: np.ndarray | dict[str, np.ndarray] = {}
            for key, space in self.observation_space.spaces.items():  # type: ignore[union-attr]
                if key == REWARD_KEY and key in self._rebuilt_keys:
                    value = rewards.reshape((*rows.shape, *space.shape))
                elif key == ACTION_KEY and key in self._rebuilt_keys:
                    value = self._unscale_action(actions).reshape((*rows.shape, *space.shape))
                else:
                    value = self.observations[key][rows]
                obs[key] = value.astype(space.dtype, copy=False)
        else:
            obs = self.observations[_BOX_KEY][rows]
        obs = self._normalize_obs(obs, env)
        rewards = self._normalize_reward(rewards, env)
        if isinstance(obs, dict):
            obs_t: th.Tensor | dict[str, th.Tensor] = {
                key: th.as_tensor(value, device=self.device) for key, value in obs.items()
            }
        else:
            obs_t = th.as_tensor(obs, device=self.device)
        return TaskSequenceSamples(
            observations=obs_t,
            actions=th.as_tensor(actions, device=self.device),
            rewards=th.as_tensor(rewards, device=self.device),
            is_first=th.as_tensor(self.is_first[rows].astype(np.float32), device=self.device),
            is_terminal=th.as_tensor(self.is_terminal[rows].astype(np.float32), device=self.device),
            task_id=th.as_tensor(self.task_id[rows].astype(np.int64), device=self.device),
            task_params=th.as_tensor(self.task_params[rows], device=self.device),
        )
