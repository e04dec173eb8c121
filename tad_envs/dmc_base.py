"""The dm_control side of the DMC task distributions: embodiments, rewards and :class:`DMCEnv`.

Why an adapter of our own, not shimmy: these environments switch task at every ``reset()``
(and, for the cross-embodiment ids, switch *embodiment*), pad state observations and actions
across embodiments, sum the reward over action repeats and fill the suite's ``info`` contract
(:mod:`tad_envs.core`). A shimmy env wraps one fixed ``dm_control`` task, so each of those
would be a wrapper fighting it. Instead each embodiment here is dm_control's own suite
``Physics`` (``suite.cheetah.Physics`` ... built from the suite's XML through
``get_model_and_assets()``) stepped with dm_control's ``Physics.step`` exactly as
``control.Environment`` does (``n_sub_steps`` physics steps per control step); rewards use
``dm_control.utils.rewards.tolerance``, and the initial states come from the dm_control task's
own ``initialize_episode`` (joint randomisation, the cheetah's 200-step settle, the
pendulum's U[-pi, pi) angle), seeded from the env's ``np_random``.

Observations
    ``obs_type="state"``: the dm_control task's observation dict flattened in its key order
    (e.g. cheetah: ``position`` (qpos[1:]), ``velocity``; walker: ``orientations``, ``height``,
    ``velocity``), float32. ``obs_type="pixels"``: a 64x64x3 uint8 frame from camera 0
    (Dreamer's setting; the walker and cheetah camera 0 tracks the torso). Rendering needs an
    OpenGL backend (``MUJOCO_GL=egl`` or ``osmesa`` on a headless machine); it is checked once
    per process in a subprocess (:func:`tad_envs.rendering.check_rendering`) so that a broken
    backend raises a ``RuntimeError`` saying so instead of crashing the interpreter.

Time
    ``action_repeat`` (default 2, the paper's setting) control steps per agent step, reward
    summed; an episode is 1000 control steps (500 agent steps at repeat 2), never terminated
    early, as in dm_control.

The distributions and the registered envs built on :class:`DMCEnv` are in :mod:`tad_envs.dmc`.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from tad_envs.core import Task, TaskDistribution, TaskDistributionEnv
from tad_envs.rendering import check_rendering

try:  # both mujoco and dm_control read MUJOCO_GL at import
    import mujoco

    with warnings.catch_warnings():
        # Without MUJOCO_GL, dm_control initialises GLFW at import; on a machine without a display GLFW warns
        # that DISPLAY is missing, on every run. State observations never render, and pixel envs raise a
        # clear error from check_rendering, so only that one warning is silenced, only for this import.
        warnings.filterwarnings("ignore", message=r".*The DISPLAY environment variable is missing")
        from dm_control.suite import acrobot, cartpole, cheetah, hopper, pendulum, walker
        from dm_control.suite import base as suite_base
        from dm_control.utils import rewards

    from tad_envs.mjcf import set_total_mass, split_total_mass
except (ImportError, AttributeError, RuntimeError) as _exc:  # dm_control picks its GL backend at import
    import os as _os

    if "MUJOCO_GL" in _os.environ:
        raise RuntimeError(
            f"dm_control failed to import with MUJOCO_GL={_os.environ['MUJOCO_GL']!r} ({type(_exc).__name__}: {_exc}). "
            "Set MUJOCO_GL=egl (GPU or Mesa libEGL) or MUJOCO_GL=osmesa (CPU), or unset it if you only need "
            "state observations."
        ) from _exc
    raise

__all__ = ["DMC_MEMBERS", "DMCEnv"]

OBS_TYPES = ("state", "pixels")
SPARSE_MODES = ("sum", "same")
EPISODE_CONTROL_STEPS = 1000
INF = float("inf")

_SUITE_MODULES = {
    "cheetah": cheetah,
    "walker": walker,
    "pendulum": pendulum,
    "cartpole": cartpole,
    "acrobot": acrobot,
    "hopper": hopper,
}
# Control timesteps the suite passes to control.Environment; the other domains take one physics
# step per control step. With these, every domain's 1000-step episode is its suite time limit.
_CONTROL_TIMESTEP = {"walker": 0.025, "hopper": 0.02}
# Constants of dm_control's suite/walker.py and suite/cheetah.py, URLB's flips, the authors' prostrate.
WALKER_STAND_HEIGHT = 1.2
WALKER_WALK_SPEED = 1.0
WALKER_RUN_SPEED = 8.0
CHEETAH_RUN_SPEED = 10.0
SPIN_SPEED = 5.0
PROSTRATE_HEIGHT = 0.2


def _flatten(observation: Mapping[str, Any]) -> np.ndarray:
    return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in observation.values()]).astype(np.float32)


class _Domain:
    """One dm_control embodiment: its suite Physics, control step and flat state observation.

    :param name: dm_control domain name (``"cheetah"``, ``"walker"``, ...)
    """

    def __init__(self, name: str) -> None:
        module = _SUITE_MODULES[name]
        self.name = name
        xml, assets = module.get_model_and_assets()
        xml, total_mass = split_total_mass(xml)  # compile-time settotalmass is deprecated: the same, after compiling
        self.physics = module.Physics.from_xml_string(xml, assets)
        set_total_mass(self.physics.model.ptr, self.physics.data.ptr, total_mass)
        model = self.physics.model
        timestep = float(model.opt.timestep)
        self.n_sub_steps = max(1, round(_CONTROL_TIMESTEP.get(name, timestep) / timestep))
        self.nu = int(model.nu)
        self.ctrl_range = model.actuator_ctrlrange.copy()
        self.nominal_mass = model.body_mass.copy()
        self.nominal_inertia = model.body_inertia.copy()
        # Raw mujoco structs: their arrays are views into the physics state, with no name lookups.
        self.model: mujoco.MjModel = model.ptr
        self.data: mujoco.MjData = self.physics.data.ptr
        self._torso = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "torso")
        sensor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, "torso_subtreelinvel")
        self._speed_adr = int(self.model.sensor_adr[sensor]) if sensor >= 0 else -1
        self._pole = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "pole")
        fast = {"cheetah": self._obs_cheetah, "walker": self._obs_walker, "pendulum": self._obs_pendulum}
        # A dm_control task of the domain for get_observation (it does not depend on the task variant).
        self._obs_task = _DOMAIN_TASKS[name](np.random.RandomState(0))
        self.observe: Callable[[], np.ndarray] = fast.get(name, self._obs_generic)
        with self.physics.reset_context():  # mj_resetData + mj_forward: valid kinematics to size the obs
            pass
        self.obs_dim = int(self._obs_generic().shape[0])

    # The fast observations equal _flatten(task.get_observation(physics)) (tested).
    def _obs_generic(self) -> np.ndarray:
        return _flatten(self._obs_task.get_observation(self.physics))

    def _obs_cheetah(self) -> np.ndarray:
        d = self.data
        nq1 = self.model.nq - 1
        out = np.empty(nq1 + self.model.nv, dtype=np.float32)
        out[:nq1] = d.qpos[1:]  # horizontal position left out, as dm_control does
        out[nq1:] = d.qvel
        return out

    def _obs_walker(self) -> np.ndarray:
        d = self.data
        n = 2 * (self.model.nbody - 1)
        out = np.empty(n + 1 + self.model.nv, dtype=np.float32)
        out[:n] = d.xmat[1:, ::2][:, :2].ravel()  # xx, xz of every body's orientation
        out[n] = d.xpos[self._torso, 2]
        out[n + 1 :] = d.qvel
        return out

    def _obs_pendulum(self) -> np.ndarray:
        d = self.data
        return np.array([d.xmat[self._pole, 8], d.xmat[self._pole, 2], d.qvel[0]], dtype=np.float32)

    # Quantities the rewards read (same values as the suite Physics' named accessors).
    def speed(self) -> float:
        return float(self.data.sensordata[self._speed_adr])

    def torso_height(self) -> float:
        return float(self.data.xpos[self._torso, 2])

    def torso_upright(self) -> float:
        return float(self.data.xmat[self._torso, 8])

    def angmom(self) -> float:
        """Torso subtree angular momentum about y (kept current by the subtree velocity sensor)."""
        return float(self.data.subtree_angmom[self._torso, 1])

    def pole_vertical(self) -> float:
        return float(self.data.xmat[self._pole, 8])

    def set_mass_scale(self, scale: float, scale_inertia: bool = False) -> None:
        """All body masses (optionally inertias) = nominal x ``scale``; recompute derived constants."""
        self.model.body_mass[:] = self.nominal_mass * scale
        self.model.body_inertia[:] = self.nominal_inertia * (scale if scale_inertia else 1.0)
        mujoco.mj_setConst(self.model, self.data)


# dm_control task constructors (for initialize_episode, and get_reward of dm_control's own tasks).
_DOMAIN_TASKS: dict[str, Callable[[np.random.RandomState], suite_base.Task]] = {
    "cheetah": lambda rs: cheetah.Cheetah(random=rs),
    "walker": lambda rs: walker.PlanarWalker(move_speed=0, random=rs),
    "pendulum": lambda rs: pendulum.SwingUp(random=rs),
    "cartpole": lambda rs: cartpole.Balance(swing_up=False, sparse=False, random=rs),
    "acrobot": lambda rs: acrobot.Balance(sparse=False, random=rs),
    "hopper": lambda rs: hopper.Hopper(hopping=False, random=rs),
}

RewardFn = Callable[[], float]


def _tol(**kwargs: Any) -> Callable[[float], float]:
    """``rewards.tolerance`` with its arguments bound once."""
    return functools.partial(rewards.tolerance, **kwargs)


def _walker_stand(d: _Domain) -> RewardFn:
    standing = _tol(bounds=(WALKER_STAND_HEIGHT, INF), margin=WALKER_STAND_HEIGHT / 2)
    return lambda: (3.0 * float(standing(d.torso_height())) + (1.0 + d.torso_upright()) / 2.0) / 4.0


def _walker_move(d: _Domain, speed: float) -> RewardFn:
    stand = _walker_stand(d)
    move = _tol(bounds=(speed, INF), margin=speed / 2, value_at_margin=0.5, sigmoid="linear")
    return lambda: stand() * (5.0 * float(move(d.speed())) + 1.0) / 6.0


def _walker_flip(d: _Domain) -> RewardFn:
    stand = _walker_stand(d)
    spin = _tol(bounds=(SPIN_SPEED, INF), margin=SPIN_SPEED, value_at_margin=0, sigmoid="linear")
    return lambda: stand() * (5.0 * float(spin(d.angmom())) + 1.0) / 6.0


def _walker_prostrate(d: _Domain) -> RewardFn:
    low = _tol(bounds=(0.0, PROSTRATE_HEIGHT), margin=PROSTRATE_HEIGHT / 2)
    return lambda: (3.0 * float(low(d.torso_height())) + (1.0 + d.torso_upright()) / 2.0) / 4.0


def _cheetah_signed(d: _Domain, quantity: str, sign: float, target: float) -> RewardFn:
    """``tolerance(sign * quantity, (target, inf), margin=target, value_at_margin=0, sigmoid="linear")``."""
    tol, read = _tol(bounds=(target, INF), margin=target, value_at_margin=0, sigmoid="linear"), getattr(d, quantity)
    return lambda: float(tol(sign * read()))


def _dm_reward(d: _Domain, dm_task: suite_base.Task) -> RewardFn:
    return lambda: float(dm_task.get_reward(d.physics))


@dataclass(frozen=True)
class _Member:
    """One task of a mix: its embodiment, its dm_control task and its reward.

    :param domain: dm_control domain
    :param make_task: dm_control task (from a RandomState); its ``initialize_episode`` sets the
        initial state and, when ``reward`` is None, its ``get_reward`` is the reward
    :param reward: our reward on the domain, or None for dm_control's own
    """

    domain: str
    make_task: Callable[[np.random.RandomState], suite_base.Task]
    reward: Callable[[_Domain], RewardFn] | None = None


def _cheetah_member(quantity: str, sign: float, target: float) -> _Member:
    return _Member("cheetah", _DOMAIN_TASKS["cheetah"], lambda d: _cheetah_signed(d, quantity, sign, target))


def _dmc(cls: Callable[..., suite_base.Task], **kwargs: Any) -> Callable[[np.random.RandomState], suite_base.Task]:
    return lambda rs: cls(random=rs, **kwargs)


#: every task a mix / mass / cross-embodiment id can be built from, by ``"<domain>_<task>"``
DMC_MEMBERS: dict[str, _Member] = {
    "cheetah_run": _cheetah_member("speed", 1.0, CHEETAH_RUN_SPEED),
    "cheetah_run_backward": _cheetah_member("speed", -1.0, CHEETAH_RUN_SPEED),
    "cheetah_flip": _cheetah_member("angmom", 1.0, SPIN_SPEED),
    "cheetah_flip_backward": _cheetah_member("angmom", -1.0, SPIN_SPEED),
    "walker_stand": _Member("walker", _DOMAIN_TASKS["walker"], _walker_stand),
    "walker_walk": _Member("walker", _DOMAIN_TASKS["walker"], lambda d: _walker_move(d, WALKER_WALK_SPEED)),
    "walker_run": _Member("walker", _DOMAIN_TASKS["walker"], lambda d: _walker_move(d, WALKER_RUN_SPEED)),
    "walker_flip": _Member("walker", _DOMAIN_TASKS["walker"], _walker_flip),
    "walker_prostrate": _Member("walker", _DOMAIN_TASKS["walker"], _walker_prostrate),
    "pendulum_swingup": _Member("pendulum", _dmc(pendulum.SwingUp)),
    "cartpole_balance": _Member("cartpole", _dmc(cartpole.Balance, swing_up=False, sparse=False)),
    "cartpole_balance_sparse": _Member("cartpole", _dmc(cartpole.Balance, swing_up=False, sparse=True)),
    "cartpole_swingup": _Member("cartpole", _dmc(cartpole.Balance, swing_up=True, sparse=False)),
    "cartpole_swingup_sparse": _Member("cartpole", _dmc(cartpole.Balance, swing_up=True, sparse=True)),
    "acrobot_swingup": _Member("acrobot", _dmc(acrobot.Balance, sparse=False)),
    "acrobot_swingup_sparse": _Member("acrobot", _dmc(acrobot.Balance, sparse=True)),
    "hopper_stand": _Member("hopper", _dmc(hopper.Hopper, hopping=False)),
    "hopper_hop": _Member("hopper", _dmc(hopper.Hopper, hopping=True)),
}


class DMCEnv(TaskDistributionEnv):
    """Base of the dm_control-based ids: embodiments, stepping, observations, rendering.

    Subclasses implement :meth:`_member` (which :data:`DMC_MEMBERS` entry a task runs) and may
    override :meth:`_make_reward` (task-parameterised rewards) and :meth:`_apply_task`.

    :param task_distribution: the distribution's tasks
    :param domains: the embodiments the tasks use (several: cross-embodiment, padded state)
    :param split: ``"train"`` or ``"test"``
    :param task: explicit task parameters to pin for every episode
    :param obs_type: ``"state"`` (flat float32) or ``"pixels"`` (``img_size`` x ``img_size`` x 3 uint8, camera 0)
    :param action_repeat: control steps per agent step (reward summed)
    :param render_mode: ``None`` or ``"rgb_array"`` (camera 0 at ``render_size``)
    :param img_size: side of the pixel observation
    :param render_size: ``(height, width)`` of ``render()`` frames
    :param episode_steps: control steps of an episode (1000 as in dm_control; smaller for quick tests)
    """

    def __init__(
        self,
        task_distribution: TaskDistribution,
        domains: Sequence[str],
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        obs_type: str = "state",
        action_repeat: int = 2,
        render_mode: str | None = None,
        img_size: int = 64,
        render_size: tuple[int, int] = (240, 320),
        episode_steps: int = EPISODE_CONTROL_STEPS,
    ) -> None:
        if obs_type not in OBS_TYPES:
            raise ValueError(f"unknown obs_type {obs_type!r}: expected one of {OBS_TYPES}")
        if isinstance(img_size, bool) or not isinstance(img_size, (int, np.integer)) or img_size < 8:
            raise ValueError(f"img_size must be an int >= 8, got {img_size!r}")
        if isinstance(episode_steps, bool) or not isinstance(episode_steps, (int, np.integer)) or episode_steps < 1:
            raise ValueError(f"episode_steps must be a positive int, got {episode_steps!r}")
        super().__init__(task_distribution, split, task, action_repeat, int(episode_steps), render_mode)
        self.obs_type = obs_type
        self.img_size = int(img_size)
        self.render_size = (int(render_size[0]), int(render_size[1]))
        # render_mode alone is checked at the first render(): SB3's make_vec_env asks every env
        # for render_mode="rgb_array", and state-only training must not need a GL backend.
        if obs_type == "pixels":
            check_rendering()
        self._domains = {name: _Domain(name) for name in dict.fromkeys(domains)}
        self._padded = len(self._domains) > 1
        self.obs_dim = max(d.obs_dim for d in self._domains.values())
        # Each action dim spans the control ranges of the members that use it (all [-1, 1] in the suite).
        act_dim = max(d.nu for d in self._domains.values())
        low, high = np.full(act_dim, np.inf, np.float32), np.full(act_dim, -np.inf, np.float32)
        for dom in self._domains.values():
            low[: dom.nu] = np.minimum(low[: dom.nu], dom.ctrl_range[:, 0])
            high[: dom.nu] = np.maximum(high[: dom.nu], dom.ctrl_range[:, 1])
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        if obs_type == "state":
            self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.obs_dim,), dtype=np.float32)
        else:
            self.observation_space = spaces.Box(0, 255, shape=(self.img_size, self.img_size, 3), dtype=np.uint8)
        self._domain = next(iter(self._domains.values()))
        self._reward: RewardFn = lambda: 0.0

    # ---------------------------------------------------------------- subclass hooks
    def _member(self, task: Task) -> _Member:
        raise NotImplementedError

    def _make_reward(self, member: _Member, dm_task: suite_base.Task, params: Mapping[str, Any]) -> RewardFn:
        if member.reward is None:
            return _dm_reward(self._domain, dm_task)
        return member.reward(self._domain)

    # ---------------------------------------------------------------- TaskDistributionEnv
    @property
    def physics(self):
        """The dm_control suite Physics of the current task's embodiment."""
        return self._domain.physics

    @property
    def domain(self) -> str:
        """The current task's embodiment (dm_control domain name)."""
        return self._domain.name

    def _apply_task(self, task: Task) -> None:
        self._current_member = self._member(task)
        self._domain = self._domains[self._current_member.domain]

    def _reset_world(self) -> np.ndarray:
        # dm_control tasks draw their initial state from a RandomState; seed one from np_random
        # so that reset(seed=...) fixes the task and the initial state together.
        random_state = np.random.RandomState(int(self.np_random.integers(2**31 - 1)))
        dm_task = self._current_member.make_task(random_state)
        with self.physics.reset_context():
            dm_task.initialize_episode(self.physics)
        assert self.task is not None
        self._reward = self._make_reward(self._current_member, dm_task, self.task.params)
        return self._observation()

    def _step_world(self, action: np.ndarray) -> tuple[float, bool]:
        dom = self._domain
        dom.data.ctrl[:] = action[: dom.nu]  # padded action dims of a smaller member are ignored
        dom.physics.step(dom.n_sub_steps)
        return self._reward(), False

    def _observation(self) -> np.ndarray:
        if self.obs_type == "pixels":
            return self._render(self.img_size, self.img_size)
        obs = self._domain.observe()
        if self._padded and obs.shape[0] < self.obs_dim:
            padded = np.zeros(self.obs_dim, dtype=np.float32)
            padded[: obs.shape[0]] = obs
            return padded
        return obs

    def _render(self, height: int, width: int) -> np.ndarray:
        return self.physics.render(height=height, width=width, camera_id=0)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self.task is None:
            raise RuntimeError("call reset() before render()")
        check_rendering()
        return self._render(*self.render_size)

    def close(self) -> None:
        # Free GL contexts now rather than at interpreter exit (when EGL may already be gone).
        for dom in getattr(self, "_domains", {}).values():
            dom.physics.free()
        super().close()
