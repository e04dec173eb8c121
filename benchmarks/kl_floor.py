"""How often does the KL sit under its free-nats floor? Per-step KL(posterior || prior) of saved models on their replay.

With ``kl_form="plain"`` (the authors' form) a step whose KL is under ``free_nats`` gives neither the prior nor the
posterior any gradient, so the share of such steps is the share of the data the prior does not learn from; with
``"balanced"`` (the default) only the posterior's regulariser is floored and the prior learns from every step. For each
checkpoint folder (``model.zip`` and ``replay_buffer.pkl``, as the grid and the ladder write them) it filters
``--batches`` replayed batches (seeded) and prints one JSON line: the mean and median per-step KL, the share of
steps under the floor (``below_floor``) and the KL setting the model trained with.

Usage::

    python -m benchmarks.kl_floor $HOME/tad-runs/ladder14c/R3/tad_authors_kl/jobs/tad_s0/ckpt_50000 \\
        $HOME/tad-runs/ladder14c/R1/dreamer_authors_kl/jobs/dreamer_s0/ckpt_20000 --algos tad dreamer
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_tad.experiments.zoo import algorithm_class
from sb3_tad.world_model import gaussian_kl


def kl_floor(model: Any, batches: int = 4, batch_size: int = 50, seed: int = 0) -> dict[str, Any]:
    """Per-step KL statistics of ``model``'s world model on ``batches`` batches of its own replay buffer."""
    wm, cfg = model.policy.world_model, model.policy.world_model.loss_config
    th.manual_seed(seed)
    kls = []
    with th.no_grad():
        for _ in range(batches):
            batch = model.replay_buffer.sample(batch_size, model.seq_len)
            states = wm.loss(batch.observations, batch.actions, batch.rewards, batch.is_first, batch.is_terminal).states
            kls.append(gaussian_kl(states.post_mean, states.post_std, states.prior_mean, states.prior_std).flatten())
    kl = th.cat(kls).numpy()
    return {
        "kl_mean": float(kl.mean()),
        "kl_median": float(np.median(kl)),
        "below_floor": float(np.mean(kl < cfg.free_nats)),
        "kl_form": cfg.kl_form,
        "free_nats": cfg.free_nats,
        "steps": int(kl.size),
    }


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+", type=Path, help="folders holding model.zip and replay_buffer.pkl")
    parser.add_argument("--algos", nargs="+", default=["tad"], help="zoo name per checkpoint (one name: all of them)")
    parser.add_argument("--batches", type=int, default=4)
    parser.add_argument("--batch-size", type=int, default=50)
    args = parser.parse_args(argv)
    algos = args.algos * len(args.checkpoints) if len(args.algos) == 1 else args.algos
    if len(algos) != len(args.checkpoints):
        parser.error(f"--algos names {len(args.algos)} algorithms for {len(args.checkpoints)} checkpoints")
    th.set_num_threads(1)
    rows = []
    for folder, algo in zip(args.checkpoints, algos):
        for name in ("model.zip", "replay_buffer.pkl"):
            if not (folder / name).is_file():
                parser.error(f"{folder} has no {name} (a grid or ladder checkpoint folder holds both)")
        model = algorithm_class(algo).load(folder / "model.zip", device="cpu")
        if not hasattr(model.policy, "world_model"):
            parser.error(f"{algo!r} has no world model (the TAD family's members have one)")
        model.load_replay_buffer(folder / "replay_buffer.pkl")
        row = {"checkpoint": str(folder), "algo": algo, **kl_floor(model, args.batches, args.batch_size)}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


if __name__ == "__main__":
    main()
