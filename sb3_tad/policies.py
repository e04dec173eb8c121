"""TADPolicy: the world model, the actor and the critic, with a recurrent ``predict``.

``predict(obs, state, episode_start, deterministic)`` carries the latent the way sb3-contrib's
RecurrentPPO carries its LSTM state, so ``evaluate_policy`` and rl_zoo3's ``enjoy`` work unchanged.
The state is a :class:`RecurrentState` of float32 arrays ``(deter, stoch, prev_action, prev_reward)``:

* ``deter`` ``(n_envs, deter_size)`` and ``stoch`` ``(n_envs, stoch_size)``: the filtered RSSM state ``h``, ``s``;
* ``prev_action`` ``(n_envs, action_dim)``: the action returned last, in ``[-1, 1]`` (the RSSM input ``a_{t-1}``);
* ``prev_reward`` ``(n_envs, 1)``: the ``"prev_reward"`` of the previous observation, the reward a latent reads one
  step later with ``reward_target="arrival"`` (with ``"next"`` it reads the current observation's).

``state=None`` or ``episode_start[i]`` resets env ``i`` to zeros, as the world model does at ``is_first`` rows.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space, maybe_transpose
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import get_device, is_vectorized_box_observation, is_vectorized_observation

from sb3_tad.behavior import ACTOR_DISTS, Actor, Behavior, BehaviorConfig
from sb3_tad.config import check_choice, check_positive_int, config_dict
from sb3_tad.legacy import upgrade_policy_data
from sb3_tad.nets import make_optimizer
from sb3_tad.task_losses import TASK_LOSS_KINDS, TaskHead
from sb3_tad.world_model import REWARD_KEY, WorldModel, WorldModelLossConfig, default_reward_target

class RecurrentState(NamedTuple):
    """TAD's recurrent state, SB3's ``state`` of ``predict`` (float32 arrays; see the module docstring)."""

    deter: np.ndarray  # (n_envs, deter_size)
    stoch: np.ndarray  # (n_envs, stoch_size)
    prev_action: np.ndarray  # (n_envs, action_dim), in [-1, 1]
    prev_reward: np.ndarray  # (n_envs, 1)


class TADPolicy(BasePolicy):
    """World model + actor + critic (+ slow target critic) for :class:`sb3_tad.TAD`.

    :param observation_space: a Dict space with ``"prev_reward"`` (TAD wraps envs itself)
    :param action_space: a Box action space
    :param lr_schedule: the world model's learning-rate schedule
    :param n_tasks: number of training tasks (the ``"ce"`` head's classes)
    :param task_param_dim: size of the task parameter vector (the ``"param"`` head's output)
    :param task_loss: ``"ce"``, ``"sc"``, ``"param"`` or ``None`` (no task head)
    :param reward_input: ``"gru"`` (paper, Eq. 5), ``"posterior"`` (authors' code) or ``None`` (Dreamer)
    :param reward_target: ``"arrival"`` (the reward head predicts the reward of arriving at a row, the latent reads
        the reward one row back) or ``"next"`` (the latent reads the reward that arrives with the observation, the
        paper's Eq. 5 indexing; the head predicts the next one, the authors' code); see :mod:`sb3_tad.world_model`.
        ``"auto"``: the route's own timing (:func:`sb3_tad.world_model.default_reward_target`)
    :param actor_dist: the actor's parametrisation, one of :data:`ACTOR_DISTS` (see :class:`Actor`)
    :param actor_layers: the actor's hidden layers (dreamer-pytorch: 4)
    :param reward_feedback_grad: the actor's gradient through the rewards imagination feeds back to the GRU
    :param deter_size: GRU state size (128: a CPU-friendly size; dreamer-pytorch uses 200)
    :param stoch_size: Gaussian latent size
    :param hidden_size: MLP width of the world model, actor and critic (dreamer-pytorch: 200)
    :param cnn_depth: depth multiplier of Dreamer's CNN (pixel keys only)
    :param embed_size: output size of the world model's state-vector encoder (``hidden_size`` when None;
        dreamer-pytorch: 1024)
    :param task_head_hidden: width of the task head's 3-layer MLP (``hidden_size`` when None)
    :param task_embed_dim: embedding size of the ``"sc"`` head
    :param world_model_kwargs: the world-model loss's settings (:class:`sb3_tad.world_model.WorldModelLossConfig`)
    :param behavior_kwargs: the behaviour learner's settings (:class:`sb3_tad.behavior.BehaviorConfig`)
    :param optimizer_class: optimizer for all three parts
    :param optimizer_kwargs: extra optimizer arguments (default ``eps=1e-5``)
    :param compile: run the training rollouts (imagination, the world model's filtering) through ``torch.compile``
        (eager fallback with a warning when compiling fails; acting is never compiled). It pays for long runs only:
        the first update of a process compiles for minutes (seconds once the inductor cache holds the same shapes
        and thread count), so it is off by default and worth turning on from ~50k env steps (costs:
        ``benchmarks/README.md``, ``benchmarks.compile_speed``). ``SB3_TAD_COMPILE=1``/``0`` overrides it; see
        :func:`sb3_tad.world_model.compile_setting`
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        n_tasks: int = 1,
        task_param_dim: int = 0,
        task_loss: str | None = "ce",
        reward_input: str | None = "gru",
        deter_size: int = 128,
        stoch_size: int = 32,
        hidden_size: int = 128,
        cnn_depth: int = 32,
        task_head_hidden: int | None = None,
        task_embed_dim: int = 32,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        embed_size: int | None = None,
        reward_target: str = "auto",
        actor_dist: str = "tanh_normal",
        actor_layers: int = 2,
        reward_feedback_grad: bool = False,
        compile: bool = False,
        world_model_kwargs: dict[str, Any] | WorldModelLossConfig | None = None,
        behavior_kwargs: dict[str, Any] | BehaviorConfig | None = None,
    ) -> None:
        if optimizer_kwargs is None:
            optimizer_kwargs = {"eps": 1e-5}
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=False,  # the world model scales pixels itself (x / 255 - 0.5)
            squash_output=True,
        )
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"TADPolicy needs a continuous (Box) action space, got {action_space}")
        # reward_input and reward_target are validated by the world model that reads them
        check_choice("task_loss", task_loss, TASK_LOSS_KINDS)
        check_choice("actor_dist", actor_dist, ACTOR_DISTS)
        check_positive_int("actor_layers", actor_layers)
        if task_loss == "param" and task_param_dim < 1:
            raise ValueError("task_loss='param' needs task_param_dim >= 1 (the env's task_distribution.param_dim)")
        self.n_tasks, self.task_param_dim = int(n_tasks), int(task_param_dim)
        if reward_target == "auto":
            reward_target = default_reward_target(reward_input)
        self.task_loss, self.reward_input, self.reward_target = task_loss, reward_input, reward_target
        self.actor_dist, self.actor_layers = actor_dist, int(actor_layers)
        self.deter_size, self.stoch_size, self.hidden_size, self.cnn_depth = deter_size, stoch_size, hidden_size, cnn_depth
        self.task_head_hidden, self.task_embed_dim = task_head_hidden, task_embed_dim
        self.embed_size = embed_size
        self.compile_rollouts = bool(compile)  # not `self.compile`: that is nn.Module.compile
        self.world_model_kwargs, self.behavior_kwargs = world_model_kwargs, behavior_kwargs
        self.reward_feedback_grad = bool(reward_feedback_grad)
        self.action_dim = int(np.prod(action_space.shape))
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        feat_dim = self.deter_size + self.stoch_size
        head = None
        if self.task_loss is not None:
            out_dim = {"ce": self.n_tasks, "sc": self.task_embed_dim, "param": self.task_param_dim}[self.task_loss]
            head = TaskHead(feat_dim, out_dim, hidden=self.task_head_hidden or self.hidden_size)
        self.world_model = WorldModel(
            self.observation_space,  # type: ignore[arg-type]
            self.action_dim,
            deter_size=self.deter_size,
            stoch_size=self.stoch_size,
            hidden_size=self.hidden_size,
            cnn_depth=self.cnn_depth,
            reward_input=self.reward_input,  # type: ignore[arg-type]
            task_head=head,
            embed_size=self.embed_size,
            reward_target=self.reward_target,  # type: ignore[arg-type]
            compile=self.compile_rollouts,
            loss_config=self.world_model_kwargs,
        )
        self.behavior = Behavior(
            feat_dim, self.action_dim, self.hidden_size, self.actor_layers, self.actor_dist, self.behavior_kwargs,
            self.optimizer_class, self.optimizer_kwargs, self.reward_feedback_grad,
        )  # fmt: skip
        self.wm_optimizer = make_optimizer(self.optimizer_class, self.world_model.parameters(), lr_schedule(1), self.optimizer_kwargs)
        # SB3 code that looks for `policy.optimizer` (e.g. learning-rate logging) finds the world model's.
        self.optimizer = self.wm_optimizer

    @property
    def actor(self) -> Actor:
        """The behaviour learner's actor (what :meth:`predict` acts with)."""
        return self.behavior.actor

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("normalize_images", None)  # fixed to False here, not an argument: TADPolicy.load() must accept data
        data.update(
            n_tasks=self.n_tasks,
            task_param_dim=self.task_param_dim,
            task_loss=self.task_loss,
            reward_input=self.reward_input,
            reward_target=self.reward_target,
            actor_dist=self.actor_dist,
            actor_layers=self.actor_layers,
            deter_size=self.deter_size,
            stoch_size=self.stoch_size,
            hidden_size=self.hidden_size,
            cnn_depth=self.cnn_depth,
            embed_size=self.embed_size,
            task_head_hidden=self.task_head_hidden,
            task_embed_dim=self.task_embed_dim,
            world_model_kwargs=config_dict(self.world_model.loss_config),
            behavior_kwargs=config_dict(self.behavior.config),
            reward_feedback_grad=self.reward_feedback_grad,
            compile=self.compile_rollouts,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            lr_schedule=self._dummy_schedule,
        )
        return data

    @classmethod
    def load(cls, path: Any, device: th.device | str = "auto") -> TADPolicy:  # type: ignore[override]
        """SB3's ``BasePolicy.load``; files saved with the flat behaviour arguments load too (:mod:`sb3_tad.legacy`)."""
        saved = th.load(path, map_location=get_device(device), weights_only=False)
        model = cls(**upgrade_policy_data(saved["data"]))
        model.load_state_dict(saved["state_dict"])
        return model.to(get_device(device))

    # ------------------------------------------------------------------ recurrent acting
    def initial_state(self, n_envs: int) -> RecurrentState:
        """Zeros: the state at an episode start."""
        z = np.zeros
        return RecurrentState(
            z((n_envs, self.deter_size), np.float32),
            z((n_envs, self.stoch_size), np.float32),
            z((n_envs, self.action_dim), np.float32),
            z((n_envs, 1), np.float32),
        )

    def _check_obs(self, observation: Any) -> None:
        if not isinstance(observation, dict) or REWARD_KEY not in observation:
            got = sorted(observation) if isinstance(observation, dict) else type(observation).__name__
            raise ValueError(
                f"TAD's policy needs a Dict observation with the previous reward under {REWARD_KEY!r}, got {got}; "
                "wrap evaluation envs with tad_envs.wrappers.RewardObservationWrapper (as TAD wraps its training env), "
                "or make them in one call with sb3_tad.experiments.evaluation.make_eval_env(env_id, split, model, task_id=...)"
            )

    def _obs_plan(self) -> tuple[tuple[str, spaces.Space, bool, tuple[int, ...]], ...]:
        """Per observation key: its space, whether it is an image, its shape (static; built once)."""
        plan = self.__dict__.get("_obs_plan_cache")
        space = self.observation_space
        if plan is None or plan[0] is not space:
            keys = tuple((k, sub, is_image_space(sub), tuple(sub.shape)) for k, sub in space.spaces.items())  # type: ignore[attr-defined]
            plan = (space, keys)
            self.__dict__["_obs_plan_cache"] = plan
        return plan[1]

    def _obs_tensors(self, observation: dict[str, np.ndarray], device: th.device) -> tuple[dict[str, th.Tensor], bool]:
        """SB3's ``obs_to_tensor`` without its deep copy of the whole dict (acting calls this every env step).

        Only the observation space's keys are converted; shapes are checked by SB3's ``is_vectorized_observation``
        (its Box check, called directly, for Box keys).
        """
        tensors: dict[str, th.Tensor] = {}
        vectorized = False
        for key, space, image, shape in self._obs_plan():
            if key not in observation:
                raise ValueError(f"the observation has no key {key!r} (keys: {sorted(observation)}); expected {sorted(self.observation_space.spaces)}")  # type: ignore[attr-defined]
            value = observation[key]
            value = maybe_transpose(value, space) if image else np.asarray(value)
            if type(space) is spaces.Box:
                vectorized = is_vectorized_box_observation(value, space) or vectorized
            else:
                vectorized = is_vectorized_observation(value, space) or vectorized
            # ascontiguousarray: rendered frames can have negative strides, which torch refuses (SB3 deep-copies)
            value = np.ascontiguousarray(value.reshape((-1, *shape)))
            if device.type == "cpu" and value.flags.writeable and value.dtype.kind in "fiub":
                tensors[key] = th.from_numpy(value)  # shared, not copied: nothing below writes into it
            else:
                tensors[key] = th.as_tensor(value, device=device)
        return tensors, vectorized

    @staticmethod
    def _state_tensor(x: Any, device: th.device) -> th.Tensor:
        """A float32 state array as a tensor; the usual case (a float32 array returned by ``step``) is shared, not
        copied: ``step`` never writes into the state it is given."""
        if device.type == "cpu" and type(x) is np.ndarray and x.dtype == np.float32 and x.flags.c_contiguous and x.flags.writeable:
            return th.from_numpy(x)  # no copy and no dtype/device dispatch, unlike th.as_tensor
        return th.as_tensor(x, dtype=th.float32, device=device)

    @th.inference_mode()
    def step(
        self,
        observation: dict[str, np.ndarray],
        state: RecurrentState | None,
        episode_start: np.ndarray | None,
        deterministic: bool,
    ) -> tuple[np.ndarray, RecurrentState, bool]:
        """One filtering step and an action in ``[-1, 1]``.

        :return: the scaled action ``(n, A)``, the next state (its action slot holds that action) and whether the
            observation was batched
        """
        self._check_obs(observation)
        # BasePolicy.device walks the module tree per call; a chain of dict reads does not
        device = self._modules["world_model"]._modules["rssm"]._modules["gru"]._parameters["weight_hh"].device
        obs, vectorized = self._obs_tensors(observation, device)
        n = obs[REWARD_KEY].shape[0]
        if state is None:
            state = self.initial_state(n)
        if len(state) != 4 or state[0].shape != (n, self.deter_size):
            raise ValueError(
                f"state must be the RecurrentState (deter, stoch, prev_action, prev_reward) returned by predict() for {n} env(s); "
                f"got {len(state)} arrays, the first of shape {getattr(state[0], 'shape', None)}"
            )
        to_tensor = self._state_tensor
        deter, stoch = to_tensor(state[0], device), to_tensor(state[1], device)
        prev_action, prev_reward = to_tensor(state[2], device), to_tensor(state[3], device)
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=np.float32).reshape(n, 1)
            if starts.any():  # most steps start nothing: skip the four multiplications
                keep = 1.0 - th.as_tensor(starts, device=device)
                deter, stoch, prev_action, prev_reward = deter * keep, stoch * keep, prev_action * keep, prev_reward * keep

        reward_now = obs[REWARD_KEY].float().reshape(n, 1)
        deter, stoch, action = self._filter_and_act(obs, deter, stoch, prev_action, prev_reward, reward_now, deterministic)
        action_np = action.numpy(force=True)
        # the reward tensor may share memory with the caller's observation (no deep copy): copy it into the state
        new_state = RecurrentState(deter.numpy(force=True), stoch.numpy(force=True), action_np, reward_now.numpy(force=True).copy())
        return action_np, new_state, vectorized

    def _filter_step(
        self, obs: dict[str, th.Tensor], deter: th.Tensor, stoch: th.Tensor, prev_action: th.Tensor,
        prev_reward: th.Tensor, reward_now: th.Tensor, noise: th.Tensor | None,
    ) -> tuple[th.Tensor, th.Tensor]:  # fmt: skip
        """``h_t``, ``s_t`` after one :meth:`sb3_tad.rssm.RSSM.obs_step` on ``obs`` (``noise`` None: the posterior mean)."""
        wm = self._modules["world_model"]
        rssm = wm._modules["rssm"]
        # the reward this step's latent reads (RSSM.latent_rewards): the previous call's with lag 1, else the latest
        latent_reward = prev_reward if rssm.reward_lag else reward_now
        embed = wm._modules["encoder"].forward(obs, (deter.shape[0],))  # forward: no hooks are registered on the encoder
        deter, stoch, _, _ = rssm.obs_step(deter, stoch, prev_action, latent_reward, embed, noise)
        return deter, stoch

    def _filter_and_act(
        self,
        obs: dict[str, th.Tensor],
        deter: th.Tensor,
        stoch: th.Tensor,
        prev_action: th.Tensor,
        prev_reward: th.Tensor,
        reward_now: th.Tensor,
        deterministic: bool,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``h_t``, ``s_t`` (:meth:`_filter_step`) and the action (``Actor.act``)."""
        noise = None if deterministic else th.randn(deter.shape[0], self.stoch_size, device=deter.device)
        deter, stoch = self._filter_step(obs, deter, stoch, prev_action, prev_reward, reward_now, noise)
        feat = th.cat([deter, stoch], -1)
        actor = self._modules["behavior"]._modules["actor"]
        return deter, stoch, (actor.mode(feat) if deterministic else actor.act(feat))

    def _unscale(self, scaled: np.ndarray) -> np.ndarray:
        """SB3's ``unscale_action`` (``low + 0.5 (a + 1) (high - low)``, bit for bit) with cached bounds."""
        bounds = self.__dict__.get("_action_bounds")
        space = self.action_space
        if bounds is None or bounds[0] is not space:
            # 0.5 * (a + 1) * r == (a + 1) * (0.5 * r) exactly: scaling by 0.5 is exact in floating point
            bounds = (space, space.low, 0.5 * (space.high - space.low))  # type: ignore[attr-defined]
            self.__dict__["_action_bounds"] = bounds
        return bounds[1] + (scaled + 1.0) * bounds[2]

    def predict(  # type: ignore[override]
        self,
        observation: dict[str, np.ndarray],
        state: RecurrentState | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, RecurrentState]:
        """Action (in the env's bounds) and the next recurrent state; see the module docstring for ``state``."""
        if self.training:  # train(False) walks every submodule: only do it when the mode actually changes
            self.set_training_mode(False)
        scaled, state, vectorized = self.step(observation, state, episode_start, deterministic)
        actions = self._unscale(scaled).reshape((-1, *self.action_space.shape))  # type: ignore[misc]
        if not vectorized:
            actions = actions.squeeze(axis=0)
        return actions, state

    def _predict(self, observation: Any, deterministic: bool = False) -> th.Tensor:
        raise NotImplementedError("TADPolicy is recurrent: use predict(obs, state, episode_start, deterministic)")

    def forward(self, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError("TADPolicy is recurrent: use predict(obs, state, episode_start, deterministic)")
