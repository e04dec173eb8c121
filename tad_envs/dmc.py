"""dm_control-based task distributions: speed / angle, task mixes, masses, cross-embodiment.

The adapter (why not shimmy, how dm_control's own suite physics is stepped), observations and time are
described in :mod:`tad_envs.dmc_base`, which holds :class:`DMCEnv`; this module holds the distributions and
the envs of the registered ids.

Cross-embodiment ids (``TadAcrobotCartpolePendulum-v0``, ``TadWalkerCheetahHopper-v0``)
    share one observation and action space: pixels are naturally shared; a state observation
    is zero-padded at the end to the largest member's size, and an action has the largest
    member's size, of which a smaller member uses the first ``nu`` entries and ignores the rest.

Ids (``tad_envs/__init__.py``): ``TadCheetahSpeed-v0`` (:class:`CheetahSpeedEnv`; ``width=0.15`` /
``0.1``: ``TadCheetahSpeedB015-v0`` / ``TadCheetahSpeedB01-v0``; ``reward_every=5`` / ``10``:
``TadCheetahSpeedSparse5-v0`` / ``TadCheetahSpeedSparse10-v0``), ``TadPendulumAngle-v0``,
``TadWalkerSpeed-v0``, the mixes ``TadCartpoleBalanceMix-v0``, ``TadWalkerMix-v0``,
``TadCheetahMix-v0``, ``TadWalkerStandWalk-v0``, ``TadWalkerWalkProstrate-v0`` and the
cross-embodiment ids (:class:`DMCMixEnv`), ``TadCheetahRunMass-v0``, ``TadWalkerWalkMass-v0``
(:class:`DMCMassEnv`). In ``SubprocVecEnv`` workers, which have not imported ``tad_envs``,
name an id as ``"tad_envs:TadCheetahSpeed-v0"`` so that gymnasium imports it there.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from tad_envs.core import Task, TaskDistribution
from tad_envs.dmc_base import (
    _DOMAIN_TASKS,
    DMC_MEMBERS,
    SPARSE_MODES,
    DMCEnv,
    RewardFn,
    _Member,
    _tol,
    _walker_stand,
    suite_base,
)

__all__ = [
    "DMC_MEMBERS",
    "CheetahSpeedEnv",
    "DMCEnv",
    "DMCMassEnv",
    "DMCMixEnv",
    "PendulumAngleEnv",
    "WalkerSpeedEnv",
]


# ------------------------------------------------------------------------- distributions
class _IntervalDistribution(TaskDistribution):
    """Tasks ``(a, b)`` that are intervals: also require ``a < b``."""

    def validate(self, params: Mapping[str, Any]) -> None:
        super().validate(params)
        if not float(params["a"]) < float(params["b"]):
            raise ValueError(f"task parameters {dict(params)}: need a < b (an interval)")


SPEED_TRAIN = (0.5, 1.5, 2.0, 3.0)
SPEED_TEST = (1.0, 2.5)
SPEED_RANGE = (0.0, 3.5)
WIDTH_RANGE = (0.05, 1.0)
PENDULUM_TRAIN = ((-0.95, -0.9), (-0.85, -0.8), (-0.8, -0.75), (-0.7, -0.65))
PENDULUM_TEST = ((-0.9, -0.85), (-0.75, -0.7))
MASS_TRAIN = (0.6, 1.0, 1.2, 1.6)
MASS_TEST = (0.8, 1.4)
MASS_RANGE = (0.5, 2.0)


def speed_distribution(width: float = 0.2, domain: str = "cheetah") -> TaskDistribution:
    """Target speed ``a`` with band half-width ``b``: train a in (0.5, 1.5, 2, 3), test (1, 2.5).

    ``task=`` may pin any a in [0, 3.5] and b in [0.05, 1].
    """
    if not WIDTH_RANGE[0] <= width <= WIDTH_RANGE[1]:
        raise ValueError(f"width={width} is outside [{WIDTH_RANGE[0]}, {WIDTH_RANGE[1]}]")

    def tasks(speeds: Sequence[float]) -> list[Task]:
        return [Task(f"speed={a:g},b={width:g}", {"a": float(a), "b": float(width)}) for a in speeds]

    return TaskDistribution(
        tasks(SPEED_TRAIN),
        tasks(SPEED_TEST),
        param_names=("a", "b"),
        param_low=(SPEED_RANGE[0], WIDTH_RANGE[0]),
        param_high=(SPEED_RANGE[1], WIDTH_RANGE[1]),
        description=f"{domain} target speed a, reward band (a-b, a+b), b={width:g}",
    )


def angle_distribution() -> TaskDistribution:
    """Pole-upright cosine intervals ``(a, b)``; ``task=`` may pin any ``-1 <= a < b <= 1``."""

    def tasks(bounds: Sequence[tuple[float, float]]) -> list[Task]:
        return [Task(f"cos in [{a:g},{b:g}]", {"a": float(a), "b": float(b)}) for a, b in bounds]

    return _IntervalDistribution(
        tasks(PENDULUM_TRAIN),
        tasks(PENDULUM_TEST),
        param_names=("a", "b"),
        param_low=(-1.0, -1.0),
        param_high=(1.0, 1.0),
        description="pendulum held with the cosine of its angle from upright in [a, b]",
    )


def mass_distribution(member: str) -> TaskDistribution:
    """All body masses x m: train m in (0.6, 1, 1.2, 1.6), test (0.8, 1.4); ``task=`` any m in [0.5, 2]."""

    def tasks(masses: Sequence[float]) -> list[Task]:
        return [Task(f"mass x{m:g}", {"m": float(m)}) for m in masses]

    return TaskDistribution(
        tasks(MASS_TRAIN),
        tasks(MASS_TEST),
        param_names=("m",),
        param_low=(MASS_RANGE[0],),
        param_high=(MASS_RANGE[1],),
        description=f"{member} with all body masses x m",
    )


def _check_int(name: str, value: Any, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    return int(value)


# ------------------------------------------------------------------------------ envs
class _SpeedEnv(DMCEnv):
    """Run at a target speed: reward ``tolerance(speed, (a-b, a+b), margin=b/2, value_at_margin=0, sigmoid="linear")``.

    Sparse variants (paper App. E.3): ``width`` sets ``b`` (0.2, 0.15, 0.1 in the paper), and
    ``reward_every=n`` counts *control* steps, as the authors' code does (their ``Cheetah.get_reward``
    gets the control-step count from their dm_control ``Environment``, which calls it once per
    control step, inside the action repeat). Control step ``k`` of an episode (0-based) pays only
    when ``(k + 1) % n == 0`` (0 at every other control step; a sparse rate of (n-1)/n), and an
    agent step's reward is the sum of what its ``action_repeat`` control steps pay. What a paying
    control step pays: ``sparse_mode="sum"`` (default, the authors' code) the sum of the dense
    rewards of the last ``n`` control steps, itself included; ``sparse_mode="same"`` its own dense
    reward only (the paper's wording, "the same as Cheetah_speed"). So at ``action_repeat=2``,
    ``n=10`` pays every 5th agent step (agent steps 4, 9, ...) and ``n=5`` pays at agent steps
    2, 4, 7, 9, 12, ... (the paying control step is the first of the agent step's two in steps
    2, 7, ..., whose second control step's dense reward goes to the next payment, and the
    second in steps 4, 9, ...). The count and the running sum
    restart at every ``reset()``, and the dense rewards after the episode's last paying control
    step are not paid (none are for n dividing 1000). ``info["dense_reward"]`` holds the agent
    step's dense reward (the sum over its control steps) when ``reward_every > 1``.

    :param split: ``"train"`` or ``"test"``
    :param task: pin ``{"a": speed, "b": half-width}`` (a in [0, 3.5], b in [0.05, 1])
    :param obs_type: ``"state"`` or ``"pixels"``
    :param action_repeat: control steps per agent step (reward summed)
    :param render_mode: ``None`` or ``"rgb_array"``
    :param width: the band half-width ``b`` of every listed task
    :param reward_every: pay rewards only every n-th control step (1: dense)
    :param sparse_mode: ``"sum"`` or ``"same"``, see above
    :param kwargs: ``img_size``, ``render_size``, ``episode_steps`` of :class:`DMCEnv`
    """

    _DOMAIN = "cheetah"

    def __init__(
        self,
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        obs_type: str = "state",
        action_repeat: int = 2,
        render_mode: str | None = None,
        width: float = 0.2,
        reward_every: int = 1,
        sparse_mode: str = "sum",
        **kwargs: Any,
    ) -> None:
        self.reward_every = _check_int("reward_every", reward_every)
        if sparse_mode not in SPARSE_MODES:
            raise ValueError(f"unknown sparse_mode {sparse_mode!r}: expected one of {SPARSE_MODES}")
        self.sparse_mode = sparse_mode
        self.width = float(width)
        self._member_spec = _Member(self._DOMAIN, _DOMAIN_TASKS[self._DOMAIN])
        distribution = speed_distribution(self.width, self._DOMAIN)
        super().__init__(distribution, [self._DOMAIN], split, task, obs_type, action_repeat, render_mode, **kwargs)
        self._control_steps = 0
        self._accumulated = 0.0
        self._dense_in_step = 0.0

    def _member(self, task: Task) -> _Member:
        return self._member_spec

    def _band(self, params: Mapping[str, Any]) -> Callable[[float], float]:
        a, b = float(params["a"]), float(params["b"])
        return _tol(bounds=(a - b, a + b), margin=b / 2, value_at_margin=0, sigmoid="linear")

    def _make_reward(self, member: _Member, dm_task: suite_base.Task, params: Mapping[str, Any]) -> RewardFn:
        band, d = self._band(params), self._domain
        return lambda: float(band(d.speed()))

    def _reset_world(self) -> np.ndarray:
        self._control_steps = 0
        self._accumulated = 0.0
        return super()._reset_world()

    def _step_world(self, action: np.ndarray) -> tuple[float, bool]:
        """One control step; with ``reward_every > 1`` returns what this control step pays."""
        dense, terminated = super()._step_world(action)
        if self.reward_every == 1:
            return dense, terminated
        self._dense_in_step += dense
        self._accumulated += dense
        self._control_steps += 1
        if self._control_steps % self.reward_every != 0:
            return 0.0, terminated
        paid = self._accumulated if self.sparse_mode == "sum" else dense
        self._accumulated = 0.0
        return paid, terminated

    def step(self, action):
        self._dense_in_step = 0.0
        obs, reward, terminated, truncated, info = super().step(action)
        if self.reward_every > 1:
            info["dense_reward"] = float(self._dense_in_step)
        return obs, reward, terminated, truncated, info


class CheetahSpeedEnv(_SpeedEnv):
    __doc__ = "Cheetah_speed (paper Sec. 5.1): speed = ``physics.speed()``, torso subtree x velocity.\n\n" + (_SpeedEnv.__doc__ or "")
    _DOMAIN = "cheetah"


class WalkerSpeedEnv(_SpeedEnv):
    __doc__ = (
        "Walker_speed: reward ``stand * tolerance(vx, (a-b, a+b), margin=b/2, value_at_margin=0, sigmoid='linear')``,\n"
        "``stand`` as in dm_control's walker, vx = ``horizontal_velocity()`` (the authors' code;\n"
        "the paper's appendix writes a bare tolerance).\n\n" + (_SpeedEnv.__doc__ or "")
    )
    _DOMAIN = "walker"

    def _make_reward(self, member: _Member, dm_task: suite_base.Task, params: Mapping[str, Any]) -> RewardFn:
        band, d, stand = self._band(params), self._domain, _walker_stand(self._domain)
        return lambda: stand() * float(band(d.speed()))


class PendulumAngleEnv(DMCEnv):
    """Pendulum_angle: hold the pole at an angle; reward ``tolerance(pole_vertical, (a, b))`` (margin 0).

    ``pole_vertical`` is the cosine of the pole's angle from upright, so the reward is 1 while
    the angle is in (arccos b, arccos a) and 0 elsewhere. Initial angle U[-pi, pi) (dm_control's swingup).

    :param split: ``"train"`` or ``"test"``
    :param task: pin ``{"a": lo, "b": hi}`` with -1 <= a < b <= 1
    :param obs_type: ``"state"`` or ``"pixels"``
    :param action_repeat: control steps per agent step (reward summed)
    :param render_mode: ``None`` or ``"rgb_array"``
    :param kwargs: ``img_size``, ``render_size``, ``episode_steps`` of :class:`DMCEnv`
    """

    def __init__(
        self,
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        obs_type: str = "state",
        action_repeat: int = 2,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        self._member_spec = _Member("pendulum", _DOMAIN_TASKS["pendulum"])
        super().__init__(angle_distribution(), ["pendulum"], split, task, obs_type, action_repeat, render_mode, **kwargs)

    def _member(self, task: Task) -> _Member:
        return self._member_spec

    def _make_reward(self, member: _Member, dm_task: suite_base.Task, params: Mapping[str, Any]) -> RewardFn:
        inside, d = _tol(bounds=(float(params["a"]), float(params["b"]))), self._domain
        return lambda: float(inside(d.pole_vertical()))


class DMCMassEnv(DMCEnv):
    """A dm_control task with all body masses x m (paper Sec. 5.4).

    The reward is the member's (e.g. cheetah run). Every time the task changes, ``body_mass``
    is set to the model's nominal masses x m and ``mj_setConst`` recomputes the derived
    constants (subtree masses, inertia-dependent quantities). Body inertias keep their nominal
    values, as the spec scales masses only; ``scale_inertia=True`` scales them too (same shapes,
    density x m).

    Difference from the authors' code: their ``env.py`` (``run_mass`` / ``walk_mass``) multiplies
    ``body_mass`` by m and does not call ``mj_setConst``, so ``body_subtreemass`` keeps its nominal
    values. MuJoCo's ``subtreelinvel`` sensor divides the subtree's momentum (current masses) by
    ``body_subtreemass``, so there the speed that cheetah run's and walker walk's rewards read
    (``torso_subtreelinvel``) is m x the torso subtree's true centre-of-mass velocity: at m = 1.6
    cheetah run pays its full reward from a true speed of 10 / 1.6. Here the speed is the true
    centre-of-mass velocity at every m, so the reward's targets are the same speeds at every mass.

    :param member: a :data:`DMC_MEMBERS` name, e.g. ``"cheetah_run"`` or ``"walker_walk"``
    :param split: ``"train"`` or ``"test"``
    :param task: pin ``{"m": scale}`` with m in [0.5, 2]
    :param obs_type: ``"state"`` or ``"pixels"``
    :param action_repeat: control steps per agent step (reward summed)
    :param render_mode: ``None`` or ``"rgb_array"``
    :param scale_inertia: also scale the body inertias by m
    :param kwargs: ``img_size``, ``render_size``, ``episode_steps`` of :class:`DMCEnv`
    """

    def __init__(
        self,
        member: str = "cheetah_run",
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        obs_type: str = "state",
        action_repeat: int = 2,
        render_mode: str | None = None,
        scale_inertia: bool = False,
        **kwargs: Any,
    ) -> None:
        if member not in DMC_MEMBERS:
            raise ValueError(f"unknown member {member!r}: expected one of {sorted(DMC_MEMBERS)}")
        self._member_spec = DMC_MEMBERS[member]
        self.member_name = member
        self.scale_inertia = bool(scale_inertia)
        distribution = mass_distribution(member)
        super().__init__(distribution, [self._member_spec.domain], split, task, obs_type, action_repeat, render_mode, **kwargs)

    def _member(self, task: Task) -> _Member:
        return self._member_spec

    def _apply_task(self, task: Task) -> None:
        super()._apply_task(task)
        self._domain.set_mass_scale(float(task.params["m"]), self.scale_inertia)


class DMCMixEnv(DMCEnv):
    """A uniform mixture of dm_control tasks (paper Sec. 5.1 mixes, App. C.5 pairs, Sec. 5.4 cross-embodiment).

    Train split = test split = all members. Task parameters are ``{"member": name}``: the
    task name without its domain (``"run"``, ``"prostrate"``) when all members share one
    embodiment, the full ``"<domain>_<task>"`` name (``"cheetah_run"``) otherwise. With several
    embodiments the state observation is zero-padded at the end to the largest member's size
    and the action has the largest member's size; a smaller member uses its first ``nu``
    entries and ignores the rest. Pixels are shared as they are.

    :param members: :data:`DMC_MEMBERS` names, e.g. ``("walker_stand", "walker_walk")``
    :param split: ``"train"`` or ``"test"`` (the same tasks)
    :param task: pin ``{"member": name}``
    :param obs_type: ``"state"`` or ``"pixels"``
    :param action_repeat: control steps per agent step (reward summed)
    :param render_mode: ``None`` or ``"rgb_array"``
    :param kwargs: ``img_size``, ``render_size``, ``episode_steps`` of :class:`DMCEnv`
    """

    def __init__(
        self,
        members: Sequence[str] = ("cheetah_run", "cheetah_run_backward", "cheetah_flip", "cheetah_flip_backward"),
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        obs_type: str = "state",
        action_repeat: int = 2,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if isinstance(members, str) or not members:
            raise ValueError(f"members must be a non-empty sequence of names, got {members!r}")
        unknown = [m for m in members if m not in DMC_MEMBERS]
        if unknown:
            raise ValueError(f"unknown member(s) {unknown}: expected names from {sorted(DMC_MEMBERS)}")
        if len(set(members)) != len(members):
            raise ValueError(f"members must be distinct, got {list(members)}")
        domains = list(dict.fromkeys(DMC_MEMBERS[m].domain for m in members))
        single = len(domains) == 1
        self.members = tuple(members)
        # Short name (the task's parameter) -> full DMC_MEMBERS name.
        self._full_name = {(m.split("_", 1)[1] if single else m): m for m in members}
        tasks = [Task(name, {"member": name}) for name in self._full_name]
        distribution = TaskDistribution(tasks, tasks, members=tuple(self._full_name), description=" & ".join(members))
        super().__init__(distribution, domains, split, task, obs_type, action_repeat, render_mode, **kwargs)

    def _member(self, task: Task) -> _Member:
        return DMC_MEMBERS[self._full_name[task.params["member"]]]
