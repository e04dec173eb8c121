"""The reward-informed world model: encoders, a Gaussian RSSM with an optional reward input, decoders and heads.

Row convention (DreamerV3, shared with :mod:`sb3_tad.buffers`): row ``t`` of a sequence holds
``(o_t, a_{t-1}, r_{t-1})`` where ``r_{t-1}`` is the reward received on arriving at ``o_t``
(``rewards[:, t]``) and ``a_{t-1}`` the action that led there; both are zero at ``is_first``.

Reward input (``reward_input``), the route by which the latent reads rewards:

* ``"gru"`` -- the paper's Eq. 5: the GRU reads a reward together with ``s_{t-1}`` and ``a_{t-1}``;
* ``"posterior"`` -- the authors' public code: ``q(s_t | h_t, o_t, r)``; the prior, which imagination samples,
  must then predict the reward-relevant part of ``s_t`` without it;
* ``"none"`` -- plain Dreamer: the reward is only a prediction target.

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
through the reward it makes the model predict. With that path open, the actor learned to drive imagined latents to
where the critic overestimates (``benchmarks/behavior_probe.py``; numbers in ``benchmarks/README.md``).

The observation's ``"prev_reward"`` and ``"prev_action"`` keys are never encoded: the reward reaches the
model only through the route chosen above, and the action is already an RSSM input.
"""

from __future__ import annotations

import os
import warnings
import weakref
from typing import Any, Callable, Literal, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from torch import nn
from torch.nn import functional as F

from tad_envs.wrappers import ACTION_KEY, REWARD_KEY

RewardInput = Literal["gru", "posterior", "none"]
REWARD_INPUTS = ("gru", "posterior", "none")
RewardTarget = Literal["arrival", "next"]
REWARD_TARGETS = ("arrival", "next")

COMPILE_ENV = "SB3_TAD_COMPILE"


def compile_setting(requested: bool = False) -> bool:
    """Whether the training rollouts run through ``torch.compile``: the environment variable ``SB3_TAD_COMPILE``
    (``1``/``0``, ``true``/``false``, ``on``/``off``) when set, else ``requested`` (the policy kwarg ``compile``)."""
    value = os.environ.get(COMPILE_ENV, "").strip().lower()
    if value in ("1", "true", "yes", "on"):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    if value:
        raise ValueError(f"{COMPILE_ENV} must be 1/0 (true/false, on/off), got {os.environ[COMPILE_ENV]!r}")
    return bool(requested)


# Compiled rollouts per world model (outside the module: state dicts, pickling and deep copies never see them).
_COMPILED: "weakref.WeakKeyDictionary[nn.Module, dict[tuple[str, int], tuple[Any, Any, Any]]]" = weakref.WeakKeyDictionary()


# copysign(v, x) is sign(x) * v for v >= 0 (up to the sign of a zero), in one kernel instead of two.
def symlog(x: th.Tensor) -> th.Tensor:
    """DreamerV3's ``sign(x) log(1 + |x|)``: compresses large magnitudes, identity-like near 0."""
    return th.copysign(th.log1p(th.abs(x)), x)


def symexp(x: th.Tensor) -> th.Tensor:
    """Inverse of :func:`symlog`."""
    return th.copysign(th.expm1(th.abs(x)), x)


def mlp(in_dim: int, out_dim: int, hidden: int, n_layers: int, act: type[nn.Module] = nn.ELU) -> nn.Sequential:
    """``n_layers`` hidden layers of width ``hidden`` then a linear output."""
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(n_layers):
        layers += [nn.Linear(dim, hidden), act()]
        dim = hidden
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


class _ExpELU(th.autograd.Function):
    """ELU (alpha 1) as ``max(exp(min(x, 0)) - 1, x)``, with gradient ``grad * exp(min(x, 0))``.

    On CPU ``exp`` is several times cheaper than the ``expm1`` inside ``F.elu`` and its backward, and the saved
    ``exp(min(x, 0))`` *is* the derivative (1 where ``x > 0``), so backward is one multiplication. Where
    ``x > 0``, ``e - 1`` is exactly 0 so the max is exactly ``x``; where ``x <= 0``, ``expm1(x) >= x``, so the max
    only replaces a rounded ``exp(x) - 1`` that fell below ``x`` by ``x``, which is closer to ``expm1(x)``. Values
    differ from ``F.elu`` by at most an ulp of 1 (6e-8). Four kernels (clamp, exp, sub, max) and two buffers.
    """

    @staticmethod
    def forward(ctx: Any, x: th.Tensor) -> th.Tensor:  # type: ignore[override]
        e = th.clamp(x, max=0.0).exp_()
        ctx.save_for_backward(e)
        out = e - 1.0
        return th.maximum(out, x, out=out)

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> th.Tensor:  # type: ignore[override]
        (e,) = ctx.saved_tensors
        return grad * e


# Below this many elements the autograd.Function's fixed cost outweighs the cheaper exp (benchmarks/README.md).
_EXP_ELU_MIN_NUMEL = 16384


def elu(x: th.Tensor) -> th.Tensor:
    """``F.elu(x)`` (alpha 1); large CPU tensors take the cheaper exp-based form of :class:`_ExpELU`."""
    if x.numel() >= _EXP_ELU_MIN_NUMEL and x.device.type == "cpu" and x.dtype == th.float32:
        return _ExpELU.apply(x)
    return F.elu(x)


def run_mlp(net: nn.Sequential, x: th.Tensor) -> th.Tensor:
    """``net(x)`` for an :func:`mlp`, calling ``F.linear``/``F.elu`` directly.

    Same arithmetic as ``net(x)``; it skips ``nn.Module.__call__`` per layer, which costs as much as a small
    layer itself in the sequential imagination/filtering loops and in per-step acting. Plain ``nn.Linear`` layers
    are read from ``_parameters`` (``layer.weight`` goes through ``nn.Module.__getattr__``, a Python call);
    anything else, parametrized layers included (their type is a subclass), goes through ``layer(x)``.
    """
    for layer in net._modules.values():
        kind = type(layer)
        if kind is nn.Linear:
            params = layer._parameters
            x = F.linear(x, params["weight"], params["bias"])
        elif kind is nn.ELU and layer.alpha == 1.0 and not layer.inplace:
            x = elu(x)
        else:
            x = layer(x)
    return x


def gaussian_kl(mean_q: th.Tensor, std_q: th.Tensor, mean_p: th.Tensor, std_p: th.Tensor) -> th.Tensor:
    """``KL(q || p)`` of diagonal Gaussians, summed over the last dim (closed form; no distribution objects)."""
    var_ratio = (std_q / std_p) ** 2
    t1 = ((mean_q - mean_p) / std_p) ** 2
    return 0.5 * (var_ratio + t1 - 1.0 - th.log(var_ratio)).sum(-1)


def _compiled_call(holder: nn.Module, name: str, owner: nn.Module | None, make: Callable[[], Callable[..., Any]], args: tuple) -> Any:
    """``make()(*args)`` through ``torch.compile``, built once per ``(holder, name, owner)``. When compiling fails: a
    warning that names the reason, ``holder.use_compile`` off for good, and the eager function."""
    cache = _COMPILED.setdefault(holder, {})
    key = (name, id(owner))
    entry = cache.get(key)
    if entry is None or (owner is not None and entry[0]() is not owner):
        fn = make()
        entry = (weakref.ref(owner) if owner is not None else None, th.compile(fn, dynamic=False), fn)
        cache[key] = entry
    try:
        return entry[1](*args)
    except Exception as error:  # noqa: BLE001 - any compiler failure: fall back, loudly
        warnings.warn(
            f"sb3_tad: torch.compile of the {name} loop failed ({type(error).__name__}: {str(error)[:500]}); running "
            f"it eagerly from now on (turn compiling off with {COMPILE_ENV}=0 or policy_kwargs compile=False)",
            RuntimeWarning,
            stacklevel=3,
        )
        holder.use_compile = False
        cache.clear()
        return entry[2](*args)


# --------------------------------------------------------------------------- observation spaces
class ObsLayout(NamedTuple):
    """Which keys of a Dict observation are images and which are (flattened) vectors."""

    image_keys: tuple[str, ...]
    vector_keys: tuple[str, ...]
    vector_dim: int


def observation_layout(observation_space: spaces.Space) -> ObsLayout:
    """Split a Dict observation space into image keys (Dreamer CNN) and vector keys (MLP).

    :raises TypeError: if the space is not a Dict of Box spaces
    :raises ValueError: if an image is not 64x64 (the size of Dreamer's CNN) or nothing is left to encode
    """
    if not isinstance(observation_space, spaces.Dict):
        raise TypeError(
            f"TAD needs a Dict observation with the previous reward under {REWARD_KEY!r}, got {observation_space}; "
            "wrap the env with tad_envs.wrappers.RewardObservationWrapper (TAD does this itself for envs it creates)"
        )
    image_keys, vector_keys, vector_dim = [], [], 0
    for key, space in observation_space.spaces.items():
        if key in (REWARD_KEY, ACTION_KEY):
            continue
        if not isinstance(space, spaces.Box):
            raise TypeError(
                f"TAD cannot encode observation key {key!r} of type {type(space).__name__} ({space}): "
                "only Box observations (state vectors or 64x64 images) are supported"
            )
        if is_image_space(space, check_channels=False, normalized_image=False) and len(space.shape) == 3:
            hw = space.shape[1:] if is_image_space_channels_first(space) else space.shape[:2]
            if tuple(hw) != (64, 64):
                raise ValueError(
                    f"TAD's CNN encoder (Dreamer's) needs 64x64 images, observation key {key!r} has shape {space.shape}"
                )
            image_keys.append(key)
        else:
            if len(space.shape) > 2:
                raise ValueError(
                    f"TAD cannot encode observation key {key!r} with shape {space.shape}: it is neither a state "
                    "vector nor a uint8 64x64 image"
                )
            vector_keys.append(key)
            vector_dim += int(np.prod(space.shape))
    if not image_keys and not vector_keys:
        raise ValueError("the observation space holds nothing to encode besides the reward/action keys")
    return ObsLayout(tuple(image_keys), tuple(vector_keys), vector_dim)


def _channels_first(space: spaces.Box) -> tuple[int, int, int]:
    shape = space.shape
    return tuple(shape) if is_image_space_channels_first(space) else (shape[2], shape[0], shape[1])  # type: ignore[return-value]


class ConvEncoder(nn.Module):
    """Dreamer's 64x64 encoder: 4 convolutions, kernel 4, stride 2, depth ``d, 2d, 4d, 8d``; output ``32 d``."""

    def __init__(self, in_channels: int, depth: int = 32) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, depth, 4, 2), nn.ReLU(),
            nn.Conv2d(depth, 2 * depth, 4, 2), nn.ReLU(),
            nn.Conv2d(2 * depth, 4 * depth, 4, 2), nn.ReLU(),
            nn.Conv2d(4 * depth, 8 * depth, 4, 2), nn.ReLU(),
            nn.Flatten(),
        )  # fmt: skip
        self.out_dim = 8 * depth * 2 * 2

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.net(x)


class ConvDecoder(nn.Module):
    """Dreamer's 64x64 decoder: dense to ``32 d`` then transposed convolutions with kernels 5, 5, 6, 6."""

    def __init__(self, feat_dim: int, out_channels: int, depth: int = 32) -> None:
        super().__init__()
        self.embed = nn.Linear(feat_dim, 32 * depth)
        self.net = nn.Sequential(
            nn.ConvTranspose2d(32 * depth, 4 * depth, 5, 2), nn.ReLU(),
            nn.ConvTranspose2d(4 * depth, 2 * depth, 5, 2), nn.ReLU(),
            nn.ConvTranspose2d(2 * depth, depth, 6, 2), nn.ReLU(),
            nn.ConvTranspose2d(depth, out_channels, 6, 2),
        )  # fmt: skip

    def forward(self, feat: th.Tensor) -> th.Tensor:
        x = self.embed(feat)
        return self.net(x.reshape(-1, x.shape[-1], 1, 1))


class MultiEncoder(nn.Module):
    """Encodes every image key with its own CNN and all vector keys together with an MLP (symlog inputs).

    :param observation_space: the Dict observation space
    :param hidden: width of the vector MLP's hidden layer
    :param cnn_depth: Dreamer CNN depth multiplier
    :param embed_size: output size of the vector MLP (``hidden`` when None; dreamer-pytorch embeds in 1024)
    """

    def __init__(self, observation_space: spaces.Dict, hidden: int, cnn_depth: int, embed_size: int | None = None) -> None:
        super().__init__()
        embed = hidden if embed_size is None else embed_size
        if isinstance(embed, bool) or not isinstance(embed, (int, np.integer)) or embed < 1:
            raise ValueError(f"embed_size must be a positive int or None, got {embed_size!r}")
        self.layout = observation_layout(observation_space)
        self.spaces = observation_space.spaces
        self.cnns = nn.ModuleDict(
            {k: ConvEncoder(_channels_first(self.spaces[k])[0], cnn_depth) for k in self.layout.image_keys}
        )
        self.mlp = mlp(self.layout.vector_dim, int(embed), hidden, 1) if self.layout.vector_keys else None
        self.out_dim = sum(c.out_dim for c in self.cnns.values()) + (int(embed) if self.mlp is not None else 0)

    def images(self, obs: dict[str, th.Tensor], key: str, lead: tuple[int, ...]) -> th.Tensor:
        """Image ``key`` as float CHW in ``[-0.5, 0.5]`` with leading dims flattened."""
        x = obs[key].float()
        space = self.spaces[key]
        x = x.reshape(-1, *space.shape)
        if not is_image_space_channels_first(space):
            x = x.permute(0, 3, 1, 2)
        return x / 255.0 - 0.5

    def vectors(self, obs: dict[str, th.Tensor], lead: tuple[int, ...]) -> th.Tensor:
        """All vector keys, flattened, concatenated and symlog-squashed, shape ``(*lead, vector_dim)``."""
        parts = [obs[k].float().reshape(*lead, -1) for k in self.layout.vector_keys]
        return symlog(th.cat(parts, -1) if len(parts) > 1 else parts[0])

    def forward(self, obs: dict[str, th.Tensor], lead: tuple[int, ...]) -> th.Tensor:
        modules = self._modules  # one dict read per submodule: acting calls this at every env step
        cnns, vector_mlp = modules["cnns"], modules.get("mlp")
        out = [cnns[k](self.images(obs, k, lead)).reshape(*lead, -1) for k in self.layout.image_keys]
        if vector_mlp is not None:
            out.append(run_mlp(vector_mlp, self.vectors(obs, lead)))
        return th.cat(out, -1) if len(out) > 1 else out[0]


class MultiDecoder(nn.Module):
    """Reconstructs every image key (Gaussian, unit variance) and the symlog of the vector keys."""

    def __init__(self, encoder: MultiEncoder, feat_dim: int, hidden: int, cnn_depth: int) -> None:
        super().__init__()
        self.encoder = [encoder]  # a list so the encoder is not registered twice as a submodule
        layout = encoder.layout
        self.cnns = nn.ModuleDict(
            {k: ConvDecoder(feat_dim, _channels_first(encoder.spaces[k])[0], cnn_depth) for k in layout.image_keys}
        )
        self.mlp = mlp(feat_dim, layout.vector_dim, hidden, 2) if layout.vector_keys else None

    def loss(self, feat: th.Tensor, obs: dict[str, th.Tensor]) -> th.Tensor:
        """Negative log-likelihood (up to constants) per step, summed over pixels / dims: shape ``feat.shape[:-1]``."""
        enc = self.encoder[0]
        lead = tuple(feat.shape[:-1])
        total = th.zeros(lead, device=feat.device)
        for key, cnn in self.cnns.items():
            target = enc.images(obs, key, lead)
            pred = cnn(feat.reshape(-1, feat.shape[-1]))
            total = total + ((pred - target) ** 2).sum((1, 2, 3)).reshape(lead)
        if self.mlp is not None:
            total = total + ((run_mlp(self.mlp, feat) - enc.vectors(obs, lead)) ** 2).sum(-1)
        return 0.5 * total


# --------------------------------------------------------------------------- RSSM
class RSSMState(NamedTuple):
    """Outputs of :meth:`RSSM.observe`, each ``(B, T, ...)``."""

    deter: th.Tensor
    stoch: th.Tensor
    post_mean: th.Tensor
    post_std: th.Tensor
    prior_mean: th.Tensor
    prior_std: th.Tensor


class RSSM(nn.Module):
    """Recurrent state-space model with a GRU deterministic path and a diagonal-Gaussian latent.

    The linear layers in front of the GRU and of the posterior are split per input (state, action,
    reward, embedding) instead of concatenating: the action/reward/embedding terms of a whole sequence
    are then computed in one batched call before the sequential loop, which only adds the state term.

    :param action_dim: size of the (continuous) action
    :param embed_dim: size of the observation embedding
    :param deter_size: GRU state size
    :param stoch_size: Gaussian latent size
    :param hidden_size: width of the input/prior/posterior layers
    :param reward_input: ``"gru"``, ``"posterior"`` or ``"none"`` (see the module docstring)
    :param min_std: floor of the latent's standard deviation (dreamer-pytorch: 0.1)
    :param reward_lag: ``1``: the latent at row ``t`` reads ``rewards[:, t - 1]``; ``0``: ``rewards[:, t]``
        (``reward_target`` ``"arrival"`` and ``"next"`` of :class:`WorldModel`)
    """

    def __init__(
        self,
        action_dim: int,
        embed_dim: int,
        deter_size: int = 200,
        stoch_size: int = 30,
        hidden_size: int = 200,
        reward_input: RewardInput = "gru",
        min_std: float = 0.1,
        reward_lag: int = 1,
    ) -> None:
        super().__init__()
        if reward_input not in REWARD_INPUTS:
            raise ValueError(f"reward_input must be one of {REWARD_INPUTS}, got {reward_input!r}")
        if reward_lag not in (0, 1):
            raise ValueError(f"reward_lag must be 0 or 1, got {reward_lag!r}")
        self.action_dim, self.deter_size, self.stoch_size = action_dim, deter_size, stoch_size
        self.reward_input = reward_input
        self.reward_lag = int(reward_lag)
        self.min_std = min_std
        self.img_in_stoch = nn.Linear(stoch_size, hidden_size)
        self.img_in_action = nn.Linear(action_dim, hidden_size, bias=False)
        self.img_in_reward = nn.Linear(1, hidden_size, bias=False) if reward_input == "gru" else None
        self.gru = nn.GRUCell(hidden_size, deter_size)
        self.prior_net = mlp(deter_size, 2 * stoch_size, hidden_size, 1)
        self.post_in_deter = nn.Linear(deter_size, hidden_size)
        self.post_in_embed = nn.Linear(embed_dim, hidden_size, bias=False)
        self.post_in_reward = nn.Linear(1, hidden_size, bias=False) if reward_input == "posterior" else None
        self.post_out = nn.Linear(hidden_size, 2 * stoch_size)
        self.use_compile = False  # torch.compile the filtering loop of observe (WorldModel sets it)

    @property
    def feat_dim(self) -> int:
        return self.deter_size + self.stoch_size

    def _stats(self, raw: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        mean, std = raw.chunk(2, -1)
        return mean, F.softplus(std) + self.min_std

    def prior(self, deter: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and std of ``p(s_t | h_t)``."""
        return self._stats(run_mlp(self.prior_net, deter))

    # The step functions below run once per step in sequential loops (filtering, imagination, acting at one env,
    # where Python overhead rivals the arithmetic): they call the functional ops on weights read from
    # `_modules`/`_parameters` (one dict read each, where `self.layer.weight` is two `nn.Module.__getattr__` calls).
    # The arithmetic is that of the modules; tests/test_world_model.py and tests/test_speed_equivalence.py check it.
    def _input_term(self, layer: str, reward_layer: str, x: th.Tensor, reward: th.Tensor | None) -> th.Tensor:
        """``layer(x)`` (no bias) plus, where ``reward_layer`` exists (the route's reward input), its term of the
        symlog reward."""
        layers = self._modules
        out = F.linear(x, layers[layer]._parameters["weight"])
        reward_module = layers.get(reward_layer)
        if reward_module is not None:
            assert reward is not None, f"reward_input={self.reward_input!r} needs the reward the latent reads"
            out = out + F.linear(symlog(reward), reward_module._parameters["weight"])
        return out

    def img_inputs(self, action: th.Tensor, gru_reward: th.Tensor | None) -> th.Tensor:
        """The action (and, for ``"gru"``, the symlog of the reward the new latent reads) term of the GRU input;
        ``gru_reward`` is ignored by the other routes."""
        return self._input_term("img_in_action", "img_in_reward", action, gru_reward)

    def post_inputs(self, embed: th.Tensor, post_reward: th.Tensor | None) -> th.Tensor:
        """The embedding (and, for ``"posterior"``, the symlog of the reward the latent reads) term of the posterior
        input; ``post_reward`` is ignored by the other routes."""
        return self._input_term("post_in_embed", "post_in_reward", embed, post_reward)

    def gru_step(self, deter: th.Tensor, stoch: th.Tensor, img_in: th.Tensor) -> th.Tensor:
        """``h_t = GRU(h_{t-1}, [s_{t-1}, a_{t-1}(, r)])`` given the precomputed action/reward term."""
        layers = self._modules
        p = layers["img_in_stoch"]._parameters
        x = elu(F.linear(stoch, p["weight"], p["bias"]) + img_in)
        p = layers["gru"]._parameters
        return th.gru_cell(x, deter, p["weight_ih"], p["weight_hh"], p["bias_ih"], p["bias_hh"])

    def posterior(self, deter: th.Tensor, post_in: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and std of ``q(s_t | h_t, o_t(, r))`` given the precomputed embedding/reward term."""
        layers = self._modules
        p = layers["post_in_deter"]._parameters
        x = elu(F.linear(deter, p["weight"], p["bias"]) + post_in)
        p = layers["post_out"]._parameters
        return self._stats(F.linear(x, p["weight"], p["bias"]))

    def _filter_step(
        self, deter: th.Tensor, stoch: th.Tensor, img_in: th.Tensor, post_in: th.Tensor, noise: th.Tensor | None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """The posterior step given its precomputed input terms: ``(h_t, s_t, mean, std)``."""
        deter = self.gru_step(deter, stoch, img_in)
        mean, std = self.posterior(deter, post_in)
        return deter, (mean + std * noise if noise is not None else mean), mean, std

    def obs_step(
        self,
        deter: th.Tensor,
        stoch: th.Tensor,
        action: th.Tensor,
        reward: th.Tensor | None,
        embed: th.Tensor,
        noise: th.Tensor | None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """One filtering step: ``h_t = GRU(h, [s, a(, r)])``, ``s_t ~ q(s_t | h_t, e_t(, r))`` (the mean when ``noise``
        is None); returns ``(h_t, s_t, mean, std)``. :meth:`observe` runs the same step over a sequence.

        :param reward: ``(n, 1)`` the reward the new latent reads (:meth:`latent_rewards`; ignored for ``"none"``)
        """
        img_in = self.img_inputs(action, reward)
        post_in = self.post_inputs(embed, reward)
        return self._filter_step(deter, stoch, img_in, post_in, noise)

    def img_step(
        self, deter: th.Tensor, stoch: th.Tensor, action: th.Tensor, reward: th.Tensor | None, noise: th.Tensor | None
    ) -> tuple[th.Tensor, th.Tensor]:
        """One prior step: ``h' = GRU(h, [s, a(, r)])``, ``s' ~ p(s' | h')`` (the mean when ``noise`` is None).

        :param reward: ``(n, 1)`` the reward the new latent reads (``"gru"`` only; ignored otherwise)
        """
        deter = self.gru_step(deter, stoch, self.img_inputs(action, reward))
        mean, std = self.prior(deter)
        return deter, (mean + std * noise if noise is not None else mean)

    def latent_rewards(self, rewards: th.Tensor, is_first: th.Tensor) -> th.Tensor | None:
        """``(B, T, 1)``: the reward the latent at each row reads (``reward_lag`` rows back, zero at ``is_first``);
        None for ``reward_input="none"``."""
        if self.reward_input == "none":
            return None
        rew = rewards.float().unsqueeze(-1)
        if self.reward_lag:
            rew = th.cat([th.zeros_like(rew[:, :1]), rew[:, :-1]], 1)
        return rew * (1.0 - is_first.float()).unsqueeze(-1)

    def observe(
        self,
        embed: th.Tensor,
        actions: th.Tensor,
        rewards: th.Tensor,
        is_first: th.Tensor,
        sample: bool = True,
    ) -> RSSMState:
        """Filter a batch of sequences with the posterior.

        The carry (``h``, ``s`` and the reward attached to ``s``) starts at zero and is zeroed at every
        ``is_first`` row, so sequences that cross episode boundaries never leak state across them.

        :param embed: ``(B, T, E)`` observation embeddings
        :param actions: ``(B, T, A)`` action that led to each row (zeros at ``is_first``)
        :param rewards: ``(B, T)`` reward received on arriving at each row (zero at ``is_first``); each row's latent
            reads the one ``reward_lag`` rows back
        :param is_first: ``(B, T)`` episode starts
        :param sample: sample the posterior (training) or take its mean
        """
        B, T, _ = embed.shape
        assert actions.shape == (B, T, self.action_dim), f"actions {tuple(actions.shape)} != {(B, T, self.action_dim)}"
        assert rewards.shape == (B, T) and is_first.shape == (B, T), "rewards and is_first must be (B, T)"
        keep = (1.0 - is_first.float()).unsqueeze(-1)  # (B, T, 1)
        latent_rew = self.latent_rewards(rewards, is_first)
        gru_rew = latent_rew if self.reward_input == "gru" else None
        post_rew = latent_rew if self.reward_input == "posterior" else None
        img_in = self.img_inputs(actions.float() * keep, gru_rew)  # (B, T, H): batched before the loop
        post_in = self.post_inputs(embed, post_rew)
        noise = th.randn(T, B, self.stoch_size, device=embed.device) if sample else None
        if self.use_compile:
            keep_t = keep.transpose(0, 1)  # (T, B, 1)
            args = (img_in, post_in, keep_t) if noise is None else (img_in, post_in, keep_t, noise)
            deter_s, stoch_s, mean_s, std_s = _compiled_call(self, "filter", None, lambda: self._filter, args)
        else:
            deter_s, stoch_s, mean_s, std_s = self._filter(img_in, post_in, keep.transpose(0, 1), noise, is_first.any(0).tolist())
        prior_mean, prior_std = self.prior(deter_s)  # the prior depends on h_t only: one batched call
        return RSSMState(deter_s, stoch_s, mean_s, std_s, prior_mean, prior_std)

    def _filter(
        self,
        img_in: th.Tensor,
        post_in: th.Tensor,
        keep: th.Tensor,
        noise: th.Tensor | None = None,
        any_first: list[bool] | None = None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """The loop of :meth:`observe`: ``(h, s, mean, std)`` stacked ``(B, T, ...)`` from the precomputed input terms
        (``(B, T, H)``), the keep mask ``(T, B, 1)`` and the noise ``(T, B, S)`` (the mean when None).

        ``any_first[t]`` (host booleans, eager only) skips the reset of rows without an episode start; without it
        every row multiplies by its mask (the same values: the mask is exactly 0 or 1), so a compiled loop needs no
        host read."""
        B = img_in.shape[0]
        T = img_in.shape[1]
        # unbind once: indexing img_in[:, t] per step would make backward add T full-size zero-padded gradients
        img_steps, post_steps, keep_steps = img_in.unbind(1), post_in.unbind(1), keep.unbind(0)
        deter = img_in.new_zeros(B, self.deter_size)
        stoch = img_in.new_zeros(B, self.stoch_size)
        deters, stochs, means, stds = [], [], [], []
        for t in range(T):
            if any_first is None or any_first[t]:
                k = keep_steps[t]
                deter, stoch = deter * k, stoch * k
            deter, stoch, mean, std = self._filter_step(deter, stoch, img_steps[t], post_steps[t], None if noise is None else noise[t])
            deters.append(deter)
            stochs.append(stoch)
            means.append(mean)
            stds.append(std)
        return th.stack(deters, 1), th.stack(stochs, 1), th.stack(means, 1), th.stack(stds, 1)


# --------------------------------------------------------------------------- the whole model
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
    :param reward_input: ``"gru"``, ``"posterior"`` or ``"none"``
    :param task_head: the task model ``p(M | h_t, s_t)`` or ``None``
    :param min_std: latent std floor
    :param embed_size: output size of the state-vector encoder (``hidden_size`` when None)
    :param reward_target: ``"arrival"`` or ``"next"``: which reward the head predicts and, one row earlier, which
        reward the latent reads (see the module docstring)
    :param compile: run the imagination rollout (and the filtering of :meth:`loss`) through ``torch.compile``, with an
        eager fallback; ``SB3_TAD_COMPILE=1``/``0`` overrides it (:func:`compile_setting`)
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
    ) -> None:
        super().__init__()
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
            if self.use_compile:
                name = "imagine" if not feedback_grad else "imagine_feedback_grad"  # one compiled graph per setting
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
        free_nats: float = 1.0,
        kl_balance: float = 0.8,
        kl_scale: float = 1.0,
        kl_form: str = "balanced",
        reward_scale: float = 1.0,
        continue_scale: float = 1.0,
    ) -> WorldModelLosses:
        """Reconstruction + reward + continue + balanced KL with free nats (the task term is added by the caller).

        ``kl_form="balanced"`` (DreamerV2/V3): ``kl_balance`` of the KL trains the prior towards the (stopped)
        posterior, the rest regularises the posterior and is clipped below at ``free_nats`` per step.
        ``kl_form="plain"`` (dreamer-pytorch, the authors' code): ``max(KL(q || p), free_nats)`` per step, with
        gradients into both (``kl_balance`` unused); no gradient at all below ``free_nats``.
        The reward term is masked where the head has no target (see :meth:`reward_targets`).
        """
        B, T = rewards.shape
        embed = self.encoder(observations, (B, T))
        states = self.rssm.observe(embed, actions, rewards, is_first)
        feat = self.features(states.deter, states.stoch)

        recon = self.decoder.loss(feat, observations).mean()
        target, valid = self.reward_targets(rewards, is_first)
        reward_err = (run_mlp(self.reward_head, feat).squeeze(-1) - symlog(target)) ** 2
        reward_loss = 0.5 * (reward_err * valid).sum() / valid.sum().clamp(min=1.0)
        cont_target = 1.0 - is_terminal.float()
        cont_loss = F.binary_cross_entropy_with_logits(run_mlp(self.continue_head, feat).squeeze(-1), cont_target)

        pm, ps = states.post_mean, states.post_std
        qm, qs = states.prior_mean, states.prior_std
        kl_prior = gaussian_kl(pm.detach(), ps.detach(), qm, qs)  # trains the prior
        kl_post = gaussian_kl(pm, ps, qm.detach(), qs.detach())  # regularises the posterior
        # Free nats only on the posterior's regulariser: clamping the prior's term too would stop training the
        # prior whenever the posterior holds under `free_nats` of information (small state vectors), leaving
        # imagination to sample an untrained prior.
        if kl_form == "plain":
            kl_loss = gaussian_kl(pm, ps, qm, qs).clamp(min=free_nats).mean()
        elif kl_form == "balanced":
            kl_loss = kl_balance * kl_prior.mean() + (1 - kl_balance) * kl_post.clamp(min=free_nats).mean()
        else:
            raise ValueError(f"kl_form must be 'balanced' or 'plain', got {kl_form!r}")

        total = recon + reward_scale * reward_loss + continue_scale * cont_loss + kl_scale * kl_loss
        terms = {"recon": recon, "reward": reward_loss, "continue": cont_loss, "kl": kl_loss}
        metrics = {"kl": float(kl_post.detach().mean()), "prior_std": float(qs.detach().mean()), "post_std": float(ps.detach().mean())}
        return WorldModelLosses(total, terms, metrics, states)
