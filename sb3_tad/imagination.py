"""Learning in imagination: latent rollouts, lambda-returns and percentile return normalisation.

Alignment (DreamerV3): an imagined trajectory is a list of states ``z_0 .. z_H`` (``z_0`` a posterior
state from replay). ``rewards[k]`` is the reward predicted for *arriving* at ``z_k`` (the world model's
reward head at ``z_k``, matching the replay rows' ``r_{t-1}``), ``discounts[k]`` is ``gamma`` times the
predicted continuation at ``z_k`` and ``values[k] = V(z_k)``.
"""

from __future__ import annotations

import torch as th
from torch import nn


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
