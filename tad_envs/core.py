"""Task distributions: tasks, splits, per-reset sampling, pinning and the ``info`` contract.

Every environment of the suite is a :class:`TaskDistributionEnv`. Its tasks share the
dynamics and differ in reward (or, for the mass / cross-embodiment ids, in dynamics):

* ``split="train" | "test"`` chooses which list of tasks ``reset()`` samples from;
* ``reset(seed=...)`` seeds the task sampler and the physics together;
* ``reset(options={"task_id": k})`` pins task ``k`` of the split. Pins are *sticky*: later
  resets keep the task until ``options={"task_id": None}`` unpins it. Sticky pins are what a
  VecEnv needs, since it auto-resets without options (evaluation per task, few-shot episodes);
* ``task={...}`` at make time pins explicit task parameters, any value inside the
  distribution's range, not only the listed tasks (``info["task_id"]`` is then the index of
  the equal listed task, or ``-1``);
* ``info`` of every reset and step holds ``task_id``, ``task`` (a dict of parameters),
  ``split`` and ``task_vector`` (the float32 parameter vector a continuous task head
  regresses).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

SPLITS = ("train", "test")


@dataclass(frozen=True)
class Task:
    """One task of a distribution.

    :param name: short human-readable name, e.g. ``"speed=1.5"`` or ``"walker-prostrate"``
    :param params: the task's parameters, e.g. ``{"a": 1.5, "b": 0.2}`` or ``{"member": "run"}``
    """

    name: str
    params: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.params)


class TaskDistribution:
    """The train and test tasks of an environment and how to turn a task into a vector.

    Numeric parameters listed in ``param_names`` form the task vector (TAD-Continuous regresses
    it); a distribution over named members (the mixes) uses a one-hot vector over ``members``.

    :param train_tasks: tasks of the train split
    :param test_tasks: tasks of the test split (the same list for the mixes)
    :param param_names: names of the numeric parameters that form the task vector
    :param param_low: lower bound of each numeric parameter (for validating ``task=``)
    :param param_high: upper bound of each numeric parameter
    :param members: for categorical distributions, the names of the members (key ``"member"``)
    :param description: one line on what varies, shown by ``python -m tad_envs``
    """

    def __init__(
        self,
        train_tasks: Sequence[Task],
        test_tasks: Sequence[Task],
        param_names: Sequence[str] = (),
        param_low: Sequence[float] | None = None,
        param_high: Sequence[float] | None = None,
        members: Sequence[str] = (),
        description: str = "",
    ) -> None:
        if not train_tasks or not test_tasks:
            raise ValueError("a task distribution needs at least one train and one test task")
        if bool(param_names) == bool(members):
            raise ValueError("give either numeric param_names or categorical members, not both or neither")
        self.train_tasks: tuple[Task, ...] = tuple(train_tasks)
        self.test_tasks: tuple[Task, ...] = tuple(test_tasks)
        self.param_names: tuple[str, ...] = tuple(param_names)
        self.members: tuple[str, ...] = tuple(members)
        n = len(self.param_names)
        self.param_low = np.full(n, -np.inf) if param_low is None else np.asarray(param_low, dtype=np.float64)
        self.param_high = np.full(n, np.inf) if param_high is None else np.asarray(param_high, dtype=np.float64)
        self.description = description
        for task in self.train_tasks + self.test_tasks:
            self.validate(task.params)

    # ------------------------------------------------------------------ lookup
    @property
    def n_train(self) -> int:
        return len(self.train_tasks)

    @property
    def n_test(self) -> int:
        return len(self.test_tasks)

    @property
    def param_dim(self) -> int:
        return len(self.members) if self.members else len(self.param_names)

    def tasks(self, split: str) -> tuple[Task, ...]:
        check_split(split)
        return self.train_tasks if split == "train" else self.test_tasks

    def task(self, split: str, task_id: int) -> Task:
        tasks = self.tasks(split)
        if isinstance(task_id, bool) or not isinstance(task_id, (int, np.integer)):
            raise TypeError(f"task_id must be an int, got {type(task_id).__name__}")
        if not 0 <= int(task_id) < len(tasks):
            raise ValueError(f"task_id {task_id} out of range: the {split!r} split has {len(tasks)} tasks (0..{len(tasks) - 1})")
        return tasks[int(task_id)]

    def index_of(self, split: str, params: Mapping[str, Any]) -> int:
        """Index of the listed task with exactly these parameters, or -1."""
        for k, task in enumerate(self.tasks(split)):
            if _same_params(task.params, params):
                return k
        return -1

    # ------------------------------------------------------------------ vectors
    def validate(self, params: Mapping[str, Any]) -> None:
        """Raise ``ValueError`` unless ``params`` describe a task of this distribution."""
        if not isinstance(params, Mapping):
            raise TypeError(f"task parameters must be a dict, got {type(params).__name__}")
        if self.members:
            member = params.get("member")
            if member not in self.members or set(params) != {"member"}:
                raise ValueError(f"unknown task {dict(params)}: expected {{'member': m}} with m in {list(self.members)}")
            return
        missing = [name for name in self.param_names if name not in params]
        extra = [name for name in params if name not in self.param_names]
        if missing or extra:
            raise ValueError(f"task parameters {dict(params)} must have exactly the keys {list(self.param_names)}")
        for name, lo, hi in zip(self.param_names, self.param_low, self.param_high):
            value = params[name]
            if not isinstance(value, (int, float, np.number)) or not math.isfinite(float(value)):
                raise ValueError(f"task parameter {name}={value!r} must be a finite number")
            if not lo <= float(value) <= hi:
                raise ValueError(f"task parameter {name}={value} is outside the distribution's range [{lo}, {hi}]")

    def vector(self, params: Mapping[str, Any]) -> np.ndarray:
        """The float32 task vector (numeric parameters, or a one-hot over members)."""
        if self.members:
            vec = np.zeros(len(self.members), dtype=np.float32)
            vec[self.members.index(params["member"])] = 1.0
            return vec
        return np.array([float(params[name]) for name in self.param_names], dtype=np.float32)

    def table(self) -> list[tuple[str, int, str]]:
        """Rows ``(split, task_id, task name)`` for printing."""
        return [(split, k, task.name) for split in SPLITS for k, task in enumerate(self.tasks(split))]

    def __repr__(self) -> str:
        return f"TaskDistribution(n_train={self.n_train}, n_test={self.n_test}, param_dim={self.param_dim})"


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars/arrays as Python numbers/lists, tuples as lists and non-finite floats as
    strings (``"inf"``): task parameters and results then dump to strict JSON."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}: expected one of {SPLITS}")


def _same_params(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    if set(a) != set(b):
        return False
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, str) or isinstance(y, str):
            if x != y:
                return False
        elif not math.isclose(float(x), float(y), rel_tol=1e-9, abs_tol=1e-12):
            return False
    return True


class TaskDistributionEnv(gym.Env):
    """Base class of every ``tad_envs`` environment: splits, task sampling, pinning, ``info``.

    Subclasses set ``self.observation_space`` / ``self.action_space`` and implement
    :meth:`_apply_task`, :meth:`_reset_world` and :meth:`_step_world` (one control step; this
    class repeats it ``action_repeat`` times, sums the reward and enforces the time limit).

    :param task_distribution: the distribution's tasks
    :param split: ``"train"`` or ``"test"``
    :param task: explicit task parameters to pin for every episode (``None``: sample per reset)
    :param action_repeat: control steps per agent step; the reward is summed over them
    :param episode_steps: control steps of one episode (the agent sees
        ``ceil(episode_steps / action_repeat)`` steps)
    :param render_mode: ``None`` or ``"rgb_array"``
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        task_distribution: TaskDistribution,
        split: str = "train",
        task: Mapping[str, Any] | None = None,
        action_repeat: int = 1,
        episode_steps: int = 1000,
        render_mode: str | None = None,
    ) -> None:
        check_split(split)
        if isinstance(action_repeat, bool) or not isinstance(action_repeat, (int, np.integer)) or action_repeat < 1:
            raise ValueError(f"action_repeat must be a positive int, got {action_repeat!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}: expected None or one of {self.metadata['render_modes']}")
        self.task_distribution = task_distribution
        self.split = split
        self.action_repeat = int(action_repeat)
        self.episode_steps = int(episode_steps)
        self.max_agent_steps = math.ceil(self.episode_steps / self.action_repeat)
        self.render_mode = render_mode
        self._fixed_task: Task | None = None
        if task is not None:
            task_distribution.validate(task)
            self._fixed_task = Task(name=_task_name(task), params=dict(task))
        #: index in the split of the task fixed by ``task=``: -1 when those parameters are not a listed task
        #: (an unlabelled task), None when no task is fixed
        self.fixed_task_id: int | None = None
        if self._fixed_task is not None:
            self.fixed_task_id = task_distribution.index_of(split, self._fixed_task.params)
        self._pinned_id: int | None = None
        self.task: Task | None = None
        self.task_id: int = -1
        self._steps = 0

    # --------------------------------------------------------------- subclass hooks
    def _apply_task(self, task: Task) -> None:
        """Make ``task`` the current one (reward function, masses, member embodiment...)."""
        raise NotImplementedError

    def _reset_world(self) -> np.ndarray:
        """Reset the physics from ``self.np_random`` and return the first observation."""
        raise NotImplementedError

    def _step_world(self, action: np.ndarray) -> tuple[float, bool]:
        """Advance one control step; return ``(reward, terminated)``."""
        raise NotImplementedError

    def _observation(self) -> np.ndarray:
        """The observation of the current physics state."""
        raise NotImplementedError

    @property
    def fixed_task(self) -> Task | None:
        """The task given as ``task=`` at make time (every episode runs it, whatever the split), else None."""
        return self._fixed_task

    # --------------------------------------------------------------- gymnasium API
    def pin_task(self, task_id: int | None) -> None:
        """Pin task ``task_id`` of the split for all following resets (``None`` unpins)."""
        if task_id is not None:
            self.task_distribution.task(self.split, task_id)  # validates
            task_id = int(task_id)
        self._pinned_id = task_id

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"task_id"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}: only 'task_id' is supported")
        if "task_id" in options:
            self.pin_task(options["task_id"])
        if self._fixed_task is not None:
            self.task = self._fixed_task
            self.task_id = self.task_distribution.index_of(self.split, self.task.params)
        else:
            tasks = self.task_distribution.tasks(self.split)
            # The task is drawn before the physics so that a seed fixes both, in this order.
            k = self._pinned_id if self._pinned_id is not None else int(self.np_random.integers(len(tasks)))
            self.task, self.task_id = tasks[k], k
        self._apply_task(self.task)
        self._steps = 0
        obs = self._reset_world()
        return obs, self._info()

    def step(self, action):
        if self.task is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action has shape {action.shape}, expected {self.action_space.shape} for {type(self).__name__}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action contains non-finite values: {action}")
        action = np.clip(action, self.action_space.low, self.action_space.high)
        reward, terminated = 0.0, False
        for _ in range(self.action_repeat):
            r, terminated = self._step_world(action)
            reward += r
            self._steps += 1
            if terminated or self._steps >= self.episode_steps:
                break
        truncated = not terminated and self._steps >= self.episode_steps
        return self._observation(), float(reward), bool(terminated), bool(truncated), self._info()

    def _info(self) -> dict[str, Any]:
        assert self.task is not None
        return {
            "task_id": int(self.task_id),
            "task": self.task.as_dict(),
            "split": self.split,
            "task_vector": self.task_distribution.vector(self.task.params),
        }


def _task_name(params: Mapping[str, Any]) -> str:
    return ",".join(f"{k}={v:g}" if not isinstance(v, str) else str(v) for k, v in params.items())
