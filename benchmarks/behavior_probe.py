"""Behaviour learning alone on a frozen world model: does the critic stay consistent with the imagined rewards?

Loads a saved TAD / Dreamer model and its replay buffer, re-initialises the behaviour learner (actor, critics,
return normaliser; ``--keep`` keeps the saved one) with the given ``policy_kwargs`` overrides, and runs ``--updates``
behaviour updates from replayed posterior states while the world model stays frozen. Every ``--every`` updates it
prints a JSON line:

* ``value``: the critic's mean value on replayed posterior states;
* ``value_if_consistent``: the mean imagined reward per step over the horizon divided by ``1 - gamma``, the value
  a critic consistent with the imagined rewards would have if the policy kept earning them. A critic far above it
  bootstraps on itself (overestimation); the actor, which backpropagates the critic's values through the dynamics,
  then chases it;
* ``imagined_reward``, ``return_scale``, ``actor_entropy`` and ``saturated`` (share of pre-tanh action means
  above 2 in absolute value on the replayed states).

The row of update 0 measures the behaviour before any update (with ``--keep``, the saved one), with the value and
the replayed reward per training task as well; ``--keep --updates 0`` only diagnoses a saved model.

Usage::

    python -m benchmarks.behavior_probe <ckpt>/model.zip --replay <ckpt>/replay_buffer.pkl --updates 600 \\
        --policy-kwargs '{"reward_feedback_grad": false}' --out probe.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch as th

from sb3_tad import TAD
from sb3_tad.behavior import Behavior, ImaginationSettings
from sb3_tad.world_model import run_mlp, symexp


def _replay_states(model: TAD, n_sequences: int) -> tuple[th.Tensor, th.Tensor]:
    wm = model.policy.world_model
    data = model.replay_buffer.sample(n_sequences, model.seq_len)
    with th.no_grad():
        out = wm.loss(data.observations, data.actions, data.rewards, data.is_first, data.is_terminal)
    feat = wm.features(out.states.deter, out.states.stoch)
    return feat.reshape(-1, feat.shape[-1]), data.rewards.reshape(-1).float()


def measure(model: TAD, settings: ImaginationSettings, n_sequences: int = 32) -> dict[str, Any]:
    """The current behaviour's critic and actor on replayed states and one imagined rollout (nothing is updated):
    mean value overall and per training task, mean imagined reward per step, saturation."""
    behavior, wm = model.policy.behavior, model.policy.world_model
    data = model.replay_buffer.sample(n_sequences, model.seq_len)
    with th.no_grad():
        out = wm.loss(data.observations, data.actions, data.rewards, data.is_first, data.is_terminal)
        feat = wm.features(out.states.deter, out.states.stoch)
        value = symexp(run_mlp(behavior.critic, feat).squeeze(-1))  # (B, T)
        flat = feat.reshape(-1, feat.shape[-1])[: settings.n_starts]
        deter_size = wm.rssm.deter_size
        imagined = wm.imagine(flat[:, :deter_size], flat[:, deter_size:], data.rewards.reshape(-1)[: settings.n_starts].float(),
                              behavior.actor, settings.horizon)  # fmt: skip
        mean, _ = behavior.actor._stats(feat.reshape(-1, feat.shape[-1]))
    task = data.task_id.reshape(data.rewards.shape[0], -1)[:, 0] if data.task_id is not None else None
    per_task = {}
    if task is not None:
        for k in sorted(set(task.tolist())):
            rows = task == k
            per_task[int(k)] = {"value": float(value[rows].mean()), "replay_reward": float(data.rewards[rows].float().mean())}
    imagined_reward = float(imagined.rewards[1:].mean())
    return {
        "value": float(value.mean()), "value_if_consistent": imagined_reward / (1.0 - model.gamma),
        "imagined_reward": imagined_reward, "replay_reward": float(data.rewards.float().mean()),
        "saturated": float((mean.abs() > 2).float().mean()), "per_task": per_task,
    }  # fmt: skip


def probe(
    model: TAD, updates: int, every: int, policy_kwargs: dict[str, Any], keep: bool = False, seed: int = 0
) -> list[dict[str, Any]]:
    """Run the behaviour updates; returns the rows described in the module docstring."""
    th.manual_seed(seed)
    policy = model.policy
    if not keep:
        # network overrides (actor_dist, actor_layers, reward_feedback_grad) go to Behavior, the rest to its config
        overrides = dict(policy_kwargs)
        kwargs = dict(actor_layers=policy.actor_layers, actor_dist=policy.actor_dist, reward_feedback_grad=policy.reward_feedback_grad)
        kwargs.update({k: overrides.pop(k) for k in list(overrides) if k in kwargs})
        config = {**dataclasses.asdict(policy.behavior.config), **overrides}
        policy.behavior = Behavior(policy.world_model.feat_dim, policy.action_dim, policy.hidden_size, config=config, **kwargs)
    behavior, wm = policy.behavior, policy.world_model
    settings = behavior.imagination_settings(model.gamma, model.tau, model.grad_clip, use_continue=False)
    rows = [{"update": 0, **measure(model, settings)}]
    print(json.dumps(rows[-1]), flush=True)
    for update in range(1, updates + 1):
        feat, rewards = _replay_states(model, model.batch_size)
        metrics = behavior.update(wm, feat.detach(), rewards, settings)
        if update % every == 0 or update == updates:
            feat, _ = _replay_states(model, 32)
            with th.no_grad():
                value = float(symexp(run_mlp(behavior.critic, feat).squeeze(-1)).mean())
                mean, _ = behavior.actor._stats(feat)
            rows.append({
                "update": update, "value": value,
                "value_if_consistent": metrics["imagined_reward"] / (1.0 - model.gamma),
                "imagined_reward": metrics["imagined_reward"], "imagined_return": metrics["imagined_return"],
                "return_scale": metrics["return_scale"], "actor_entropy": metrics["actor_entropy"],
                "saturated": float((mean.abs() > 2).float().mean()),
            })  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("model", help="a saved TAD / Dreamer .zip")
    parser.add_argument("--replay", required=True, help="its replay buffer (.pkl)")
    parser.add_argument("--updates", type=int, default=600)
    parser.add_argument("--every", type=int, default=100)
    parser.add_argument("--policy-kwargs", default="{}", help="Behavior overrides as JSON (reward_feedback_grad, actor_dist, or a behavior_kwargs key)")
    parser.add_argument("--keep", action="store_true", help="continue the saved behaviour instead of a fresh one")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="append the rows here (JSON lines)")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    model = TAD.load(args.model, device="cpu")
    model.load_replay_buffer(args.replay)
    model.policy.world_model.requires_grad_(False)
    rows = probe(model, args.updates, args.every, json.loads(args.policy_kwargs), args.keep, args.seed)
    if args.out:
        with args.out.open("a") as f:
            for row in rows:
                f.write(json.dumps({"model": args.model, "policy_kwargs": json.loads(args.policy_kwargs), **row}) + "\n")
    return rows


if __name__ == "__main__":
    main()
