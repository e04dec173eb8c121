"""The recurrent state-space model (RSSM): one filtering step, one prior step, and the filtering loop.

Reward input (``reward_input``), the route by which the latent reads rewards:

* ``"gru"`` -- the paper's Eq. 5: the GRU reads a reward together with ``s_{t-1}`` and ``a_{t-1}``;
* ``"posterior"`` -- the authors' public code: ``q(s_t | h_t, o_t, r)``; the prior, which imagination samples,
  must then predict the reward-relevant part of ``s_t`` without it;
* ``None`` -- plain Dreamer: the reward is only a prediction target.

:class:`sb3_tad.world_model.WorldModel` owns an RSSM and rolls it forward in imagination; acting
(:class:`sb3_tad.policies.TADPolicy`) runs :meth:`RSSM.obs_step` once per env step.
"""

from __future__ import annotations

from typing import Literal, NamedTuple, Optional

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_tad.nets import _compiled_call, compiling, elu, mlp, run_mlp, symlog

RewardInput = Optional[Literal["gru", "posterior"]]
# None: the latent reads no reward (Dreamer); the one "off" value, as for ``task_loss``
REWARD_INPUTS = ("gru", "posterior", None)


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
    :param reward_input: ``"gru"``, ``"posterior"`` or ``None`` (see the module docstring)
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
            hint = " (None turns the reward input off)" if reward_input == "none" else ""
            raise ValueError(f"reward_input must be one of {REWARD_INPUTS}, got {reward_input!r}{hint}")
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

        :param reward: ``(n, 1)`` the reward the new latent reads (:meth:`latent_rewards`; ignored for ``None``)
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
        None for ``reward_input=None``."""
        if self.reward_input is None:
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
        if compiling(self, "filter"):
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

