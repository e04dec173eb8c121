"""Does a reward-informed world model predict the next reward from the state, or copy the reward it was fed?

With ``reward_input="gru"`` (the paper's Eq. 5) the GRU reads ``r_{t-1}`` and the reward head predicts ``r_t``
from ``(h_t, s_t)``. Rewards change slowly along an episode, so "``r_t`` ~ ``r_{t-1}``" is a cheap fit of the reward
loss. If the head leans on it, imagination inherits it: from a zero-reward start the imagined rewards stay near zero
whatever the actor does, and the return gradient that should teach it to reach the reward is small.

Two measurements on replayed sequences of a saved model (its replay buffer is needed):

* **filtering**: the reward head's error (symlog MSE) along the replayed sequences with the true reward input, with
  it zeroed and with it shuffled across sequences, and on the prior's latent instead of the posterior's (what an
  imagined step sees), against the variance of the target (the error of a constant);
* **one imagined step** (``"gru"`` only): from the same posterior latents and the actor's mode action, the predicted
  next reward when the fed-in previous reward is 0, the true one, or the largest reward in the batch; split into
  rewarded and unrewarded start rows. A head that reads the state gives nearly the same value in all three.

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


@th.no_grad()
def reward_shortcut(model: TAD, n_sequences: int = 256, max_rows: int = 512, seed: int = 0) -> dict[str, Any]:
    """The two measurements above on ``n_sequences`` sequences of ``model.seq_len`` rows from its replay buffer."""
    th.manual_seed(seed)
    wm = model.policy.world_model
    rssm = wm.rssm
    data = model.replay_buffer.sample(n_sequences, model.seq_len)
    B, T = data.rewards.shape
    embed = wm.encoder(data.observations, (B, T))
    target = symlog(data.rewards.float())
    valid = 1.0 - data.is_first.float()  # the padding reward at episode starts is not a target

    def mse(feat: th.Tensor) -> float:
        err = (run_mlp(wm.reward_head, feat).squeeze(-1) - target) ** 2
        return float((err * valid).sum() / valid.sum())

    def filtered(rewards_in: th.Tensor) -> tuple[float, th.Tensor, float]:
        states = rssm.observe(embed, data.actions, rewards_in, data.is_first, sample=False)
        feat = wm.features(states.deter, states.stoch)
        # the head on the prior's latent at the same h_t: what one imagined step sees (no o_t, and for
        # "posterior" no r_t either)
        return mse(feat), feat, mse(wm.features(states.deter, states.prior_mean))

    mse_true, feat, mse_prior = filtered(data.rewards)
    out: dict[str, Any] = {
        "reward_input": model.reward_input,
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
    if model.reward_input != "gru":
        return out  # imagination feeds no reward: nothing to copy from

    feat = feat.reshape(B * T, -1)
    rewards = data.rewards.reshape(B * T).float()
    r_max = float(rewards.max())
    split = {"rewarded": rewards > 0.1 * max(r_max, 1e-8), "unrewarded": rewards == 0}
    out["imagined_step"] = {}
    for name, rows in split.items():
        f, r = feat[rows][:max_rows], rewards[rows][:max_rows].unsqueeze(-1)
        if f.shape[0] == 0:
            out["imagined_step"][name] = {"rows": 0}
            continue
        deter, stoch = f[:, : rssm.deter_size], f[:, rssm.deter_size :]
        action, _ = model.policy.actor(f, deterministic=True)
        row: dict[str, Any] = {"rows": int(f.shape[0]), "true_reward": float(r.mean())}
        for label, fed in (("fed_zero", th.zeros_like(r)), ("fed_true", r), ("fed_max", th.full_like(r, r_max))):
            next_deter = rssm.gru_step(deter, stoch, rssm.img_inputs(action, fed))
            prior_mean, _ = rssm.prior(next_deter)
            row[label] = float(wm.predict_reward(wm.features(next_deter, prior_mean)).mean())
        out["imagined_step"][name] = row
    out["imagined_step"]["max_reward"] = r_max
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("model", help="a saved TAD / Dreamer / DreamerWithReward .zip")
    parser.add_argument("--replay", required=True, help="its replay buffer (.pkl, from save_replay_buffer)")
    parser.add_argument("--sequences", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    model = TAD.load(args.model, device="cpu")
    model.load_replay_buffer(args.replay)
    out = {"model": args.model, **reward_shortcut(model, args.sequences, seed=args.seed)}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
