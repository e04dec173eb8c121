"""State-based MuJoCo task distributions (meta-RL benchmarks; TAD paper Sec. 5.1 and App. D).

Each environment owns one Gymnasium v5 MuJoCo environment (``HalfCheetahEnv`` or
``HumanoidEnv`` from ``gymnasium.envs.mujoco``) for its physics, reset noise and observation,
and computes the task's reward from the physics data itself:

=========================== =========================================================== ==============
id                          reward (one control step = 5 MuJoCo steps)                  tasks
=========================== =========================================================== ==============
TadHalfCheetahFwdBack-v0    ``d * v - 0.05 * sum(a^2)``                                  d in {+1, -1}
TadHalfCheetahVel-v0        ``-|v - v_goal| - 0.05 * sum(a^2)``                          100 / 30
TadHumanoidDirec2D-v0       ``1.25 <u, v_com_xy> - 0.1 sum(ctrl^2)``                     100 / 30
                            ``- min(5e-7 sum(cfrc_ext^2), 10) + 5 * healthy``
=========================== =========================================================== ==============

``v`` is the forward velocity ``(qpos[0] after - qpos[0] before) / dt``; ``v_com_xy`` the
velocity of the humanoid's centre of mass in the ground plane, ``u = (cos theta, sin theta)``.
Episodes last 200 control steps (the meta-RL convention; no ``TimeLimit`` wrapper needed) and
the action repeat defaults to 1. Observations are the v5 defaults cast to float32 (17 dims for
Half-Cheetah, 348 for Humanoid). Besides the suite's ``info`` keys, a step's ``info`` holds the
reward's terms of its last control step: ``x_velocity``, ``reward_forward``, ``reward_ctrl`` and,
for Humanoid, ``y_velocity``, ``reward_contact``, ``reward_healthy``.

Task lists of the Vel and Direc-2D ids follow PEARL's recipe: 130 values drawn once from
``np.random.RandomState(1337).uniform(low, high, size=130)`` (what PEARL's
``np.random.seed(1337); np.random.uniform(...)`` draws); the first 100 are the train split and
the last 30 the test split (PEARL's ``tasks[:n_train_tasks]`` / ``tasks[-n_eval_tasks:]``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import lru_cache
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.envs.mujoco.humanoid_v5 import HumanoidEnv, mass_center
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from tad_envs.core import Task, TaskDistribution, TaskDistributionEnv
from tad_envs.mjcf import set_total_mass, split_total_mass

__all__ = [
    "EPISODE_STEPS",
    "N_TEST_TASKS",
    "N_TRAIN_TASKS",
    "TASK_SEED",
    "AngleTaskDistribution",
    "DirectionTaskDistribution",
    "HalfCheetahFwdBackEnv",
    "HalfCheetahVelEnv",
    "HumanoidDirec2DEnv",
    "MujocoTaskEnv",
    "draw_task_values",
]

EPISODE_STEPS = 200
TASK_SEED = 1337
N_TRAIN_TASKS = 100
N_TEST_TASKS = 30
HALF_CHEETAH_CTRL_COST = 0.05
HUMANOID_FORWARD_WEIGHT = 1.25


def draw_task_values(low: float, high: float, seed: int = TASK_SEED) -> tuple[list[float], list[float]]:
    """PEARL's task recipe: 130 uniform values from a fixed seed; first 100 train, last 30 test.

    :param low: lower bound of the uniform distribution
    :param high: upper bound (exclusive)
    :param seed: seed of the legacy ``np.random.RandomState`` stream (PEARL's global seed)
    :return: ``(train_values, test_values)`` as Python floats
    """
    values = np.random.RandomState(seed).uniform(low, high, size=N_TRAIN_TASKS + N_TEST_TASKS)
    values = [float(v) for v in values]
    return values[:N_TRAIN_TASKS], values[-N_TEST_TASKS:]


class DirectionTaskDistribution(TaskDistribution):
    """Forward / backward: the only tasks are ``{"direction": +1}`` and ``{"direction": -1}``.

    The distribution is two points, so an explicit ``task=`` must be one of them: a value in
    between would only rescale the running reward, which is not a task of this distribution.
    """

    param_text = "direction in {-1, +1}"

    def __init__(self) -> None:
        tasks = [Task("forward", {"direction": 1}), Task("backward", {"direction": -1})]
        super().__init__(
            train_tasks=tasks,
            test_tasks=tasks,
            param_names=("direction",),
            param_low=(-1.0,),
            param_high=(1.0,),
            description="run forward (direction=+1) or backward (direction=-1); train = test",
        )

    def validate(self, params: Mapping[str, Any]) -> None:
        super().validate(params)
        if float(params["direction"]) not in (-1.0, 1.0):
            raise ValueError(f"task parameter direction={params['direction']} must be -1 or +1")


class AngleTaskDistribution(TaskDistribution):
    """Planar running directions ``theta`` in ``[0, 2 pi)``; the task vector is ``(cos, sin)``.

    The angle wraps around, so a continuous task head regresses the unit vector rather than the
    angle itself (``param_dim`` is 2).

    :param train_angles: angles of the train split
    :param test_angles: angles of the test split
    """

    param_text = "angle in [0, 2pi)"

    def __init__(self, train_angles: list[float], test_angles: list[float]) -> None:
        super().__init__(
            train_tasks=[_angle_task(a) for a in train_angles],
            test_tasks=[_angle_task(a) for a in test_angles],
            param_names=("angle",),
            param_low=(0.0,),
            param_high=(2.0 * math.pi,),
            description="run in direction u = (cos angle, sin angle), angle ~ U[0, 2pi); task vector (cos, sin)",
        )

    @property
    def param_dim(self) -> int:
        return 2

    def validate(self, params: Mapping[str, Any]) -> None:
        super().validate(params)
        if float(params["angle"]) >= 2.0 * math.pi:
            raise ValueError(f"task parameter angle={params['angle']} is outside the distribution's range [0, 2pi)")

    def vector(self, params: Mapping[str, Any]) -> np.ndarray:
        angle = float(params["angle"])
        return np.array([math.cos(angle), math.sin(angle)], dtype=np.float32)


def _angle_task(angle: float) -> Task:
    return Task(f"angle={angle:.3f} ({math.degrees(angle):.1f} deg)", {"angle": float(angle)})


@lru_cache(maxsize=None)
def fwd_back_distribution() -> DirectionTaskDistribution:
    return DirectionTaskDistribution()


@lru_cache(maxsize=None)
def velocity_distribution() -> TaskDistribution:
    train, test = draw_task_values(0.0, 3.0)
    return TaskDistribution(
        train_tasks=[Task(f"velocity={v:.3f}", {"velocity": v}) for v in train],
        test_tasks=[Task(f"velocity={v:.3f}", {"velocity": v}) for v in test],
        param_names=("velocity",),
        param_low=(0.0,),
        param_high=(3.0,),
        description="run at goal velocity v_goal ~ U(0, 3) (PEARL's 130 draws from seed 1337)",
    )


@lru_cache(maxsize=None)
def direction_2d_distribution() -> AngleTaskDistribution:
    return AngleTaskDistribution(*draw_task_values(0.0, 2.0 * math.pi))


class MujocoTaskEnv(TaskDistributionEnv):
    """A :class:`TaskDistributionEnv` whose physics is a Gymnasium v5 MuJoCo environment.

    The v5 environment (``self.mujoco_env``) supplies the model, its reset noise and the
    observation; it shares this env's random generator so that ``reset(seed=...)`` fixes the
    task and the initial state together. Subclasses compute the reward in :meth:`_step_world`.

    :param mujoco_env: the v5 environment to own (created without a ``TimeLimit``)
    :param task_distribution: the distribution's tasks
    :param split: ``"train"`` or ``"test"``
    :param task: explicit task parameters to pin for every episode
    :param action_repeat: control steps per agent step (reward summed)
    :param episode_steps: control steps per episode
    :param render_mode: ``None`` or ``"rgb_array"`` (needs ``MUJOCO_GL=egl`` or ``osmesa`` headless)
    """

    def __init__(
        self,
        mujoco_env: MujocoEnv,
        task_distribution: TaskDistribution,
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        action_repeat: int = 1,
        episode_steps: int = EPISODE_STEPS,
        render_mode: str | None = None,
    ) -> None:
        if isinstance(episode_steps, bool) or not isinstance(episode_steps, (int, np.integer)) or episode_steps < 1:
            raise ValueError(f"episode_steps must be a positive int, got {episode_steps!r}")
        super().__init__(task_distribution, split, task, action_repeat, episode_steps, render_mode)
        self.mujoco_env = mujoco_env
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / (mujoco_env.dt * self.action_repeat)))}
        self.action_space = spaces.Box(mujoco_env.action_space.low, mujoco_env.action_space.high, dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=mujoco_env.observation_space.shape, dtype=np.float32)
        self._step_info: dict[str, float] = {}
        # Cached: MujocoEnv.dt reads the model's options on every call.
        self._dt = float(mujoco_env.dt)

    @property
    def dt(self) -> float:
        """Seconds of simulated time per control step."""
        return self._dt

    def _reset_world(self) -> np.ndarray:
        # Sharing the generator (instead of reseeding the inner env) keeps one random stream:
        # the task is drawn first, then the v5 env's reset noise.
        self.mujoco_env.np_random = self.np_random
        self.mujoco_env.reset()
        self._step_info = {}
        return self._observation()

    def _observation(self) -> np.ndarray:
        return self.mujoco_env._get_obs().astype(np.float32)

    def _info(self) -> dict[str, Any]:
        return {**super()._info(), **self._step_info}

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        try:
            return self.mujoco_env.render()
        except Exception as err:  # GLFW / EGL / OSMesa failures surface as many exception types
            raise RuntimeError(
                f"rendering {type(self).__name__} failed ({err}); on a headless machine set MUJOCO_GL=egl "
                "(or osmesa) before importing mujoco"
            ) from err

    def close(self) -> None:
        self.mujoco_env.close()
        super().close()


class _HalfCheetahV5(HalfCheetahEnv):
    """Gymnasium's Half-Cheetah-v5, compiled without the deprecated ``settotalmass`` (the same model; see
    :mod:`tad_envs.mjcf`)."""

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        with open(self.fullpath) as f:
            xml, total_mass = split_total_mass(f.read())
        # The XML has no includes or mesh files, so compiling it from a string resolves nothing differently.
        model = mujoco.MjModel.from_xml_string(xml)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        data = mujoco.MjData(model)
        set_total_mass(model, data, total_mass)
        return model, data


class _HalfCheetahTaskEnv(MujocoTaskEnv):
    """Half-Cheetah-v5 with ``ctrl_cost_weight=0.05``; subclasses turn ``v`` into a reward."""

    def __init__(
        self,
        task_distribution: TaskDistribution,
        split: str,
        task: Mapping[str, Any] | None,
        action_repeat: int,
        episode_steps: int,
        render_mode: str | None,
    ) -> None:
        mujoco_env = _HalfCheetahV5(ctrl_cost_weight=HALF_CHEETAH_CTRL_COST, render_mode=render_mode)
        super().__init__(mujoco_env, task_distribution, split, task, action_repeat, episode_steps, render_mode)

    def _forward_reward(self, velocity: float) -> float:
        raise NotImplementedError

    def _step_world(self, action: np.ndarray) -> tuple[float, bool]:
        env = self.mujoco_env
        x_before = float(env.data.qpos[0])
        env.do_simulation(action, env.frame_skip)
        velocity = (float(env.data.qpos[0]) - x_before) / self._dt
        forward = self._forward_reward(velocity)
        # In float64: the float32 action would round the cost to ~1e-7 relative.
        ctrl_cost = HALF_CHEETAH_CTRL_COST * float(np.sum(np.square(action, dtype=np.float64)))
        self._step_info = {"x_velocity": velocity, "reward_forward": forward, "reward_ctrl": -ctrl_cost}
        return forward - ctrl_cost, False


class HalfCheetahFwdBackEnv(_HalfCheetahTaskEnv):
    """Half-Cheetah-Fwd-Back: reward ``d * v - 0.05 * sum(a^2)``, ``d`` in {+1 (task 0), -1 (task 1)}.

    Train and test splits are the same two tasks. ``task=`` accepts only ``{"direction": +-1}``.

    :param split: ``"train"`` or ``"test"`` (identical lists)
    :param task: ``{"direction": 1}`` or ``{"direction": -1}`` to pin a direction
    :param action_repeat: control steps per agent step (reward summed); default 1
    :param episode_steps: control steps per episode; default 200
    :param render_mode: ``None`` or ``"rgb_array"``
    """

    def __init__(
        self,
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        action_repeat: int = 1,
        episode_steps: int = EPISODE_STEPS,
        render_mode: str | None = None,
    ) -> None:
        self._direction = 1.0
        super().__init__(fwd_back_distribution(), split, task, action_repeat, episode_steps, render_mode)

    def _apply_task(self, task: Task) -> None:
        self._direction = float(task.params["direction"])

    def _forward_reward(self, velocity: float) -> float:
        return self._direction * velocity


class HalfCheetahVelEnv(_HalfCheetahTaskEnv):
    """Half-Cheetah-Vel: reward ``-|v - v_goal| - 0.05 * sum(a^2)``, ``v_goal`` ~ U(0, 3).

    100 train / 30 test goal velocities, drawn once as described in :func:`draw_task_values`.

    :param split: ``"train"`` or ``"test"``
    :param task: ``{"velocity": v}`` with ``v`` in [0, 3] to pin a goal velocity
    :param action_repeat: control steps per agent step (reward summed); default 1
    :param episode_steps: control steps per episode; default 200
    :param render_mode: ``None`` or ``"rgb_array"``
    """

    def __init__(
        self,
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        action_repeat: int = 1,
        episode_steps: int = EPISODE_STEPS,
        render_mode: str | None = None,
    ) -> None:
        self._goal_velocity = 0.0
        super().__init__(velocity_distribution(), split, task, action_repeat, episode_steps, render_mode)

    def _apply_task(self, task: Task) -> None:
        self._goal_velocity = float(task.params["velocity"])

    def _forward_reward(self, velocity: float) -> float:
        return -abs(velocity - self._goal_velocity)


class HumanoidDirec2DEnv(MujocoTaskEnv):
    """Humanoid-Direc-2D: run in the plane along ``u = (cos theta, sin theta)``, theta ~ U[0, 2pi).

    Reward per control step, with Humanoid-v5's default weights::

        1.25 * <u, v_com_xy> - 0.1 * sum(ctrl^2) - min(5e-7 * sum(cfrc_ext^2), 10) + 5 * healthy

    ``v_com_xy`` is the change of the centre of mass over the step divided by ``dt`` (0.015 s).
    The episode terminates when the torso height ``qpos[2]`` leaves (1.0, 2.0); as in
    Humanoid-v5 the healthy bonus is paid only while healthy, so the terminal step gets none
    (PEARL's humanoid-dir pays it on every step; ``0.25 * dx / timestep`` there equals
    ``1.25 * dx / dt`` here). PEARL draws its directions without a fixed seed; this suite uses
    the same 130-draw recipe as Half-Cheetah-Vel with seed 1337 so the lists are reproducible.
    The task vector is ``(cos theta, sin theta)``.

    :param split: ``"train"`` or ``"test"``
    :param task: ``{"angle": theta}`` with theta in [0, 2pi) to pin a direction
    :param action_repeat: control steps per agent step (reward summed); default 1
    :param episode_steps: control steps per episode; default 200
    :param render_mode: ``None`` or ``"rgb_array"``
    """

    def __init__(
        self,
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        action_repeat: int = 1,
        episode_steps: int = EPISODE_STEPS,
        render_mode: str | None = None,
    ) -> None:
        self._goal_direction = np.array([1.0, 0.0])
        # The task's weights are Humanoid-v5's defaults; spelled out so they cannot drift.
        mujoco_env = HumanoidEnv(
            forward_reward_weight=HUMANOID_FORWARD_WEIGHT,
            ctrl_cost_weight=0.1,
            contact_cost_weight=5e-7,
            contact_cost_range=(-np.inf, 10.0),
            healthy_reward=5.0,
            terminate_when_unhealthy=True,
            healthy_z_range=(1.0, 2.0),
            render_mode=render_mode,
        )
        super().__init__(mujoco_env, direction_2d_distribution(), split, task, action_repeat, episode_steps, render_mode)

    def _apply_task(self, task: Task) -> None:
        angle = float(task.params["angle"])
        self._goal_direction = np.array([math.cos(angle), math.sin(angle)])

    def _step_world(self, action: np.ndarray) -> tuple[float, bool]:
        env = self.mujoco_env
        com_before = mass_center(env.model, env.data)
        env.do_simulation(action, env.frame_skip)
        velocity = (mass_center(env.model, env.data) - com_before) / self._dt
        forward = HUMANOID_FORWARD_WEIGHT * float(self._goal_direction @ velocity)
        ctrl_cost = float(env.control_cost(action))  # 0.1 * sum(data.ctrl^2)
        contact_cost = float(env.contact_cost)  # min(5e-7 * sum(cfrc_ext^2), 10)
        healthy = bool(env.is_healthy)
        healthy_reward = float(env.healthy_reward)  # 5 while 1.0 < torso z < 2.0
        self._step_info = {
            "x_velocity": float(velocity[0]),
            "y_velocity": float(velocity[1]),
            "reward_forward": forward,
            "reward_ctrl": -ctrl_cost,
            "reward_contact": -contact_cost,
            "reward_healthy": healthy_reward,
        }
        return forward - ctrl_cost - contact_cost + healthy_reward, not healthy
