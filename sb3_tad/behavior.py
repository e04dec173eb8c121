"""Behaviour learning in imagination: actor, critic, slow target critic, return normaliser and entropy rule.

One :meth:`Behavior.update` call (Dreamer, with DreamerV3's return normalisation):

1. imagine ``horizon`` steps from ``n_starts`` random posterior states with the actor
   (:meth:`sb3_tad.world_model.WorldModel.imagine`, the model's parameters frozen);
2. lambda-returns from the imagined rewards and the target critic's values;
3. actor: maximise the returns divided by ``max(1, S)`` (``S`` an EMA of their 5th-95th percentile range) plus an
   entropy bonus, by backpropagating through the dynamics;
4. critic: regress the symlog lambda-returns; the target critic follows it by Polyak averaging.

Alignment (DreamerV3): an imagined trajectory is a list of states ``z_0 .. z_H`` (``z_0`` a posterior state from
replay). ``rewards[k]`` is the reward predicted for *arriving* at ``z_k``, ``discounts[k]`` is ``gamma`` times the
predicted continuation at ``z_k`` and ``values[k] = V(z_k)``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch as th
from stable_baselines3.common.utils import polyak_update
from torch import nn
from torch.nn import functional as F

from sb3_tad.config import build_config, check_number, check_positive_int
from sb3_tad.nets import _compiled_call, compiling, make_optimizer
from sb3_tad.world_model import WorldModel, mlp, run_mlp, symexp, symlog


def lambda_return(rewards: th.Tensor, values: th.Tensor, discounts: th.Tensor, lambda_: float = 0.95) -> th.Tensor:
    """TD(lambda) returns of an imagined trajectory.

    ``R_k = r_{k+1} + d_{k+1} ((1 - lambda) v_{k+1} + lambda R_{k+1})`` for ``k < H`` with ``R_H = v_H``.

    :param rewards: ``(H + 1, N)``, ``rewards[k]`` = reward for arriving at state ``k`` (``rewards[0]`` unused)
    :param values: ``(H + 1, N)`` values of the states
    :param discounts: ``(H + 1, N)`` ``gamma * continue`` at each state (``discounts[0]`` unused)
    :param lambda_: the TD(lambda) mixing parameter
    :return: ``(H, N)`` returns of states ``0 .. H - 1``
    """
    if not (rewards.shape == values.shape == discounts.shape) or rewards.dim() < 1 or rewards.shape[0] < 2:
        raise ValueError(
            f"rewards, values and discounts must share a shape (H + 1, ...) with H >= 1, got "
            f"{tuple(rewards.shape)}, {tuple(values.shape)}, {tuple(discounts.shape)}"
        )
    horizon = rewards.shape[0] - 1
    out = th.empty_like(values[:-1])  # preallocated: no concatenation inside the loop
    last = values[-1]
    for k in reversed(range(horizon)):
        last = rewards[k + 1] + discounts[k + 1] * ((1.0 - lambda_) * values[k + 1] + lambda_ * last)
        out[k] = last
    return out


class ReturnNormalizer(nn.Module):
    """DreamerV3's return normalisation: divide by ``max(1, S)``, ``S`` an EMA of the 95th - 5th percentile.

    Scaling down only large return ranges keeps the entropy bonus meaningful for tiny rewards and the actor
    gradients bounded for large ones, so one set of defaults spans reward scales from about -3 to +10 per step.
    The statistics are buffers, so they are saved with the policy.

    :param decay: EMA decay of the percentile range
    :param low: lower percentile (in ``[0, 100]``)
    :param high: upper percentile
    :param limit: the floor of the scale (1 in DreamerV3)
    """

    def __init__(self, decay: float = 0.99, low: float = 5.0, high: float = 95.0, limit: float = 1.0) -> None:
        super().__init__()
        if not 0.0 <= low < high <= 100.0:
            raise ValueError(f"need 0 <= low < high <= 100, got low={low}, high={high}")
        self.decay, self.low, self.high, self.limit = decay, low / 100.0, high / 100.0, limit
        self.register_buffer("range", th.zeros(()))
        self.register_buffer("initialised", th.zeros((), dtype=th.bool))

    @th.no_grad()
    def update(self, returns: th.Tensor) -> None:
        """Update the EMA with the percentile range of a batch of returns."""
        flat = returns.detach().reshape(-1).float()
        q = th.quantile(flat, th.tensor([self.low, self.high], device=flat.device))
        new = q[1] - q[0]
        if bool(self.initialised):
            self.range.mul_(self.decay).add_((1.0 - self.decay) * new)
        else:
            self.range.copy_(new)
            self.initialised.fill_(True)

    @property
    def scale(self) -> th.Tensor:
        """``max(limit, S)``."""
        return th.clamp(self.range, min=self.limit)


ACTOR_DISTS = ("tanh_normal", "dreamer", "bounded_normal")
_SOFTPLUS_INV_5 = float(np.log(np.expm1(5.0)))  # softplus^-1(5): dreamer-pytorch's initial std before the tanh


class Actor(nn.Module):
    """Diagonal Gaussian policy on the latent features, with actions in ``[-1, 1]``.

    ``dist`` picks the parametrisation:

    * ``"tanh_normal"``: ``tanh(u)``, ``u ~ N(m, s)``, unbounded mean ``m``, ``s = 0.1 + 0.9 sigmoid(raw + 2)``;
    * ``"dreamer"`` (dreamer-pytorch, the authors' actor): ``tanh(u)``, ``u ~ N(5 tanh(m / 5),
      softplus(raw + softplus^-1(5)) + 1e-4)``; the bounded mean keeps ``tanh`` from saturating for good;
    * ``"bounded_normal"`` (DreamerV3): ``a ~ N(tanh(m), s)`` with ``s`` in ``[0.1, 1]`` as above, clipped to
      ``[-1, 1]`` with a straight-through gradient; the log-probability is the Normal's, of the unclipped sample.

    :param feat_dim: latent feature size
    :param action_dim: action size
    :param hidden: MLP width
    :param n_layers: hidden layers
    :param min_std: std floor; ``max_std`` the ceiling (``"tanh_normal"`` and ``"bounded_normal"``)
    :param dist: one of :data:`ACTOR_DISTS`
    """

    def __init__(
        self,
        feat_dim: int,
        action_dim: int,
        hidden: int,
        n_layers: int = 2,
        min_std: float = 0.1,
        max_std: float = 1.0,
        dist: str = "tanh_normal",
    ) -> None:
        super().__init__()
        if dist not in ACTOR_DISTS:
            raise ValueError(f"actor dist must be one of {ACTOR_DISTS}, got {dist!r}")
        self.net = mlp(feat_dim, 2 * action_dim, hidden, n_layers)
        self.action_dim = int(action_dim)
        self.min_std, self.max_std = min_std, max_std
        self.dist = dist

    def _mean(self, raw_mean: th.Tensor) -> th.Tensor:
        if self.dist == "dreamer":
            return 5.0 * th.tanh(raw_mean / 5.0)
        if self.dist == "bounded_normal":
            return th.tanh(raw_mean)
        return raw_mean

    def _stats(self, feat: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        raw_mean, raw = run_mlp(self._modules["net"], feat).chunk(2, -1)
        if self.dist == "dreamer":
            std = F.softplus(raw + _SOFTPLUS_INV_5) + 1e-4
        else:
            std = self.min_std + (self.max_std - self.min_std) * th.sigmoid(raw + 2.0)
        return self._mean(raw_mean), std

    def _squash(self, pre: th.Tensor) -> th.Tensor:
        if self.dist == "bounded_normal":
            return pre + (th.clamp(pre, -1.0, 1.0) - pre).detach()  # clipped, straight-through gradient
        return th.tanh(pre)

    def mode(self, feat: th.Tensor) -> th.Tensor:
        """The deterministic action: the squashed mean (the mean itself for ``"bounded_normal"``)."""
        mean = self._mean(run_mlp(self._modules["net"], feat)[..., : self.action_dim])
        return mean if self.dist == "bounded_normal" else th.tanh(mean)

    def act(self, feat: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """The action alone, as :meth:`forward` draws it, without the log-probability (acting needs none)."""
        if deterministic:  # the mode needs neither the std nor noise
            return self.mode(feat)
        mean, std = self._stats(feat)
        return self._squash(mean + std * th.randn_like(mean))

    def forward(self, feat: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        """Reparameterised action in ``[-1, 1]`` and its log-probability, shape ``(..., A)`` and ``(...)``.

        The log-probability is that of the action for the tanh forms (change-of-variables corrected) and that of
        the unclipped sample for ``"bounded_normal"``; its negative is a one-sample entropy estimate.
        """
        if deterministic:
            action = self.mode(feat)
            return action, th.zeros(action.shape[:-1], device=action.device)
        mean, std = self._stats(feat)
        return self._sample(mean, std, th.randn_like(mean))

    def sample(self, feat: th.Tensor, eps: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:meth:`forward`'s sampled action and log-probability with the standard normal noise ``eps`` given
        (``(..., A)``): no random draw inside, so a compiled imagination rollout is a pure function of its inputs."""
        mean, std = self._stats(feat)
        return self._sample(mean, std, eps)

    def _sample(self, mean: th.Tensor, std: th.Tensor, eps: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        pre = mean + std * eps
        log_prob = (-0.5 * eps**2 - th.log(std) - 0.5 * np.log(2 * np.pi)).sum(-1)
        if self.dist != "bounded_normal":
            # log|d tanh(u)/du| = 2 (log 2 - u - softplus(-2u)), numerically stable at saturation
            log_prob = log_prob - (2.0 * (np.log(2.0) - pre - F.softplus(-2.0 * pre))).sum(-1)
        return self._squash(pre), log_prob


@dataclass(frozen=True)
class ImaginationSettings:
    """The per-update settings of :meth:`Behavior.update` (the algorithm's hyperparameters).

    :param horizon: imagined steps per start state
    :param n_starts: posterior states (drawn at random) that start imagination
    :param gamma: discount
    :param lambda_: TD(lambda) parameter
    :param tau: Polyak rate of the target critic per update
    :param grad_clip: gradient-norm clip of the actor and the critic
    :param use_continue: use the continue head's predictions as discounts (once a true termination was seen)
    """

    horizon: int = 15
    n_starts: int = 256
    gamma: float = 0.99
    lambda_: float = 0.95
    tau: float = 0.02
    grad_clip: float = 100.0
    use_continue: bool = False


def parse_entropy(value: float | str) -> tuple[float, bool]:
    """``(weight or initial coefficient, learned)`` of an ``actor_entropy`` setting: a float ``>= 0`` (fixed), or
    ``"auto"`` / ``"auto_<init>"`` (SB3 SAC's ``ent_coef`` convention: learned, starting at 1 or ``<init>``)."""
    error = f"actor_entropy must be a float >= 0, 'auto' or 'auto_<init>' with init > 0, got {value!r}"
    if isinstance(value, str):
        if value == "auto":
            return 1.0, True
        if value.startswith("auto_"):
            try:
                init = float(value[len("auto_") :])
            except ValueError:
                init = -1.0
            if init > 0:
                return init, True
        raise ValueError(error)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
        raise ValueError(error)
    return float(value), False


@dataclass(frozen=True)
class BehaviorConfig:
    """The behaviour learner's settings (``behavior_kwargs`` of :class:`sb3_tad.TAD`), validated on construction.

    :param actor_lr: actor learning rate
    :param critic_lr: critic learning rate
    :param actor_entropy: ``"auto"`` / ``"auto_<init>"`` (SB3 SAC's ``ent_coef`` convention, :func:`parse_entropy`;
        default ``"auto_0.1"``): a coefficient learned so that the actor's entropy stays near ``target_entropy``,
        starting at 1 (or ``<init>``); or a fixed entropy bonus weight (returns are normalised, so it is scale-free;
        DreamerV3: 3e-4). A fixed small weight lets the tanh actor saturate: once its pre-tanh means are a few
        units large, tanh' ~ 0 starves the return gradient and a constant action sticks; the learned coefficient
        rises as the entropy falls and pulls the means back.
    :param target_entropy: entropy target of a learned coefficient; ``"auto"`` is ``-action_dim`` (SAC's default)
    :param entropy_lr: learning rate of the learned coefficient (``actor_lr`` when None). SAC moves its coefficient
        once per env step at 3e-4; at one update per ``train_freq`` steps the same pace needs a ``train_freq`` times
        larger lr: the default 1.5e-3 is that for TAD's default ``train_freq=5``.
    :param lambda_: TD(lambda) parameter of imagined returns
    :param imagination_horizon: imagined steps per start state
    :param imagination_batch: posterior states (drawn at random from the batch) that start imagination
    """

    actor_lr: float = 2e-4
    critic_lr: float = 3e-4
    actor_entropy: float | str = "auto_0.1"
    target_entropy: float | str = "auto"
    entropy_lr: float | None = 1.5e-3
    lambda_: float = 0.95
    imagination_horizon: int = 15
    imagination_batch: int = 256

    def __post_init__(self) -> None:
        check_number("actor_lr", self.actor_lr, low=0.0, open_low=True)
        check_number("critic_lr", self.critic_lr, low=0.0, open_low=True)
        parse_entropy(self.actor_entropy)
        if self.target_entropy != "auto" and (isinstance(self.target_entropy, (str, bool)) or not isinstance(self.target_entropy, (int, float))):
            raise ValueError(f"target_entropy must be a float or 'auto', got {self.target_entropy!r}")
        if self.entropy_lr is not None and (isinstance(self.entropy_lr, bool) or not isinstance(self.entropy_lr, (int, float)) or self.entropy_lr <= 0):
            raise ValueError(f"entropy_lr must be a float > 0 or None, got {self.entropy_lr!r}")
        check_number("lambda_", self.lambda_, low=0.0, high=1.0)
        check_positive_int("imagination_horizon", self.imagination_horizon)
        check_positive_int("imagination_batch", self.imagination_batch)

    @classmethod
    def build(cls, value: BehaviorConfig | Mapping[str, Any] | None) -> BehaviorConfig:
        """From ``behavior_kwargs`` (a dict, an instance or None); unknown keys raise ``ValueError``."""
        return build_config(cls, value, "behavior_kwargs")


class Behavior(nn.Module):
    """The behaviour learner of TAD / Dreamer; :meth:`update` is one update (``train`` keeps its nn.Module meaning).

    :param feat_dim: latent feature size (``deter + stoch``)
    :param action_dim: action size
    :param hidden: width of the actor's and critic's MLPs
    :param actor_layers: the actor's hidden layers
    :param actor_dist: the actor's parametrisation, one of :data:`ACTOR_DISTS` (see :class:`Actor`)
    :param config: learning rates, entropy rule and imagination sizes (:class:`BehaviorConfig` or its dict)
    :param optimizer_class: optimiser of the actor, the critic and the coefficient
    :param optimizer_kwargs: its extra arguments
    :param reward_feedback_grad: let the actor's gradient through the rewards imagination feeds back to the GRU
        (``reward_input="gru"``; see :meth:`sb3_tad.world_model.WorldModel.imagine`)
    """

    def __init__(
        self,
        feat_dim: int,
        action_dim: int,
        hidden: int,
        actor_layers: int = 2,
        actor_dist: str = "tanh_normal",
        config: BehaviorConfig | Mapping[str, Any] | None = None,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        reward_feedback_grad: bool = False,
    ) -> None:
        super().__init__()
        self.config = cfg = BehaviorConfig.build(config)
        self.reward_feedback_grad = bool(reward_feedback_grad)
        optimizer_kwargs = {"eps": 1e-5} if optimizer_kwargs is None else optimizer_kwargs
        self.actor = Actor(feat_dim, action_dim, hidden, actor_layers, dist=actor_dist)
        self.critic = mlp(feat_dim, 1, hidden, 2)
        self.critic_target = mlp(feat_dim, 1, hidden, 2)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.return_normalizer = ReturnNormalizer()
        self.actor_optimizer = make_optimizer(optimizer_class, self.actor.parameters(), cfg.actor_lr, optimizer_kwargs)
        self.critic_optimizer = make_optimizer(optimizer_class, self.critic.parameters(), cfg.critic_lr, optimizer_kwargs)

        entropy, learned = parse_entropy(cfg.actor_entropy)
        self.target_entropy = -float(action_dim) if cfg.target_entropy == "auto" else float(cfg.target_entropy)
        self.fixed_entropy = None if learned else entropy
        self.log_entropy_coef: nn.Parameter | None = None
        self.entropy_optimizer: th.optim.Optimizer | None = None
        if learned:
            self.log_entropy_coef = nn.Parameter(th.full((1,), float(np.log(entropy))))
            self.entropy_optimizer = make_optimizer(th.optim.Adam, [self.log_entropy_coef], cfg.entropy_lr or cfg.actor_lr, {})

    @property
    def entropy_coef(self) -> float:
        """The entropy weight of the next update."""
        if self.log_entropy_coef is None:
            return float(self.fixed_entropy)  # type: ignore[arg-type]
        return float(self.log_entropy_coef.detach().exp())

    def optimizers(self) -> dict[str, th.optim.Optimizer]:
        """The optimisers by attribute name (saved with the algorithm)."""
        out = {"actor_optimizer": self.actor_optimizer, "critic_optimizer": self.critic_optimizer}
        if self.entropy_optimizer is not None:
            out["entropy_optimizer"] = self.entropy_optimizer
        return out

    def imagination_settings(self, gamma: float, tau: float, grad_clip: float, use_continue: bool) -> ImaginationSettings:
        """This learner's :class:`ImaginationSettings` with the algorithm's discount, Polyak rate and clip."""
        cfg = self.config
        return ImaginationSettings(
            cfg.imagination_horizon, cfg.imagination_batch, gamma, cfg.lambda_, tau, grad_clip, use_continue=use_continue
        )

    def update(
        self,
        world_model: WorldModel,
        start_feat: th.Tensor,
        start_reward: th.Tensor,
        settings: ImaginationSettings,
        probe: Callable[[str], None] | None = None,
    ) -> dict[str, float]:
        """One update of the actor, the critic (and the entropy coefficient) from imagined rollouts.

        :param world_model: the model to imagine in (its parameters receive no gradient)
        :param start_feat: ``(N, F)`` detached posterior features; ``settings.n_starts`` of them start imagination
        :param start_reward: ``(N,)`` the reward of arriving at each start row
        :param settings: the update's hyperparameters
        :param probe: called with ``"actor"`` before imagination, ``"critic"`` once the actor has stepped and
            ``"end"`` after the target critic's update (profilers time the parts between the marks)
        :return: scalar metrics (losses, imagined return and reward, return scale, entropy, coefficient) and the
            wall time of the actor part (imagination included) and of the critic part, ``actor_s`` / ``critic_s``
        """
        if probe is not None:
            probe("actor")
        t0 = time.perf_counter()
        n = min(settings.n_starts, start_feat.shape[0])
        idx = th.randperm(start_feat.shape[0], device=start_feat.device)[:n]
        feat = start_feat[idx]
        deter_size = world_model.rssm.deter_size
        world_model.requires_grad_(False)  # gradients flow through the dynamics into the actor, not into the model
        try:
            imagined = world_model.imagine(
                feat[:, :deter_size], feat[:, deter_size:], start_reward[idx], self.actor, settings.horizon,
                feedback_grad=self.reward_feedback_grad,
            )  # fmt: skip
            traj, rewards = imagined.feats, imagined.rewards
            # Until a true termination has been seen, the continue head's target was always 1; using its imperfect
            # output would let negative-reward tasks "gain" by steering towards predicted termination.
            cont = world_model.continue_prob(traj) if settings.use_continue else th.ones_like(rewards)
            args = (traj, rewards, cont, settings.gamma, settings.lambda_)
            if compiling(world_model, "returns"):  # the world model holds the switch (policy kwarg compile)
                returns, weights = _compiled_call(world_model, "returns", self, lambda: self._returns, args)
            else:
                returns, weights = self._returns(*args)
        finally:
            world_model.requires_grad_(True)
        self.return_normalizer.update(returns)
        scale = self.return_normalizer.scale
        entropy = -imagined.log_probs  # (H, n) sample estimate of the actor's entropy
        entropy_coef = self.entropy_coef
        if self.log_entropy_coef is not None:
            assert self.entropy_optimizer is not None
            # SAC's temperature loss: raise the coefficient while the entropy is below its target, lower it above.
            coef_loss = -(self.log_entropy_coef * (self.target_entropy - entropy.detach()).mean()).sum()
            self.entropy_optimizer.zero_grad(set_to_none=True)
            coef_loss.backward()
            self.entropy_optimizer.step()
        actor_loss = -(weights * (returns / scale + entropy_coef * entropy)).mean()
        check_finite("behavior", {"actor": actor_loss})
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        th.nn.utils.clip_grad_norm_(self.actor.parameters(), settings.grad_clip)
        self.actor_optimizer.step()

        if probe is not None:
            probe("critic")
        t1 = time.perf_counter()
        args = (traj, returns, weights)
        if compiling(world_model, "critic loss"):
            critic_loss = _compiled_call(world_model, "critic loss", self, lambda: self._critic_loss, args)
        else:
            critic_loss = self._critic_loss(*args)
        check_finite("behavior", {"critic": critic_loss})
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        th.nn.utils.clip_grad_norm_(self.critic.parameters(), settings.grad_clip)
        self.critic_optimizer.step()
        polyak_update(self.critic.parameters(), self.critic_target.parameters(), settings.tau)
        t2 = time.perf_counter()
        if probe is not None:
            probe("end")
        return {
            "actor_loss": float(actor_loss.detach()),
            "critic_loss": float(critic_loss.detach()),
            "imagined_return": float(returns.detach().mean()),
            "imagined_reward": float(rewards.detach()[1:].mean()),
            "return_scale": float(scale),
            "actor_entropy": float(entropy.detach().mean()),
            "entropy_coef": entropy_coef,
            "actor_s": t1 - t0,
            "critic_s": t2 - t1,
        }

    def _returns(
        self, traj: th.Tensor, rewards: th.Tensor, cont: th.Tensor, gamma: float, lambda_: float
    ) -> tuple[th.Tensor, th.Tensor]:
        """The target critic's values, the lambda-returns ``(H, n)`` and the weights of the steps ``(H, n)`` of an
        imagined trajectory (a pure function: :meth:`update` may run it through ``torch.compile``)."""
        # The lambda-returns never read values[0] (the start state's): the target critic runs on traj[1:] only,
        # and a zero row keeps the (H + 1, n) layout of lambda_return's arguments.
        values = symexp(run_mlp(self.critic_target, traj[1:]).squeeze(-1))
        values = th.cat([th.zeros_like(values[:1]), values])
        returns = lambda_return(rewards, values, gamma * cont, lambda_)  # (H, n)
        with th.no_grad():
            # weight of step k: the probability of still being alive there (1 at the start state)
            weights = th.cumprod(th.cat([th.ones_like(cont[:1]), cont[1:-1]], 0), 0)
        return returns, weights

    def _critic_loss(self, traj: th.Tensor, returns: th.Tensor, weights: th.Tensor) -> th.Tensor:
        """The critic's loss: the symlog lambda-returns regressed from the (detached) imagined states."""
        value_pred = run_mlp(self.critic, traj[:-1].detach()).squeeze(-1)
        return 0.5 * (weights * (value_pred - symlog(returns.detach())) ** 2).mean()


class NonFiniteLossError(RuntimeError):
    """A loss became inf or nan."""


def check_finite(part: str, values: dict[str, th.Tensor]) -> None:
    """Raise :class:`NonFiniteLossError` naming the first non-finite scalar loss of ``values`` (``part``: whose)."""
    if bool(th.isfinite(th.stack([v.detach().reshape(()) for v in values.values()])).all()):
        return  # one check for all the scalar losses; look for the culprit only on failure
    for name, value in values.items():
        if not bool(th.isfinite(value).all()):
            raise NonFiniteLossError(f"{part} loss {name!r} became non-finite ({float(value.detach())})")
