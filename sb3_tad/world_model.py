"""The reward-informed world model: encoder, RSSM, decoder, reward/continue/task heads, its loss and imagination.

Row convention (DreamerV3, shared with :mod:`sb3_tad.buffers`): row ``t`` of a sequence holds
``(o_t, a_{t-1}, r_{t-1})`` where ``r_{t-1}`` is the reward received on arriving at ``o_t``
(``rewards[:, t]``) and ``a_{t-1}`` the action that led there; both are zero at ``is_first``.

Reward input (``reward_input``: ``"gru"``, ``"posterior"`` or ``None``), the route by which the latent reads
rewards, is the RSSM's (:mod:`sb3_tad.rssm`).

Reward timing (``reward_target``), the same for both routes; the reward head never sees its own target:

* ``"arrival"`` -- the latent at row ``t`` reads ``rewards[:, t - 1]`` (one row back); the head at row ``t``
  predicts ``rewards[:, t]``, the reward of arriving at ``o_t`` (dreamer-pytorch's and DreamerV3's alignment);
* ``"next"`` -- the latent at row ``t`` reads ``rewards[:, t]``, the reward that arrives with ``o_t`` (the paper's
  Eq. 5 indexing, ``r_{t-1} = R(s_{t-1}, a_{t-1})`` into ``h_t``); the head at row ``t`` predicts
  ``rewards[:, t + 1]``, the reward of the next transition (the authors' ``use_paper_reward``); the last row of a
  sequence, and a row whose successor starts an episode, have no target.

With ``"arrival"`` the policy acts on the reward one step late; with ``"next"`` it acts on the latest reward but the
head predicts a reward whose action it has not seen yet (the data policy's next action).

In imagination (:meth:`WorldModel.imagine`) the ``"gru"`` route feeds the GRU the head's own predictions, detached
by default (``feedback_grad``): the returns keep the predictions' gradient, but the actor cannot steer the latent
through the reward it makes the model predict (``benchmarks/behavior_probe.py`` measures what the open path does).

Layout: network blocks in :mod:`sb3_tad.nets`, encoders/decoders in :mod:`sb3_tad.encoders`, the RSSM in
:mod:`sb3_tad.rssm`; their public names are re-exported here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Callable, Literal, NamedTuple

import torch as th
from gymnasium import spaces
from torch import nn
from torch.nn import functional as F

from sb3_tad.config import build_config, check_choice, check_number
from sb3_tad.encoders import ConvDecoder, ConvEncoder, MultiDecoder, MultiEncoder, ObsLayout, observation_layout
from sb3_tad.nets import COMPILE_ENV, _compiled_call, compile_setting, compiling, elu, gaussian_kl, mlp, run_mlp, symexp, symlog
from sb3_tad.rssm import REWARD_INPUTS, RSSM, RewardInput, RSSMState
from tad_envs.wrappers import ACTION_KEY, REWARD_KEY

__all__ = [
    "ACTION_KEY", "COMPILE_ENV", "REWARD_INPUTS", "REWARD_KEY", "REWARD_TARGETS", "RSSM", "ConvDecoder", "ConvEncoder",
    "Imagination", "MultiDecoder", "MultiEncoder", "ObsLayout", "RSSMState", "RewardInput", "RewardTarget",
    "WorldModel", "WorldModelLossConfig", "WorldModelLosses", "compile_setting", "elu", "gaussian_kl", "mlp",
    "observation_layout", "run_mlp", "symexp", "symlog",
]  # fmt: skip

RewardTarget = Literal["arrival", "next"]
REWARD_TARGETS = ("arrival", "next")


def default_reward_target(reward_input: str | None) -> RewardTarget:
    """The reward timing that goes with a route when none is named (``reward_target="auto"``): ``"next"`` for the
    ``"posterior"`` route (the authors' code: the posterior reads the reward that arrives with ``o_t``, the head
    predicts the next one), ``"arrival"`` otherwise (dreamer-pytorch's and DreamerV3's alignment)."""
    return "next" if reward_input == "posterior" else "arrival"
KL_FORMS = ("balanced", "plain")


@dataclass(frozen=True)
class WorldModelLossConfig:
    """The world-model loss's settings (``world_model_kwargs`` of :class:`sb3_tad.TAD`; see :meth:`WorldModel.loss`).

    :param free_nats: floor, per step, of the KL: with ``kl_form="plain"`` of the whole KL (no gradient below it),
        with ``"balanced"`` of the term that regularises the posterior only (the prior's term is not floored)
    :param kl_balance: share of the KL that trains the prior (DreamerV2/V3 balancing, ``kl_form="balanced"``)
    :param kl_scale: KL weight
    :param kl_form: ``"balanced"`` (DreamerV2/V3, above) or ``"plain"``: ``max(KL, free_nats)`` into prior and
        posterior alike, dreamer-pytorch's and the authors' form (they use 3 free nats, unit reconstruction and reward
        weights and a task weight of 0.1-0.5: with this loss's 0.5-weighted reconstruction and reward terms,
        ``kl_scale=0.5`` gives their KL balance). The defaults (balanced, 1 free nat, unit scale) were chosen on the
        learning ladder over the authors' plain form (the README's table of defaults); checkpoints keep the settings
        they were saved with. Under the plain form a step whose KL sits under the floor trains neither prior nor
        posterior (``benchmarks/kl_floor.py`` measures the share)
    :param reward_scale: weight of the reward head's term
    :param continue_scale: weight of the continue head's term
    """

    free_nats: float = 1.0
    kl_balance: float = 0.8
    kl_scale: float = 1.0
    kl_form: str = "balanced"
    reward_scale: float = 1.0
    continue_scale: float = 1.0

    def __post_init__(self) -> None:
        check_choice("kl_form", self.kl_form, KL_FORMS)
        check_number("free_nats", self.free_nats, low=0.0)
        check_number("kl_balance", self.kl_balance, low=0.0, high=1.0)
        for name in ("kl_scale", "reward_scale", "continue_scale"):
            check_number(name, getattr(self, name), low=0.0)

    @classmethod
    def build(cls, value: WorldModelLossConfig | Mapping[str, Any] | None) -> WorldModelLossConfig:
        """From ``world_model_kwargs`` (a dict, an instance or None); unknown keys raise ``ValueError``."""
        return build_config(cls, value, "world_model_kwargs")


class Imagination(NamedTuple):
    """A latent rollout from :meth:`WorldModel.imagine`; ``H`` steps from ``n`` start states.

    ``rewards[k]`` is the reward of arriving at state ``k`` (``rewards[0]``, before the rollout, is not a return
    term), the alignment of :func:`sb3_tad.behavior.lambda_return`.
    """

    feats: th.Tensor  # (H + 1, n, F), feats[0] the start states
    actions: th.Tensor  # (H, n, A), actions[k] taken at state k
    log_probs: th.Tensor  # (H, n)
    rewards: th.Tensor  # (H + 1, n)
    reward_inputs: th.Tensor | None  # (H, n): the reward the GRU read on entering state k + 1 ("gru" only)


class WorldModelLosses(NamedTuple):
    """Per-term scalar losses and the filtered states (for imagination starts)."""

    total: th.Tensor
    terms: dict[str, th.Tensor]
    metrics: dict[str, float]
    states: RSSMState


class WorldModel(nn.Module):
    """Encoder, RSSM, observation decoder, reward head, continue head and (optionally) the task head.

    :param observation_space: a Dict space with the previous reward under ``"prev_reward"``
    :param action_dim: continuous action size
    :param deter_size: GRU state size
    :param stoch_size: Gaussian latent size
    :param hidden_size: width of MLPs (encoder, heads, RSSM layers)
    :param cnn_depth: Dreamer CNN depth multiplier (32 in Dreamer)
    :param reward_input: ``"gru"``, ``"posterior"`` or ``None`` (:mod:`sb3_tad.rssm`)
    :param task_head: the task model ``p(M | h_t, s_t)`` or ``None``
    :param min_std: latent std floor
    :param embed_size: output size of the state-vector encoder (``hidden_size`` when None)
    :param reward_target: ``"arrival"`` or ``"next"``: which reward the head predicts and, one row earlier, which
        reward the latent reads (see the module docstring)
    :param compile: run the training regions through ``torch.compile``, each with its own eager fallback: the
        imagination rollout, the filtering loop and the loss terms of :meth:`loss`, and the behaviour learner's
        returns and critic loss (:meth:`sb3_tad.behavior.Behavior.update`); ``SB3_TAD_COMPILE=1``/``0`` overrides it
        (:func:`compile_setting`)
    :param loss_config: the settings of :meth:`loss` (:class:`WorldModelLossConfig` or its dict)
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_dim: int,
        deter_size: int = 200,
        stoch_size: int = 30,
        hidden_size: int = 200,
        cnn_depth: int = 32,
        reward_input: RewardInput = "gru",
        task_head: nn.Module | None = None,
        min_std: float = 0.1,
        embed_size: int | None = None,
        reward_target: RewardTarget = "arrival",
        compile: bool = False,
        loss_config: WorldModelLossConfig | Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.loss_config = WorldModelLossConfig.build(loss_config)
        # torch.compile the training rollouts (:func:`compile_setting` reads SB3_TAD_COMPILE over this argument)
        self.use_compile = compile_setting(compile)
        if reward_target not in REWARD_TARGETS:
            raise ValueError(f"reward_target must be one of {REWARD_TARGETS}, got {reward_target!r}")
        self.reward_target = reward_target
        if REWARD_KEY not in observation_space.spaces:
            raise ValueError(f"the observation space has no {REWARD_KEY!r} key: wrap the env with RewardObservationWrapper")
        self.encoder = MultiEncoder(observation_space, hidden_size, cnn_depth, embed_size)
        lag = 1 if reward_target == "arrival" else 0
        self.rssm = RSSM(action_dim, self.encoder.out_dim, deter_size, stoch_size, hidden_size, reward_input, min_std, lag)
        self.rssm.use_compile = self.use_compile
        feat = self.rssm.feat_dim
        self.decoder = MultiDecoder(self.encoder, feat, hidden_size, cnn_depth)
        self.reward_head = mlp(feat, 1, hidden_size, 2)
        self.continue_head = mlp(feat, 1, hidden_size, 2)
        self.task_head = task_head

    @property
    def feat_dim(self) -> int:
        return self.rssm.feat_dim

    @staticmethod
    def features(deter: th.Tensor, stoch: th.Tensor) -> th.Tensor:
        return th.cat([deter, stoch], -1)

    def predict_reward(self, feat: th.Tensor) -> th.Tensor:
        """Reward in env units (the head regresses the symlog reward)."""
        return symexp(run_mlp(self.reward_head, feat).squeeze(-1))

    def continue_prob(self, feat: th.Tensor) -> th.Tensor:
        return th.sigmoid(run_mlp(self.continue_head, feat).squeeze(-1))

    def reward_targets(self, rewards: th.Tensor, is_first: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The reward head's target at each row and where it exists, both ``(B, T)`` (see ``reward_target``)."""
        rewards = rewards.float()
        valid = 1.0 - is_first.float()
        if self.reward_target == "arrival":
            return rewards, valid
        target = th.cat([rewards[:, 1:], th.zeros_like(rewards[:, :1])], 1)
        return target, th.cat([valid[:, 1:], th.zeros_like(valid[:, :1])], 1)

    def imagine(
        self,
        deter: th.Tensor,
        stoch: th.Tensor,
        start_reward: th.Tensor,
        actor: Callable[[th.Tensor], tuple[th.Tensor, th.Tensor]],
        horizon: int,
        noise: th.Tensor | None = None,
        feedback_grad: bool = False,
    ) -> Imagination:
        """Roll the prior forward ``horizon`` steps from ``(deter, stoch)``, acting with ``actor(feat)``.

        Gradients flow through the dynamics (and, for ``"gru"`` with ``feedback_grad``, through the fed-back
        predicted rewards) into the actions; freeze the model's parameters (``requires_grad_(False)``) to train an
        actor only. ``feedback_grad=False`` feeds the GRU detached copies of the predictions (the returns keep
        theirs): the actor then cannot steer the latent through the reward it makes the model predict.

        An actor with a ``sample(feat, eps)`` method (:class:`sb3_tad.behavior.Actor`) gets its noise drawn here,
        one ``(n, A)`` draw per step in the order its ``forward`` would draw it, so the rollout is a pure function of
        its inputs: with ``use_compile`` on (:func:`compile_setting`) that function runs through ``torch.compile``.

        :param deter: ``(n, deter_size)`` start states (posterior, usually detached)
        :param stoch: ``(n, stoch_size)``
        :param start_reward: ``(n,)`` the reward of arriving at each start row (``rewards[:, t]`` of replay); with
            ``reward_target="arrival"`` it is what the first imagined step reads
        :param actor: ``feat -> (action, log_prob)`` with shapes ``(n, A)`` and ``(n,)``
        :param horizon: imagined steps ``H >= 1``
        :param noise: ``(H, n, stoch_size)`` standard normal noise of the prior samples (drawn here when None)
        :param feedback_grad: keep the gradient of the rewards fed back to the GRU (``"gru"`` only)
        """
        rssm = self.rssm
        n = deter.shape[0]
        assert deter.shape == (n, rssm.deter_size) and stoch.shape == (n, rssm.stoch_size), "start state shapes"
        assert start_reward.shape == (n,), f"start_reward must be (n,) = ({n},), got {tuple(start_reward.shape)}"
        if noise is None:
            noise = th.randn(horizon, n, rssm.stoch_size, device=deter.device)
        assert noise.shape[0] == horizon, f"noise must have {horizon} steps, got {tuple(noise.shape)}"
        feedback_grad = bool(feedback_grad)
        sample = getattr(actor, "sample", None)
        if sample is None:  # a plain callable draws its own noise: eager only
            out = self._rollout(lambda feat, eps: actor(feat), deter, stoch, start_reward, noise, None, feedback_grad)
        else:
            # one draw per step, as Actor.forward would draw them: the same random stream as sampling in the loop
            action_dim = int(actor.action_dim)  # type: ignore[attr-defined]
            actor_noise = th.stack([th.randn(n, action_dim, device=deter.device) for _ in range(horizon)])
            args = (deter, stoch, start_reward, noise, actor_noise)
            name = "imagine" if not feedback_grad else "imagine_feedback_grad"  # one compiled graph per setting
            if compiling(self, name):
                out = _compiled_call(self, name, actor, lambda: self._rollout_fn(sample, feedback_grad), args)
            else:
                out = self._rollout(sample, *args, feedback_grad)
        return Imagination(*out)

    def _rollout_fn(
        self, sample: Callable[[th.Tensor, th.Tensor], tuple[th.Tensor, th.Tensor]], feedback_grad: bool
    ) -> Callable[..., Any]:
        def rollout(deter: th.Tensor, stoch: th.Tensor, start_reward: th.Tensor, noise: th.Tensor, actor_noise: th.Tensor) -> Any:
            return self._rollout(sample, deter, stoch, start_reward, noise, actor_noise, feedback_grad)

        return rollout

    def _rollout(
        self,
        sample: Callable[[th.Tensor, th.Tensor | None], tuple[th.Tensor, th.Tensor]],
        deter: th.Tensor,
        stoch: th.Tensor,
        start_reward: th.Tensor,
        noise: th.Tensor,
        actor_noise: th.Tensor | None,
        feedback_grad: bool = False,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor | None]:
        """The loop of :meth:`imagine` (``sample(feat, eps_k)`` acts): the fields of :class:`Imagination`."""
        rssm = self.rssm
        horizon = noise.shape[0]
        gru_route, arrival = rssm.reward_input == "gru", self.reward_target == "arrival"
        feats = [self.features(deter, stoch)]
        actions, log_probs, rewards, reward_inputs = [], [], [start_reward.float()], []
        # "arrival": the reward of arriving at z_k is the head at z_k; "next": the head at z_k predicts the reward of
        # arriving at z_{k+1}. Only the "gru" route needs the rewards inside the loop (as GRU inputs).
        fed = start_reward.float() if arrival else None
        for k in range(horizon):
            if gru_route and not arrival:
                fed = self.predict_reward(feats[-1])
                rewards.append(fed)
                fed = fed if feedback_grad else fed.detach()
            action, log_prob = sample(feats[-1], None if actor_noise is None else actor_noise[k])
            if gru_route:
                reward_inputs.append(fed)
            deter, stoch = rssm.img_step(deter, stoch, action, fed.unsqueeze(-1) if gru_route else None, noise[k])
            feats.append(self.features(deter, stoch))
            actions.append(action)
            log_probs.append(log_prob)
            if gru_route and arrival:
                fed = self.predict_reward(feats[-1])
                rewards.append(fed)
                fed = fed if feedback_grad else fed.detach()
        traj = th.stack(feats)  # (H + 1, n, F): one stack, not a concatenation per step
        if gru_route:
            reward_seq = th.stack(rewards)
        elif arrival:  # one batched head call over the trajectory; row 0 is replaced by the start reward
            reward_seq = th.cat([start_reward.float().unsqueeze(0), self.predict_reward(traj[1:])])
        else:
            reward_seq = th.cat([start_reward.float().unsqueeze(0), self.predict_reward(traj[:-1])])
        return traj, th.stack(actions), th.stack(log_probs), reward_seq, th.stack(reward_inputs) if gru_route else None

    def loss(
        self,
        observations: dict[str, th.Tensor],
        actions: th.Tensor,
        rewards: th.Tensor,
        is_first: th.Tensor,
        is_terminal: th.Tensor,
        config: WorldModelLossConfig | Mapping[str, Any] | None = None,
    ) -> WorldModelLosses:
        """Reconstruction + reward + continue + KL with free nats (the task term is added by the caller).

        ``kl_form="balanced"`` (DreamerV2/V3): ``kl_balance`` of the KL trains the prior towards the (stopped)
        posterior, the rest regularises the posterior and is clipped below at ``free_nats`` per step.
        ``kl_form="plain"`` (dreamer-pytorch, the authors' code): ``max(KL(q || p), free_nats)`` per step, with
        gradients into both (``kl_balance`` unused); no gradient at all below ``free_nats``.
        The reward term is masked where the head has no target (see :meth:`reward_targets`).

        :param config: settings for this call (:class:`WorldModelLossConfig` or its dict); ``self.loss_config`` when None
        """
        cfg = self.loss_config if config is None else WorldModelLossConfig.build(config)
        B, T = rewards.shape
        embed = self.encoder(observations, (B, T))
        states = self.rssm.observe(embed, actions, rewards, is_first)
        target, valid = self.reward_targets(rewards, is_first)
        cont_target = 1.0 - is_terminal.float()
        args = (cfg, states, observations, target, valid, cont_target)
        if compiling(self, "loss terms"):
            out = _compiled_call(self, "loss terms", None, lambda: self._loss_terms, args)
        else:
            out = self._loss_terms(*args)
        total, recon, reward_loss, cont_loss, kl_loss, kl_mean, prior_std, post_std = out
        terms = {"recon": recon, "reward": reward_loss, "continue": cont_loss, "kl": kl_loss}
        metrics = {"kl": float(kl_mean), "prior_std": float(prior_std), "post_std": float(post_std)}
        return WorldModelLosses(total, terms, metrics, states)

    def _loss_terms(
        self,
        cfg: WorldModelLossConfig,
        states: RSSMState,
        observations: dict[str, th.Tensor],
        target: th.Tensor,
        valid: th.Tensor,
        cont_target: th.Tensor,
    ) -> tuple[th.Tensor, ...]:
        """The terms of :meth:`loss` after filtering (decoder, reward and continue heads, KL), a pure function of the
        filtered states and the targets: ``(total, recon, reward, continue, kl, mean KL, mean prior std, mean
        posterior std)`` (the last three detached, for the metrics)."""
        feat = self.features(states.deter, states.stoch)
        recon = self.decoder.loss(feat, observations).mean()
        reward_err = (run_mlp(self.reward_head, feat).squeeze(-1) - symlog(target)) ** 2
        reward_loss = 0.5 * (reward_err * valid).sum() / valid.sum().clamp(min=1.0)
        cont_loss = F.binary_cross_entropy_with_logits(run_mlp(self.continue_head, feat).squeeze(-1), cont_target)

        pm, ps = states.post_mean, states.post_std
        qm, qs = states.prior_mean, states.prior_std
        kl_prior = gaussian_kl(pm.detach(), ps.detach(), qm, qs)  # trains the prior
        kl_post = gaussian_kl(pm, ps, qm.detach(), qs.detach())  # regularises the posterior
        # "balanced" (the default) floors only the posterior's regulariser, so the prior keeps training while the
        # posterior holds under `free_nats` of information; "plain" (dreamer-pytorch's) floors both.
        if cfg.kl_form == "plain":
            kl_loss = gaussian_kl(pm, ps, qm, qs).clamp(min=cfg.free_nats).mean()
        else:  # "balanced" (the config admits no other)
            kl_loss = cfg.kl_balance * kl_prior.mean() + (1 - cfg.kl_balance) * kl_post.clamp(min=cfg.free_nats).mean()

        total = recon + cfg.reward_scale * reward_loss + cfg.continue_scale * cont_loss + cfg.kl_scale * kl_loss
        return total, recon, reward_loss, cont_loss, kl_loss, kl_post.detach().mean(), qs.detach().mean(), ps.detach().mean()
