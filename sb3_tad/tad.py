"""Task Aware Dreamer (TAD) as an SB3 off-policy algorithm, with Dreamer and "Dreamer w/ r" as flag variants.

One update (CleanRL-style, see :meth:`TAD.train`):

1. sample ``batch_size`` sequences of ``seq_len`` rows, balanced over training tasks (the paper's M buffers);
2. world model: reconstruction + reward + continue + KL (free nats; ``world_model_kwargs``) + the
   weighted task term (``task_loss``, ``task_loss_kwargs``);
3. behaviour (:class:`sb3_tad.behavior.Behavior`, ``behavior_kwargs``): imagine ``imagination_horizon`` steps with
   the actor from ``imagination_batch`` random posterior states; the actor maximises lambda-returns by
   backpropagating through the dynamics, the critic regresses them.

Defaults, chosen for a 2-core CPU and for one setting across the suite (per-step rewards about -3..+10):

* sizes 128 deter / 32 stoch / 128 hidden (dreamer-pytorch: 200/30/200), batch 16 x 32, horizon 15 from 256
  random posterior states, one update per 5 env steps (costs: ``benchmarks/README.md``);
* scale robustness from DreamerV3: symlog vector inputs, symlog reward and critic regression, percentile return
  normalisation (5th-95th, EMA 0.99, ``max(1, S)``), KL balancing 0.8 with 1 free nat on the posterior side (chosen
  on the learning ladder over the authors' plain KL with 3 free nats);
* learning rates 6e-4 (world model, Dreamer), 2e-4 (actor), 3e-4 (critic), Adam eps 1e-5, clip 100;
* the continue head sets imagined discounts only once a true termination has been stored (the suite's ids
  only truncate; an imperfect continue head would let negative-reward tasks "gain" from predicted endings);
* exploration: actions sampled from the actor; SB3's ``action_noise`` adds noise on top (dreamer-pytorch's Gaussian
  collection noise is ``action_noise=NormalActionNoise(0, 0.3)``; rl-zoo: ``noise_type: normal``, ``noise_std``).
"""

from __future__ import annotations

import difflib
import time
import warnings
from collections import defaultdict
from collections.abc import Mapping
from typing import Any, Callable, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.vec_env import VecEnv

from sb3_tad.behavior import BehaviorConfig, NonFiniteLossError, check_finite
from sb3_tad.buffers import TaskSequenceReplayBuffer
from sb3_tad.checkpoints import AtomicCheckpointMixin, saved_settings
from sb3_tad.config import check_choice, check_positive_int, config_dict
from sb3_tad.legacy import LegacyCheckpointMixin
from sb3_tad.policies import TADPolicy
from sb3_tad.task_env import _env_id, check_same_tasks, check_task_labels, step_labels, task_signature, wrap_env
from sb3_tad.task_losses import TASK_LOSS_KINDS, TaskLossConfig, task_term
from sb3_tad.world_model import WorldModelLossConfig, default_reward_target, observation_layout
from tad_envs.wrappers import VecRewardObservation

__all__ = ["TAD", "Dreamer", "DreamerWithReward", "VecRewardObservation", "task_signature"]

SelfTAD = TypeVar("SelfTAD", bound="TAD")

# The setting groups a checkpoint saves resolved (every field): load merges given ones into them.
_RESOLVED_GROUPS = ("world_model_kwargs", "behavior_kwargs")
_THREADS_LOGGED = False  # the torch thread count is printed once per process (verbose >= 1)


class TAD(LegacyCheckpointMixin, AtomicCheckpointMixin, OffPolicyAlgorithm):
    """Task Aware Dreamer: a reward-informed Dreamer whose latent is trained to recognise the task.

    Variants are flags: ``task_loss`` (``"ce"`` TAD-CE, ``"sc"`` TAD-SC, ``"param"`` TAD-Continuous, ``None``)
    and ``reward_input`` (``"gru"`` the paper's Eq. 5, ``"posterior"`` the authors' code, ``None``); ``None`` turns
    either off. :class:`Dreamer` and :class:`DreamerWithReward` are this class with other defaults. Settings are
    grouped SB3-style: network shape (and ``reward_target``) in ``policy_kwargs``, the world-model loss in
    ``world_model_kwargs``, the task term in ``task_loss_kwargs``, behaviour learning in ``behavior_kwargs``; each
    group is a dict (or its dataclass) validated by the unit that reads it, and an unknown key raises ``ValueError``.

    :param policy: ``"MultiInputPolicy"`` (aliases ``"MlpPolicy"``, ``"CnnPolicy"``; the encoder follows the
        observation space) or a policy class. An env id as the only argument (``TAD("TadCheetahSpeed-v0")``) works too.
    :param env: env id, gymnasium env or VecEnv (``n_envs >= 1``); the previous-reward wrapper is added when missing
    :param learning_rate: world-model learning rate (or schedule)
    :param buffer_size: replay rows in total (split evenly over the envs)
    :param learning_starts: random-action steps before the first update
    :param batch_size: sequences per update (spread evenly over training tasks)
    :param seq_len: rows per sequence
    :param tau: EMA rate of the slow target critic per update
    :param gamma: discount of imagined returns
    :param train_freq: update every ``train_freq`` env steps (SB3 semantics, int or ``(n, "step"|"episode")``)
    :param gradient_steps: updates per ``train_freq`` (``-1``: as many as env steps collected)
    :param task_loss: task term kind: ``"ce"``, ``"sc"``, ``"param"`` or ``None`` (no task term)
    :param reward_input: ``"gru"``, ``"posterior"`` or ``None``: the route by which the latent reads rewards
        (:mod:`sb3_tad.rssm`; ``None``: it reads none). The default, ``"posterior"`` with the reward timing
        ``"next"``, was chosen on the learning ladder (``benchmarks/ladder.py``; the README's table of defaults)
    :param grad_clip: gradient-norm clip of the world model's, the actor's and the critic's optimisers
    :param world_model_kwargs: the world-model loss (:class:`sb3_tad.world_model.WorldModelLossConfig`):
        ``free_nats``, ``kl_balance``, ``kl_scale``, ``kl_form``, ``reward_scale``, ``continue_scale``
    :param task_loss_kwargs: the task term (:class:`sb3_tad.task_losses.TaskLossConfig`): ``weight``,
        ``sc_temperature``, ``sc_positives``, and ``n_tasks`` / ``task_param_dim`` where the env has no
        ``task_distribution`` to infer them from
    :param behavior_kwargs: behaviour learning (:class:`sb3_tad.behavior.BehaviorConfig`): ``actor_lr``,
        ``critic_lr``, ``actor_entropy``, ``target_entropy``, ``entropy_lr``, ``lambda_``, ``imagination_horizon``,
        ``imagination_batch``
    :param action_noise: SB3 action noise added while collecting (in ``[-1, 1]`` units), e.g.
        ``NormalActionNoise(np.zeros(action_dim), 0.3 * np.ones(action_dim))``
    :param replay_buffer_kwargs: extra arguments of :class:`sb3_tad.buffers.TaskSequenceReplayBuffer`
    :param policy_kwargs: :class:`sb3_tad.policies.TADPolicy` arguments (``deter_size``, ``stoch_size``,
        ``hidden_size``, ``cnn_depth``, ``reward_target``, ``actor_dist``, ``actor_layers``, ``task_head_hidden``,
        ``task_embed_dim``, ``compile`` (default False: ``torch.compile`` of the training rollouts;
        ``SB3_TAD_COMPILE=1``/``0`` overrides it), ...)
    :param stats_window_size: episodes averaged in ``rollout/`` logs
    :param tensorboard_log: tensorboard log folder
    :param verbose: 0, 1 or 2
    :param seed: seed of python, numpy, torch, the env and the action space
    :param device: torch device
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MultiInputPolicy": TADPolicy,
        "MlpPolicy": TADPolicy,
        "CnnPolicy": TADPolicy,
        "TADPolicy": TADPolicy,
    }
    policy: TADPolicy
    replay_buffer: TaskSequenceReplayBuffer

    def __init__(
        self,
        policy: str | type[TADPolicy] = "MultiInputPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 6e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = 16,
        seq_len: int = 32,
        tau: float = 0.02,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 5,
        gradient_steps: int = 1,
        task_loss: str | None = "ce",
        reward_input: str | None = "posterior",
        grad_clip: float = 100.0,
        world_model_kwargs: dict[str, Any] | WorldModelLossConfig | None = None,
        task_loss_kwargs: dict[str, Any] | TaskLossConfig | None = None,
        behavior_kwargs: dict[str, Any] | BehaviorConfig | None = None,
        action_noise: ActionNoise | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        # `TAD("TadCheetahSpeed-v0")`: a registered env id in the policy slot, no env.
        if env is None and isinstance(policy, str) and policy not in self.policy_aliases and policy in gym.registry:
            policy, env = "MultiInputPolicy", policy
        if isinstance(policy, str):
            # Resolve the alias here: SB3 refuses the names "MlpPolicy"/"CnnPolicy" on Dict spaces, but TAD's
            # single policy picks its encoders from the (always Dict) observation space.
            policy = self._get_policy_from_name(policy)
        check_choice("task_loss", task_loss, TASK_LOSS_KINDS)
        check_positive_int("seq_len", seq_len)
        check_positive_int("batch_size", batch_size)
        # reward_input is validated by the RSSM
        self.task_loss_config = TaskLossConfig.build(task_loss_kwargs)
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=TaskSequenceReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            support_multi_env=True,
            sde_support=False,
            supported_action_spaces=None,  # checked below with a clearer message
        )
        self.seq_len = int(seq_len)
        self.task_loss = task_loss
        self.reward_input = reward_input
        # Saved explicitly, so that a checkpoint keeps its timing if the route's default ever changes.
        if self.policy_kwargs.get("reward_target", "auto") == "auto":
            self.policy_kwargs = {**self.policy_kwargs, "reward_target": default_reward_target(reward_input)}
        self.grad_clip = grad_clip
        # Saved resolved (every field), so that a checkpoint keeps its settings if a default ever changes.
        self.world_model_kwargs = config_dict(WorldModelLossConfig.build(world_model_kwargs))
        self.task_loss_kwargs = task_loss_kwargs or {}
        self.behavior_kwargs = config_dict(BehaviorConfig.build(behavior_kwargs))
        # resolved from task_loss_kwargs or the env's task distribution (_check_env)
        self.n_tasks = self.task_loss_config.n_tasks
        self.task_param_dim = self.task_loss_config.task_param_dim
        self._last_state: tuple[np.ndarray, ...] | None = None
        self._seen_terminal = False  # whether replay holds a true termination (then imagination uses the continue head)
        # Profilers' hook: called with "world_model" before each update's model step, then by Behavior.update with
        # "actor", "critic" and "end" (benchmarks/throughput.py times and counts FLOPs between the marks).
        self.update_probe: Callable[[str], None] | None = None

        if self.env is not None:
            self._check_env(self.env)
        if _init_setup_model:
            self._setup_model()

    def _get_policy_from_name(self, policy_name: str) -> type[BasePolicy]:
        """SB3's alias lookup; a name that is neither an alias nor a registered env id gets a "did you mean"."""
        if policy_name in self.policy_aliases:
            return self.policy_aliases[policy_name]
        close = difflib.get_close_matches(policy_name, [*self.policy_aliases, *gym.registry], n=3, cutoff=0.6)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise ValueError(
            f"{policy_name!r} is neither a policy of {type(self).__name__} ({', '.join(self.policy_aliases)}) nor a "
            f"registered gymnasium env id{hint} (`import tad_envs` registers the suite's ids)"
        )

    # ------------------------------------------------------------------ env handling
    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        """SB3's wrapping, plus the previous-reward observation when the env lacks it (:func:`wrap_env`)."""
        return wrap_env(env, verbose, monitor_wrapper)

    def _check_env(self, env: VecEnv) -> None:
        if not isinstance(self.action_space, spaces.Box):
            raise TypeError(
                f"{type(self).__name__} supports only continuous (Box) action spaces, got {self.action_space}: the actor "
                "is trained by backpropagating returns through the learned dynamics, which needs continuous actions"
            )
        observation_layout(self.observation_space)  # raises on spaces the world model cannot encode
        self.n_tasks, self.task_param_dim, dist = check_task_labels(env, self.task_loss, self.n_tasks, self.task_param_dim)
        self._env_id = _env_id(env)
        self._task_signature = task_signature(dist)

    def _setup_model(self) -> None:
        self._upgrade_legacy_attributes()  # a checkpoint from before the grouped settings (sb3_tad.legacy)
        self.task_loss_config = TaskLossConfig.build(self.task_loss_kwargs)
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        assert self.n_tasks is not None and self.task_param_dim is not None, "n_tasks is set when an env is given"
        buffer_kwargs = dict(self.replay_buffer_kwargs)
        buffer_kwargs.setdefault("n_tasks", self.n_tasks)
        # Only TAD-Continuous reads task vectors; other variants need not find them in infos.
        buffer_kwargs.setdefault("task_param_dim", self.task_param_dim if self.task_loss == "param" else 0)
        self.replay_buffer = TaskSequenceReplayBuffer(
            self.buffer_size,
            self.observation_space,
            self.action_space,
            device=self.device,
            n_envs=self.n_envs,
            optimize_memory_usage=False,
            **buffer_kwargs,
        )
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space,
            self.action_space,
            self.lr_schedule,
            n_tasks=self.n_tasks,
            task_param_dim=self.task_param_dim,
            task_loss=self.task_loss,
            reward_input=self.reward_input,
            world_model_kwargs=self.world_model_kwargs,
            behavior_kwargs=self.behavior_kwargs,
            **self.policy_kwargs,
        )
        self.policy = self.policy.to(self.device)
        self._convert_train_freq()

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_last_state", "update_probe", "task_loss_config"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        optimizers = [f"policy.behavior.{name}" for name in self.policy.behavior.optimizers()]
        return ["policy", "policy.wm_optimizer", *optimizers], []

    @property
    def log_entropy_coef(self) -> th.nn.Parameter | None:
        """The learned entropy coefficient's log (``policy.behavior.log_entropy_coef``), None for a fixed weight."""
        return self.policy.behavior.log_entropy_coef

    @classmethod
    def load(cls, path: Any, env: GymEnv | None = None, *args: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        """SB3's ``load``; with ``env``, also check that it has the task distribution the checkpoint trained on.

        Checkpoints store the training env's id and :func:`task_signature` (its training tasks); an ``env`` whose
        training tasks differ (another distribution with the same shapes, or other parameters) raises
        ``ValueError``. Checkpoints saved before the signature existed load without the check.

        ``world_model_kwargs`` / ``behavior_kwargs`` given here change only the keys they name: the checkpoint's
        other settings stay (rl_zoo3 resumes a run with its YAML's groups as ``load`` arguments). Other arguments
        replace the saved attribute, as in SB3.
        """
        saved = saved_settings(path, _RESOLVED_GROUPS)
        for group in _RESOLVED_GROUPS:
            if kwargs.get(group) is not None and group in saved:
                given = kwargs[group]
                kwargs[group] = {**saved[group], **(dict(given) if isinstance(given, Mapping) else config_dict(given))}
        model = super().load(path, env, *args, **kwargs)
        check_same_tasks(path, model)
        return model

    # ------------------------------------------------------------------ collection
    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ):
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        global _THREADS_LOGGED
        if self.verbose >= 1 and not _THREADS_LOGGED:
            _THREADS_LOGGED = True
            print(
                f"{type(self).__name__}: torch uses {th.get_num_threads()} CPU thread(s); torch.set_num_threads(n) (or "
                "OMP_NUM_THREADS=n before Python starts) changes it. On a CPU shared with other processes 1 thread is "
                "much faster (benchmarks/README.md, 'Torch threads'); the zoo launcher uses --num-threads 1."
            )
        if self._total_timesteps <= self.learning_starts:
            warnings.warn(
                f"{type(self).__name__}.learn trains nothing: the run ends at step {self._total_timesteps}, but updates "
                f"start only after learning_starts={self.learning_starts} random-action steps, so it makes no update "
                "(at most one where collection rounds up to train_freq); raise total_timesteps (zoo: -n) above "
                "learning_starts or lower learning_starts",
                stacklevel=4,  # the caller of learn()
            )
        if self._last_state is None or self._last_state[0].shape[0] != self.n_envs:
            self._last_state = self.policy.initial_state(self.n_envs)
            self._last_episode_starts = np.ones(self.n_envs, dtype=bool)
        return out

    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Filter the latent with the new observation, then act: random while warming up, else the sampled actor.

        The latent is filtered during warm-up too, with the random action written into the recurrent state, so it is
        consistent when the actor takes over mid-episode.
        """
        assert self._last_obs is not None, "self._last_obs was not set"
        scaled, state, _ = self.policy.step(
            self._last_obs, self._last_state, self._last_episode_starts, deterministic=False  # type: ignore[arg-type]
        )
        if not np.all(np.isfinite(scaled)):
            raise RuntimeError(
                f"{type(self).__name__}'s policy produced a non-finite action at step {self.num_timesteps}; "
                "check the env's observations and rewards for inf/nan"
            )
        if self.num_timesteps < learning_starts:
            scaled = self.policy.scale_action(np.array([self.action_space.sample() for _ in range(n_envs)]))
        if action_noise is not None:
            scaled = scaled + action_noise()
        scaled = np.clip(scaled, -1.0, 1.0).astype(np.float32).reshape(n_envs, -1)
        self._last_state = state._replace(prev_action=scaled)
        return self.policy.unscale_action(scaled), scaled

    def _store_transition(
        self,
        replay_buffer: TaskSequenceReplayBuffer,  # type: ignore[override]
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        infos = step_labels(infos, self.task_loss, self.replay_buffer.n_tasks)
        for done, info in zip(dones, infos):
            if done and not info.get("TimeLimit.truncated", False):
                self._seen_terminal = True
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)  # type: ignore[arg-type]
        self._last_episode_starts = np.asarray(dones, dtype=bool).copy()

    # ------------------------------------------------------------------ training
    def train(self, gradient_steps: int, batch_size: int) -> None:
        """``gradient_steps`` updates of the world model, then the actor and critic in imagination."""
        if int(self.replay_buffer.valid_starts_per_task(self.seq_len).sum()) == 0:
            return  # no env stream holds a whole sequence yet
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.wm_optimizer)
        logs: dict[str, list[float]] = defaultdict(list)
        probe = self.update_probe
        settings = self.policy.behavior.imagination_settings(self.gamma, self.tau, self.grad_clip, self._seen_terminal)
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, self.seq_len)
            if probe is not None:
                probe("world_model")
            try:
                t0 = time.perf_counter()
                start_feat, start_reward = self._train_world_model(data, logs)
                logs["world_model_s"].append(time.perf_counter() - t0)
                metrics = self.policy.behavior.update(self.policy.world_model, start_feat, start_reward, settings, probe)
            except NonFiniteLossError as error:
                raise RuntimeError(
                    f"{type(self).__name__} {error} at update {self._n_updates}; lower the learning rates or check the "
                    "env's observations and rewards"
                ) from error
            for key, value in metrics.items():
                logs[key].append(value)
            self._n_updates += 1
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, values in logs.items():
            self.logger.record(f"train/{key}", float(np.mean(values)))

    def _train_world_model(self, data: Any, logs: dict[str, list[float]]) -> tuple[th.Tensor, th.Tensor]:
        """One world-model step; returns the detached posterior features and their rewards (imagination starts)."""
        policy = self.policy
        wm = policy.world_model
        out = wm.loss(
            data.observations,
            data.actions,
            data.rewards,
            data.is_first,
            data.is_terminal,
        )
        feat = wm.features(out.states.deter, out.states.stoch)
        terms = dict(out.terms)
        total = out.total
        if self.task_loss is not None:
            assert wm.task_head is not None
            cfg = self.task_loss_config
            t_loss, t_metrics = task_term(
                self.task_loss, wm.task_head(feat), data.task_id, data.task_params, temperature=cfg.sc_temperature,
                positives=cfg.sc_positives,
            )
            terms["task"] = t_loss
            total = total + cfg.weight * t_loss
            if "task_accuracy" in t_metrics:
                logs["task_accuracy"].append(t_metrics["task_accuracy"])
        terms["world_model"] = total
        check_finite("world-model", terms)

        policy.wm_optimizer.zero_grad(set_to_none=True)
        total.backward()
        th.nn.utils.clip_grad_norm_(wm.parameters(), self.grad_clip)
        policy.wm_optimizer.step()

        logs["world_model_loss"].append(float(total.detach()))
        logs["recon_loss"].append(float(terms["recon"].detach()))
        logs["reward_loss"].append(float(terms["reward"].detach()))
        logs["continue_loss"].append(float(terms["continue"].detach()))
        logs["kl_loss"].append(float(terms["kl"].detach()))
        logs["kl"].append(out.metrics["kl"])
        logs["task_loss"].append(float(terms["task"].detach()) if "task" in terms else 0.0)
        return feat.detach().reshape(-1, feat.shape[-1]), data.rewards.reshape(-1).float()

    def learn(
        self: SelfTAD,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfTAD:
        """SB3's ``learn``; the tensorboard run is named after the class (``TAD``, ``Dreamer``, ...) by default."""
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )


class Dreamer(TAD):
    """Dreamer: :class:`TAD` without the task term and without reward input (the reward is only a target).

    Takes every :class:`TAD` argument; only the defaults of ``task_loss`` and ``reward_input`` differ.
    """

    def __init__(self, policy: str | type[TADPolicy] = "MultiInputPolicy", env: GymEnv | str | None = None, task_loss: str | None = None, reward_input: str | None = None, **kwargs: Any) -> None:
        super().__init__(policy, env, task_loss=task_loss, reward_input=reward_input, **kwargs)


class DreamerWithReward(TAD):
    """"Dreamer w/ r": the previous reward into the GRU (the paper's Eq. 5), no task term.

    Takes every :class:`TAD` argument; only the defaults of ``task_loss`` and ``reward_input`` differ.
    """

    def __init__(self, policy: str | type[TADPolicy] = "MultiInputPolicy", env: GymEnv | str | None = None, task_loss: str | None = None, reward_input: str | None = "gru", **kwargs: Any) -> None:
        super().__init__(policy, env, task_loss=task_loss, reward_input=reward_input, **kwargs)
