"""Test-only task distributions whose task is visible only through the reward.

``ToySpeedEnv`` (a "forward/backward" task in one dimension): the action sets the point's velocity
(``v' = a``), the observation is the velocity alone and the reward is ``d * v'`` for the task's signed
goal direction ``d``. Nothing in the observation tells the tasks apart, so a policy that ignores the reward
can at best expect ``E[d] v = 0``, while a reward-informed one reads the sign of ``d`` off the first reward
and runs that way. Test goals have magnitudes unseen in training (zero-shot generalisation).

``ToyPixelSpeedEnv``: the same task with a 64x64 RGB image (a bright column whose position is the
velocity) as the observation, for the pixel path of the API tests.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from tad_envs.core import Task, TaskDistribution, TaskDistributionEnv

TRAIN_GOALS = (-1.0, -0.5, 0.5, 1.0)
TEST_GOALS = (-0.75, -0.25, 0.25, 0.75)


def goal_distribution(train: tuple[float, ...] = TRAIN_GOALS, test: tuple[float, ...] = TEST_GOALS) -> TaskDistribution:
    return TaskDistribution(
        [Task(f"goal={d:g}", {"goal": d}) for d in train],
        [Task(f"goal={d:g}", {"goal": d}) for d in test],
        param_names=("goal",),
        param_low=(-1.0,),
        param_high=(1.0,),
        description="signed goal direction of a velocity-controlled point, visible only through the reward",
    )


class ToySpeedEnv(TaskDistributionEnv):
    """Velocity-controlled point; reward ``d * v``; observation ``[v]``.

    :param split: ``"train"`` or ``"test"``
    :param episode_steps: steps per episode
    """

    def __init__(self, split: str = "train", episode_steps: int = 20, **kwargs) -> None:
        super().__init__(goal_distribution(), split=split, episode_steps=episode_steps, **kwargs)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._v = 0.0
        self._goal = 0.0

    def _apply_task(self, task: Task) -> None:
        self._goal = float(task.params["goal"])

    def _reset_world(self) -> np.ndarray:
        self._v = 0.0
        return self._observation()

    def _step_world(self, action: np.ndarray) -> tuple[float, bool]:
        self._v = float(np.clip(action[0], -1.0, 1.0))
        return self._goal * self._v, False

    def _observation(self) -> np.ndarray:
        return np.array([self._v], dtype=np.float32)


class ToyPixelSpeedEnv(ToySpeedEnv):
    """:class:`ToySpeedEnv` seen through a 64x64 RGB image: a bright column at ``x = (v + 1) / 2``."""

    def __init__(self, split: str = "train", episode_steps: int = 20, **kwargs) -> None:
        super().__init__(split=split, episode_steps=episode_steps, **kwargs)
        self.observation_space = spaces.Box(0, 255, shape=(64, 64, 3), dtype=np.uint8)

    def _observation(self) -> np.ndarray:
        img = np.zeros((64, 64, 3), dtype=np.uint8)
        col = int(round((self._v + 1.0) / 2.0 * 59))
        img[:, col : col + 5, :] = 255
        return img


class ToyDictSpeedEnv(ToyPixelSpeedEnv):
    """:class:`ToySpeedEnv` with a Dict observation: the image under ``"pixels"`` and ``[v]`` under ``"state"``."""

    def __init__(self, split: str = "train", episode_steps: int = 20, **kwargs) -> None:
        super().__init__(split=split, episode_steps=episode_steps, **kwargs)
        self.observation_space = spaces.Dict(
            {"pixels": spaces.Box(0, 255, shape=(64, 64, 3), dtype=np.uint8), "state": spaces.Box(-1.0, 1.0, (1,), np.float32)}
        )

    def _observation(self) -> dict[str, np.ndarray]:
        return {"pixels": super()._observation(), "state": np.array([self._v], dtype=np.float32)}


class NoTaskEnv(ToySpeedEnv):
    """The toy env without the task contract (no ``task_distribution``-based labels in ``info``)."""

    def _info(self) -> dict:
        return {}


class NonFiniteEnv(ToySpeedEnv):
    """Rewards become infinite after a few steps (to check that non-finite losses stop training loudly)."""

    def _step_world(self, action: np.ndarray) -> tuple[float, bool]:
        reward, terminated = super()._step_world(action)
        return (np.inf if self._steps > 3 else reward), terminated


TOY_ENV_ID = "TadToySpeed-v0"


def register_toy_envs() -> None:
    """Register :class:`ToySpeedEnv` as ``TadToySpeed-v0`` (idempotent)."""
    import gymnasium as gym

    if TOY_ENV_ID not in gym.registry:
        gym.register(TOY_ENV_ID, entry_point=ToySpeedEnv)
