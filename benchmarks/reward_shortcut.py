"""Does a reward-informed world model predict rewards from the state, or lean on the reward it is fed?

With ``reward_input="gru"`` the GRU reads an earlier reward and the head predicts the next one; rewards change
slowly along an episode, so "the next reward ~ the last one" is a cheap fit of the reward loss. Three measurements
on replayed sequences of a saved model (its replay buffer is needed):

* **filtering**: the reward head's error (symlog MSE, on the head's own targets, ``WorldModel.reward_targets``) with
  the true reward input, with it zeroed and with it shuffled across sequences, and on the prior's latent (what an
  imagined step sees), against the target's variance (the error of a constant). This does *not* tell copying from
  task inference: where the task is visible only through the reward, a head that infers the task correctly also
  fails once its reward input is zeroed.
* **action sensitivity** (the discriminating one): imagine ``horizon`` steps from replayed posterior states with the
  actor's mode actions, and measure ``|d (sum of imagined rewards) / d a_0|``, the gradient that teaches the actor,
  split into rewarded and unrewarded start rows. A head that only copies its input gives ~0 from unrewarded
  starts: no action can raise the imagined reward there. A head that reads the state gives a gradient anywhere.
* **one imagined step** (``"gru"`` only): the predicted reward of the next imagined state when the reward the GRU
  is fed is 0, the start row's own reward, or the largest reward in the batch.

Usage::

    python -m benchmarks.reward_shortcut runs/.../jobs/tad_s0/ckpt_10000/model.zip \\
        --replay runs/.../jobs/tad_s0/ckpt_10000/replay_buffer.pkl
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

import torch as th

from sb3_tad import TAD
from sb3_tad.world_model import run_mlp, symlog


def action_sensitivity(model: TAD, feat: th.Tensor, start_reward: th.Tensor, horizon: int = 5) -> float:
    """Mean ``|d sum_k r_k / d a_0|`` over start states ``feat`` (``(n, F)``), actions the actor's mode."""
    wm, actor = model.policy.world_model, model.policy.actor
    rssm = wm.rssm
    first: list[th.Tensor] = []

    def act(f: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        action = actor.mode(f)
        if not first:
            action = action.detach().requires_grad_(True)
            first.append(action)
        return action, th.zeros(f.shape[0])

    with th.enable_grad():
        imagined = wm.imagine(
            feat[:, : rssm.deter_size], feat[:, rssm.deter_size :], start_reward, act, horizon,
            noise=th.zeros(horizon, feat.shape[0], rssm.stoch_size),
        )  # fmt: skip
        (grad,) = th.autograd.grad(imagined.rewards[1:].sum(), first[0])
    return float(grad.abs().sum(-1).mean())


def reward_shortcut(model: TAD, n_sequences: int = 256, max_rows: int = 512, seed: int = 0, horizon: int = 5) -> dict[str, Any]:
    """The measurements above on ``n_sequences`` sequences of ``model.seq_len`` rows from its replay buffer."""
    th.manual_seed(seed)
    wm = model.policy.world_model
    rssm = wm.rssm
    data = model.replay_buffer.sample(n_sequences, model.seq_len)
    B, T = data.rewards.shape
    with th.no_grad():
        embed = wm.encoder(data.observations, (B, T))
    target, valid = wm.reward_targets(data.rewards, data.is_first)
    target = symlog(target)

    def mse(feat: th.Tensor) -> float:
        err = (run_mlp(wm.reward_head, feat).squeeze(-1) - target) ** 2
        return float((err * valid).sum() / valid.sum())

    @th.no_grad()
    def filtered(rewards_in: th.Tensor) -> tuple[float, th.Tensor, float]:
        states = rssm.observe(embed, data.actions, rewards_in, data.is_first, sample=False)
        feat = wm.features(states.deter, states.stoch)
        # the head on the prior's latent at the same h_t: what one imagined step sees
        return mse(feat), feat, mse(wm.features(states.deter, states.prior_mean))

    wm.requires_grad_(False)
    try:
        mse_true, feat, mse_prior = filtered(data.rewards)
        out: dict[str, Any] = {
            "reward_input": model.reward_input,
            "reward_target": wm.reward_target,
            "sequences": B,
            "rows": B * T,
            "share_rewarded_rows": float((data.rewards > 0).float().mean()),
            "filtering": {
                "target_variance": float(target[valid.bool()].var()),
                "mse_true_input": mse_true,
                "mse_prior_latent": mse_prior,
                "mse_zeroed_input": filtered(th.zeros_like(data.rewards))[0],
                "mse_shuffled_input": filtered(data.rewards[th.randperm(B)])[0],
            },
        }
        feat = feat.reshape(B * T, -1)
        rewards = data.rewards.reshape(B * T).float()
        r_max = float(rewards.max())
        split = {"rewarded": rewards > 0.1 * max(r_max, 1e-8), "unrewarded": rewards == 0}
        out["action_sensitivity"] = {"horizon": horizon}
        out["imagined_step"] = {"max_reward": r_max}
        for name, rows in split.items():
            f, r = feat[rows][:max_rows], rewards[rows][:max_rows]
            out["action_sensitivity"][name] = {"rows": int(f.shape[0])}
            if f.shape[0] == 0:
                continue
            out["action_sensitivity"][name]["grad_abs"] = action_sensitivity(model, f, r, horizon)
            if model.reward_input != "gru":
                continue  # imagination feeds no reward: nothing to vary
            deter, stoch = f[:, : rssm.deter_size], f[:, rssm.deter_size :]
            with th.no_grad():
                action = model.policy.actor.mode(f)
                row: dict[str, Any] = {"rows": int(f.shape[0]), "start_row_reward": float(r.mean())}
                for label, fed in (("fed_zero", th.zeros_like(r)), ("fed_start_row", r), ("fed_max", th.full_like(r, r_max))):
                    next_deter, next_stoch = rssm.img_step(deter, stoch, action, fed.unsqueeze(-1), None)
                    row[label] = float(wm.predict_reward(wm.features(next_deter, next_stoch)).mean())
            out["imagined_step"][name] = row
    finally:
        wm.requires_grad_(True)
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("model", help="a saved TAD / Dreamer / DreamerWithReward .zip")
    parser.add_argument("--replay", required=True, help="its replay buffer (.pkl, from save_replay_buffer)")
    parser.add_argument("--sequences", type=int, default=256)
    parser.add_argument("--horizon", type=int, default=5, help="imagined steps of the action-sensitivity measure")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    model = TAD.load(args.model, device="cpu")
    model.load_replay_buffer(args.replay)
    out = {"model": args.model, **reward_shortcut(model, args.sequences, seed=args.seed, horizon=args.horizon)}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
