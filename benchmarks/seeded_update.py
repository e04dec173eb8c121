"""The losses of seeded TAD updates, as JSON: a fixed reference for changes that must not change behaviour.

Builds ``TAD`` (or a variant) on a state env with a fixed seed, collects ``--steps`` env steps with updates as
configured, then runs ``--updates`` more updates on the same replay and prints every ``train/`` value they log.
Two commits (or the eager and the compiled path) computing the same algorithm print the same numbers up to float
rounding; ``--compare A.json B.json`` prints the largest relative difference per key.

``--compile updates`` runs the ``--updates`` measured updates through ``torch.compile`` (policy kwarg ``compile``)
after an eager collection phase, so both runs fill the same replay: the losses then differ by float rounding only.
``--compile all`` compiles the collection phase's updates too; the policy then acts with weights that differ by
rounding, the env trajectories part, and the losses differ by far more than rounding (chaos, not a wrong compile).

Usage::

    python -m benchmarks.seeded_update --out /tmp/before.json
    python -m benchmarks.seeded_update --out /tmp/after.json
    python -m benchmarks.seeded_update --compare /tmp/before.json /tmp/after.json
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

import tad_envs  # noqa: F401  (registers the ids)


def seeded_updates(
    env_id: str = "TadHalfCheetahFwdBack-v0", steps: int = 600, updates: int = 5, seed: int = 0, compile: str = "off", **kwargs: Any
) -> dict[str, list[float]]:
    """``train/`` values of ``updates`` updates after ``steps`` seeded env steps (one torch thread).

    :param compile: ``"off"``, ``"updates"`` (only the measured updates compiled) or ``"all"``
    """
    from sb3_tad import TAD

    th.set_num_threads(1)
    params: dict[str, Any] = dict(learning_starts=400, batch_size=8, seq_len=16, train_freq=10, seed=seed,
                  behavior_kwargs=dict(imagination_batch=64), policy_kwargs=dict(deter_size=32, stoch_size=8, hidden_size=32))  # fmt: skip
    for key, value in kwargs.items():  # the grouped settings are merged key by key, the rest replaced
        params[key] = {**params[key], **value} if key in ("behavior_kwargs", "policy_kwargs") else value
    if compile not in ("off", "updates", "all"):
        raise ValueError(f"compile must be 'off', 'updates' or 'all', got {compile!r}")
    params["policy_kwargs"] = {**params["policy_kwargs"], "compile": compile != "off"}
    model = TAD("MultiInputPolicy", env_id, **params)
    wm = model.policy.world_model
    if compile == "updates":
        wm.use_compile = wm.rssm.use_compile = False
    model.learn(steps)
    if compile == "updates":
        wm.use_compile = wm.rssm.use_compile = True
    out: dict[str, list[float]] = {}
    for _ in range(updates):
        model.train(gradient_steps=1, batch_size=model.batch_size)
        for key, value in model.logger.name_to_value.items():
            if key.startswith("train/") and key != "train/n_updates":
                out.setdefault(key, []).append(float(value))
    return out


def compare(a: dict[str, list[float]], b: dict[str, list[float]]) -> dict[str, float]:
    """Largest relative difference per key present in both."""
    diffs = {}
    for key in sorted(set(a) & set(b)):
        x, y = np.asarray(a[key]), np.asarray(b[key])
        diffs[key] = float(np.max(np.abs(x - y) / np.maximum(np.abs(x), 1e-8)))
    return diffs


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env-id", default="TadHalfCheetahFwdBack-v0")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kwargs", default="{}", help="TAD keyword arguments as JSON (behavior_kwargs and policy_kwargs merge into the defaults)")
    parser.add_argument("--compile", choices=("off", "updates", "all"), default="off", help="torch.compile (see above)")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--compare", nargs=2, type=Path, default=None, metavar=("A", "B"))
    args = parser.parse_args(argv)
    if args.compare:
        print(json.dumps(compare(*(json.loads(p.read_text()) for p in args.compare)), indent=1))
        return
    out = seeded_updates(args.env_id, args.steps, args.updates, args.seed, args.compile, **json.loads(args.kwargs))
    text = json.dumps(out, indent=1)
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
