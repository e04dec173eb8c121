"""Observation encoders and decoders of the world model: which keys are images, Dreamer's CNNs, the vector MLP.

The observation's ``"prev_reward"`` and ``"prev_action"`` keys are never encoded: the reward reaches the
model only through the RSSM's reward route, and the action is already an RSSM input.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from torch import nn

from sb3_tad.nets import mlp, run_mlp, symlog
from tad_envs.wrappers import ACTION_KEY, REWARD_KEY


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

