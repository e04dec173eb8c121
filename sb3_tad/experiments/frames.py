"""Real against imagined frames of a pixel TAD run: the world model filters the first ``context`` real frames with
the posterior, then predicts open-loop with the prior and the real actions (Dreamer's videos)."""

from __future__ import annotations

import os
from pathlib import Path
from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_tad.experiments.evaluation import EnvSpec, make_eval_env
from sb3_tad.experiments.mpl import _pyplot, _save


def imagine_frames(
    model: BaseAlgorithm,
    env: EnvSpec,
    split: str = "test",
    task_id: int = 0,
    context: int = 5,
    horizon: int = 15,
    image_key: str | None = None,
    deterministic: bool = True,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Real frames of an episode and the world model's open-loop prediction of them.

    The posterior filters the first ``context`` frames; from there the prior rolls forward with the
    actions the agent really took (and, for ``reward_input="gru"``, its own predicted rewards), and the
    decoder renders each imagined latent.

    :return: ``(real, imagined)``, both uint8 ``(context + horizon, H, W, 3)``; the first ``context``
        imagined frames are reconstructions
    """
    import torch as th

    from sb3_tad.policies import TADPolicy

    policy = getattr(model, "policy", None)
    if not isinstance(policy, TADPolicy):
        raise TypeError(f"imagined frames need a TAD-family model (a world model), got {type(model).__name__}")
    wm = policy.world_model
    keys = list(wm.decoder.cnns.keys())
    if not keys:
        raise ValueError("the model was trained on state observations: there are no frames to imagine (use a pixel env)")
    key = image_key or keys[0]
    if key not in keys:
        raise ValueError(f"unknown image key {key!r}: the decoder renders {keys}")
    if context < 1 or horizon < 1:
        raise ValueError(f"context and horizon must be >= 1, got {context} and {horizon}")

    venv = make_eval_env(env, split, model.observation_space, 1, env_kwargs)
    steps = context + horizon
    obs_seq: list[dict[str, np.ndarray]] = []
    actions: list[np.ndarray] = []
    try:
        venv.env_method("pin_task", task_id, indices=[0])
        venv.seed(seed)
        obs = venv.reset()
        state, start = None, np.ones(1, dtype=bool)
        for _ in range(steps):
            obs_seq.append({k: np.asarray(v)[0] for k, v in obs.items()})
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=deterministic)
            # The RSSM's action input of the next row is the scaled action the policy took.
            actions.append(np.asarray(state.prev_action)[0].copy())
            obs, _, done, _ = venv.step(action)
            start = np.zeros(1, dtype=bool)
            if done[0]:
                break
    finally:
        venv.close()
    T = len(obs_seq)
    if T <= context:
        raise ValueError(f"the episode ended after {T} steps, not longer than context={context}")

    device = policy.device
    with th.no_grad():
        batch = {k: th.as_tensor(np.stack([o[k] for o in obs_seq]))[None].to(device) for k in obs_seq[0]}
        # Row t's action input is the action taken at t-1 (zero at the first row).
        act = np.zeros((1, T, policy.action_dim), np.float32)
        act[0, 1:] = np.stack(actions[: T - 1])
        act_t = th.as_tensor(act, device=device)
        rewards = batch["prev_reward"].float().reshape(1, T)
        is_first = th.zeros(1, T, device=device)
        is_first[0, 0] = 1.0
        embed = wm.encoder(batch, (1, T))
        rssm = wm.rssm
        post = rssm.observe(embed[:, :context], act_t[:, :context], rewards[:, :context], is_first[:, :context], sample=False)
        feats = wm.features(post.deter[0], post.stoch[0])  # (context, F) reconstructions
        recorded = iter(act_t[0, context:])  # the episode's own actions drive the imagined rows

        def replay_actor(feat: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
            return next(recorded).unsqueeze(0), feat.new_zeros(1)

        horizon = T - context
        imagined = wm.imagine(
            post.deter[:, -1], post.stoch[:, -1], rewards[:, context - 1], replay_actor, horizon,
            noise=th.zeros(horizon, 1, rssm.stoch_size, device=device),  # prior means
        )
        all_feat = th.cat([feats, imagined.feats[1:, 0]], 0)  # (T, F)
        pred = wm.decoder.cnns[key](all_feat)  # (T, C, H, W) in [-0.5, 0.5]
    imagined = ((pred.clamp(-0.5, 0.5) + 0.5) * 255).round().byte().permute(0, 2, 3, 1).cpu().numpy()
    real = np.stack([o[key] for o in obs_seq])
    if real.shape[1] in (1, 3) and real.shape[-1] not in (1, 3):  # channel-first observations
        real = real.transpose(0, 2, 3, 1)
    return real.astype(np.uint8), imagined


def plot_frame_strip(real: np.ndarray, imagined: np.ndarray, path: str | os.PathLike, context: int | None = None, every: int = 1) -> Path:
    """Two rows of frames: real (top) and imagined (bottom); a red line marks where imagination starts."""
    if real.shape != imagined.shape:
        raise ValueError(f"real {real.shape} and imagined {imagined.shape} frames differ in shape")
    idx = np.arange(0, len(real), every)
    plt = _pyplot()
    fig, axes = plt.subplots(2, len(idx), figsize=(1.2 * len(idx), 2.7), squeeze=False)
    for col, t in enumerate(idx):
        for row, frames in enumerate((real, imagined)):
            ax = axes[row][col]
            ax.imshow(frames[t].squeeze())
            ax.set_xticks([])
            ax.set_yticks([])
            if context is not None and t == context:
                for spine in ax.spines.values():
                    spine.set_color("red")
                    spine.set_linewidth(2)
        axes[0][col].set_title(str(t), fontsize=7)
    axes[0][0].set_ylabel("real", fontsize=8)
    axes[1][0].set_ylabel("imagined", fontsize=8)
    return _save(fig, path)
