"""Seconds per update at dreamer-pytorch's sizes: our TAD beside dreamer-pytorch's own update, in one process.

dreamer-pytorch (yusukeurakami/dreamer-pytorch, the code the paper's authors built on) is not vendored: pass a
checkout of it with ``--reference``. Its update is the body of its ``main.py`` training loop, run on its own
modules (``models.py``) and helpers (``utils.py``): world model (symbolic encoder and decoder, reward model, KL with
3 free nats), then the actor through ``imagine_ahead`` over a 15-step horizon from all 49 x 50 posterior states, then
the value model; latent overshooting off (its default). Its replay sampling is replaced by random chunks of the
state observation's shape (sampling is a small share of an update at these sizes; ours includes its own).

Ours is ``TAD.train(gradient_steps=1)`` at the same sizes (``benchmarks.throughput``'s ``a_dreamer_pytorch``: deter
200, stoch 30, hidden 200, embedding 1024, batch 50 x 50, 15 imagined steps from all 2500 states), eager or
compiled, on a replay filled with random actions of ``TadCheetahSpeed-v0``. It does more per update than the
reference (a task head, a target critic, the reward input, normalised returns).

The two alternate in rounds (``--updates`` timed after ``--warmup`` per round, the order swapped each round), so
both see the same machine load; the ratio is the median over rounds of the per-round median ratio.

Usage (the checkout is read-only input; ``cv2`` and ``plotly``, imported by its ``utils.py`` for plots only, are
replaced by empty modules when missing)::

    MUJOCO_GL=egl OMP_NUM_THREADS=1 python -m benchmarks.reference_update --reference /path/to/dreamer-pytorch \\
        --threads 1 --rounds 4 --out benchmarks/results/reference_update.json
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import statistics
import subprocess
import sys
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch as th
from torch.nn import functional as F

SIZES = dict(belief_size=200, state_size=30, hidden_size=200, embedding_size=1024, batch_size=50, chunk_size=50, horizon=15)


def _import_reference(path: Path) -> tuple[types.ModuleType, types.ModuleType]:
    """dreamer-pytorch's ``models`` and ``utils`` modules, from a checkout."""
    if not (path / "models.py").is_file() or not (path / "utils.py").is_file():
        raise FileNotFoundError(f"{path} is not a dreamer-pytorch checkout: models.py and utils.py are missing")
    for name in ("cv2", "plotly", "plotly.graph_objs", "plotly.graph_objs.scatter"):  # plotting only
        try:
            importlib.import_module(name)
        except ImportError:
            stub = types.ModuleType(name)
            stub.Scatter = stub.Line = None  # the names utils.py imports
            sys.modules[name] = stub
    sys.path.insert(0, str(path))
    try:
        return importlib.import_module("models"), importlib.import_module("utils")
    finally:
        sys.path.remove(str(path))


class ReferenceUpdate:
    """One training iteration of dreamer-pytorch's ``main.py`` (world model, actor, value), on random chunks."""

    def __init__(self, models: types.ModuleType, utils: types.ModuleType, obs_size: int, action_size: int, seed: int = 0) -> None:
        th.manual_seed(seed)
        s = SIZES
        self.m, self.u = models, utils
        self.transition = models.TransitionModel(s["belief_size"], s["state_size"], action_size, s["hidden_size"], s["embedding_size"], "elu")
        self.observation = models.ObservationModel(True, obs_size, s["belief_size"], s["state_size"], s["embedding_size"], "relu")
        self.reward = models.RewardModel(s["belief_size"], s["state_size"], s["hidden_size"], "elu")
        self.encoder = models.Encoder(True, obs_size, s["embedding_size"], "relu")
        self.actor = models.ActorModel(s["belief_size"], s["state_size"], s["hidden_size"], action_size, "elu")
        self.value = models.ValueModel(s["belief_size"], s["state_size"], s["hidden_size"], "elu")
        self.param_list = [
            *self.transition.parameters(), *self.observation.parameters(), *self.reward.parameters(), *self.encoder.parameters()
        ]  # fmt: skip
        # main.py's defaults: learning rates 1e-3 / 8e-5 / 8e-5, Adam eps 1e-7, gradient clip 100
        self.model_opt = th.optim.Adam(self.param_list, lr=1e-3, eps=1e-7)
        self.actor_opt = th.optim.Adam(self.actor.parameters(), lr=8e-5, eps=1e-7)
        self.value_opt = th.optim.Adam(self.value.parameters(), lr=8e-5, eps=1e-7)
        self.free_nats = th.full((1,), 3.0)
        b, t = s["batch_size"], s["chunk_size"]
        gen = th.Generator().manual_seed(seed)
        # (time, batch, ...) as its replay returns them
        self.obs = th.randn(t, b, obs_size, generator=gen)
        self.actions = th.rand(t, b, action_size, generator=gen) * 2 - 1
        self.rewards = th.rand(t, b, generator=gen)
        self.nonterminals = th.ones(t, b, 1)

    def __call__(self) -> None:
        m, u, s = self.m, self.u, SIZES
        bottle, kl = m.bottle, th.distributions.kl_divergence
        normal = th.distributions.Normal
        b = s["batch_size"]
        init_belief, init_state = th.zeros(b, s["belief_size"]), th.zeros(b, s["state_size"])
        beliefs, _, prior_means, prior_stds, posterior_states, posterior_means, posterior_stds = self.transition(
            init_state, self.actions[:-1], init_belief, bottle(self.encoder, (self.obs[1:],)), self.nonterminals[:-1]
        )
        observation_loss = (
            F.mse_loss(bottle(self.observation, (beliefs, posterior_states)), self.obs[1:], reduction="none").sum(dim=2).mean(dim=(0, 1))
        )
        reward_loss = F.mse_loss(bottle(self.reward, (beliefs, posterior_states)), self.rewards[:-1], reduction="none").mean(dim=(0, 1))
        div = kl(normal(posterior_means, posterior_stds), normal(prior_means, prior_stds)).sum(dim=2)
        kl_loss = th.max(div, self.free_nats).mean(dim=(0, 1))
        self.model_opt.zero_grad()
        (observation_loss + reward_loss + kl_loss).backward()
        th.nn.utils.clip_grad_norm_(self.param_list, 100.0, norm_type=2)
        self.model_opt.step()

        model_modules = self.transition.modules + self.encoder.modules + self.observation.modules + self.reward.modules
        with th.no_grad():
            actor_states, actor_beliefs = posterior_states.detach(), beliefs.detach()
        with u.FreezeParameters(model_modules):
            img_beliefs, img_states, _, _ = u.imagine_ahead(actor_states, actor_beliefs, self.actor, self.transition, s["horizon"])
        with u.FreezeParameters(model_modules + self.value.modules):
            img_reward = bottle(self.reward, (img_beliefs, img_states))
            value_pred = bottle(self.value, (img_beliefs, img_states))
        returns = u.lambda_return(img_reward, value_pred, bootstrap=value_pred[-1], discount=0.99, lambda_=0.95)
        actor_loss = -th.mean(returns)
        self.actor_opt.zero_grad()
        actor_loss.backward()
        th.nn.utils.clip_grad_norm_(self.actor.parameters(), 100.0, norm_type=2)
        self.actor_opt.step()

        value_dist = normal(bottle(self.value, (img_beliefs.detach(), img_states.detach())), 1)
        value_loss = -value_dist.log_prob(returns.detach()).mean(dim=(0, 1))
        self.value_opt.zero_grad()
        value_loss.backward()
        th.nn.utils.clip_grad_norm_(self.value.parameters(), 100.0, norm_type=2)
        self.value_opt.step()


def run(reference: Path, threads: int, rounds: int, warmup: int, updates: int, compile_ours: bool) -> dict[str, Any]:
    from benchmarks.throughput import MAIN_ENV, _time_call, build_model, update_configs

    if warmup < 1 or updates < 1:
        raise ValueError(f"warmup and updates must be >= 1, got {warmup} and {updates}")

    th.set_num_threads(threads)
    models, utils = _import_reference(reference)
    cfg = update_configs()["a_dreamer_pytorch"]
    if compile_ours:
        cfg = {**cfg, "policy_kwargs": {**cfg["policy_kwargs"], "compile": True}}
    ours_model = build_model(cfg, fill_steps=2 * cfg["batch_size"] * cfg["seq_len"])
    obs_size = int(ours_model.observation_space["obs"].shape[0])  # the state vector (the Dict's other entry: the reward)
    action_size = int(ours_model.action_space.shape[0])
    theirs = ReferenceUpdate(models, utils, obs_size, action_size)

    def ours() -> None:
        ours_model.train(gradient_steps=1, batch_size=cfg["batch_size"])

    per_round = []
    for r in range(rounds):
        order = [("ours", ours), ("dreamer_pytorch", theirs)]
        if r % 2:
            order.reverse()
        row = {"round": r, "load_1min": os.getloadavg()[0]}
        for name, fn in order:
            for _ in range(warmup - 1):  # _time_call warms up once more itself
                fn()
            row[name] = _time_call(fn, min_time=0.0, min_reps=updates)
        per_round.append(row)
        print(json.dumps(row), flush=True)
    ratio = statistics.median(row["dreamer_pytorch"] / row["ours"] for row in per_round)
    return {
        "env_id": MAIN_ENV,
        "obs_size": obs_size,
        "action_size": action_size,
        "sizes": SIZES,
        "threads": threads,
        "compiled_ours": compile_ours,
        "warmup": warmup,
        "updates": updates,
        "rounds": per_round,
        "ours_s": statistics.median(row["ours"] for row in per_round),
        "dreamer_pytorch_s": statistics.median(row["dreamer_pytorch"] for row in per_round),
        "speedup": ratio,
        "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip() or None,
        "torch": th.__version__,
        "cpu": platform.processor() or platform.machine(),
        "reference": str(reference),
    }


def markdown(result: dict[str, Any]) -> str:
    mode = "compiled" if result["compiled_ours"] else "eager"
    loads = [row["load_1min"] for row in result["rounds"]]
    return "\n".join([
        f"{result['threads']} torch thread(s), {len(result['rounds'])} rounds x {result['updates']} timed updates "
        f"({result['warmup']} warm-up), load {min(loads):.1f}-{max(loads):.1f}; ours {mode}.",
        "",
        "| update | s / update (median of round medians) |",
        "|---|---|",
        f"| dreamer-pytorch's own | {result['dreamer_pytorch_s']:.3f} |",
        f"| ours ({mode}) | {result['ours_s']:.3f} |",
        f"| speed-up (median of per-round ratios) | {result['speedup']:.2f}x |",
        "",
    ])  # fmt: skip


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reference", type=Path, required=True, help="a dreamer-pytorch checkout (models.py, utils.py)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--compile", action="store_true", help="time our compiled update (policy_kwargs compile=True)")
    parser.add_argument("--out", type=Path, default=None, help="JSON path (a .md table is written next to it)")
    args = parser.parse_args(argv)
    result = run(args.reference, args.threads, args.rounds, args.warmup, args.updates, args.compile)
    table = markdown(result)
    print(table)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
        args.out.with_suffix(".md").write_text(table)
    return result


if __name__ == "__main__":
    main()
