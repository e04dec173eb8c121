"""The learning ladder: short, seeded learning checks that decide TAD's defaults, each beside SB3's SAC.

Each rung is one env (optionally pinned to one task) and a budget; each variant is a zoo algorithm with
hyperparameter overrides. A (rung, variant) pair is a grid of :mod:`sb3_tad.experiments.grid` jobs (one per seed), so every
job checkpoints each ``eval_freq`` steps and a rerun of the same command resumes where it stopped. The table
(``ladder.json`` and ``ladder.md``) is rebuilt from whatever jobs have finished.

==========  ======================================  ==========  ====================================================
rung        env                                     budget      question
==========  ======================================  ==========  ====================================================
R1          TadCheetahSpeed-v0 pinned to a = 0.5    20k         a task whose reward random actions reach
R2          TadCheetahSpeed-v0 pinned to a = 2.0    50k         exploring into a reward random actions never reach
R3a         TadHalfCheetahFwdBack-v0, direction +1  40k         plain running from a dense reward
R3          TadHalfCheetahFwdBack-v0                50k         task visible only through the reward
==========  ======================================  ==========  ====================================================

R4 (task inference in isolation) is the toy distribution of ``tests/test_tad_learning.py`` (``ToySpeedEnv``: the
goal's sign and size show only in the reward), 1500 env steps with that test's preset (a small network and the
balanced KL, named: under the plain KL's 3 free nats the toy's prior barely trains), zero-shot on its test goals:
``--rungs R4`` runs TAD-CE, Dreamer w/ r and Dreamer in this process (about a minute each) and appends one JSON line
per (learner, seed) to ``<out>/R4/results.jsonl``; ``--rungs R4 --variants ...`` runs the named model-based variants
instead, their overrides laid over the test's preset (to dissect what a default change does to task inference).

Usage (one torch thread per job; the run folder belongs outside the work tree)::

    python -m benchmarks.ladder --rungs R3 R3a --variants sac dreamer tad tad_next tad_post_next --seeds 0 \\
        --out $HOME/tad-runs/ladder --max-workers 2
    python -m benchmarks.ladder --out $HOME/tad-runs/ladder --table-only --copy-to benchmarks/results/ladder
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tad.experiments.grid import _run_local, interrupt_on_sigterm, make_jobs


@dataclass(frozen=True)
class Rung:
    env_id: str
    n_timesteps: int
    task: Mapping[str, Any] | None = None
    eval_freq: int = 10_000
    question: str = ""


RUNGS: dict[str, Rung] = {
    "R1": Rung("TadCheetahSpeed-v0", 20_000, {"a": 0.5, "b": 0.2}, 5_000, "learn a task random actions reach"),
    "R2": Rung("TadCheetahSpeed-v0", 50_000, {"a": 2.0, "b": 0.2}, 10_000, "explore into an unreached reward"),
    "R3a": Rung("TadHalfCheetahFwdBack-v0", 40_000, {"direction": 1}, 10_000, "run from a dense reward"),
    "R3": Rung("TadHalfCheetahFwdBack-v0", 50_000, None, 10_000, "task visible only through the reward"),
}

_MUJOCO_SIZES = "deter_size=100, stoch_size=30, hidden_size=100"
_DMC_SIZES = "deter_size=128, stoch_size=32, hidden_size=128"


@dataclass(frozen=True)
class Variant:
    algo: str
    params: Mapping[str, Any] = field(default_factory=dict)
    # policy_kwargs entries added to the YAML's sizes (rl_zoo3 reads policy_kwargs as one string)
    policy_kwargs: str = ""
    note: str = ""


# dreamer-pytorch's Gaussian collection noise, as SB3 action noise (rl_zoo3 builds a NormalActionNoise from these)
_NOISE_03: Mapping[str, Any] = {"noise_type": "normal", "noise_std": 0.3}

# the two KLs the ladder compared: dreamer-pytorch's / the authors' and DreamerV3's (the class default)
_AUTHORS_KL: Mapping[str, Any] = {"kl_form": "plain", "free_nats": 3.0, "kl_scale": 0.5}
_BALANCED_KL: Mapping[str, Any] = {"kl_form": "balanced", "free_nats": 1.0, "kl_scale": 1.0}

VARIANTS: dict[str, Variant] = {
    "sac": Variant("sac", note="SB3 SAC, the zoo's settings"),
    "dreamer": Variant("dreamer", note="no reward input, no task term"),
    "dreamer_r": Variant("dreamer_r", note="GRU reward input, no task term"),
    "tad": Variant("tad", note="class defaults"),
    "tad_gru": Variant("tad", {"reward_input": "gru"}, note="Eq. 5's GRU route, reward timing 'arrival'"),
    "tad_next": Variant(
        "tad", {"reward_input": "gru"}, "reward_target='next'", note="GRU reads the latest reward, head predicts the next"
    ),
    "tad_post_arrival": Variant(
        "tad", {"reward_input": "posterior"}, "reward_target='arrival'", note="posterior route, reward timing 'arrival'"
    ),
    "tad_post_next": Variant("tad", {"reward_input": "posterior"}, "reward_target='next'", note="the authors' route"),
    "tad_none": Variant("tad", {"reward_input": None}, note="task term only"),
    "tad_dreamer_actor": Variant(
        "tad", _NOISE_03, "actor_dist='dreamer', actor_layers=4", note="dreamer-pytorch's actor and collection noise"
    ),
    "dreamer_dreamer_actor": Variant(
        "dreamer", _NOISE_03, "actor_dist='dreamer', actor_layers=4", note="dreamer-pytorch's actor and collection noise"
    ),
    "dreamer_post": Variant("dreamer", {"reward_input": "posterior"}, note="the default posterior route, no task term"),
    "tad_bounded_actor": Variant("tad", {}, "actor_dist='bounded_normal'", note="DreamerV3's actor"),
    "tad_feedback_grad": Variant("tad", {}, "reward_feedback_grad=True", note="imagined rewards fed back with their gradient"),
    "tad_auto_entropy": Variant(
        "tad", {"behavior_kwargs": {"actor_entropy": "auto_0.1", "entropy_lr": 1.5e-3}},
        note="learned entropy weight (SAC's rule) at train_freq x SAC's pace (the class default from 3e51dae)",
    ),
    "tad_fixed_entropy": Variant(
        "tad", {"behavior_kwargs": {"actor_entropy": 3e-4, "entropy_lr": None}}, note="fixed entropy weight 3e-4 (before 3e51dae)"
    ),
    "tad_noise": Variant("tad", _NOISE_03, note="collection noise 0.3 (SB3 action noise)"),
    # train ratio and imagination size (issue 14): fewer or cheaper updates per env step, judged per wall-clock second
    "tad_tf10": Variant("tad", {"train_freq": 10}, note="one update per 10 env steps (default 5)"),
    "tad_tf10_b32": Variant("tad", {"train_freq": 10, "batch_size": 32}, note="one update per 10 steps, 32 sequences"),
    "tad_ae_tf10": Variant(
        "tad", {"train_freq": 10, "behavior_kwargs": {"actor_entropy": "auto_0.1", "entropy_lr": 3e-3}},
        note="learned entropy weight, one update per 10 env steps (entropy_lr keeps SAC's pace per env step)",
    ),
    "tad_img128_h10": Variant(
        "tad", {"behavior_kwargs": {"imagination_batch": 128, "imagination_horizon": 10}}, note="imagine 128 starts x 10 steps"
    ),
    "tad_img64_h10": Variant(
        "tad", {"behavior_kwargs": {"imagination_batch": 64, "imagination_horizon": 10}}, note="imagine 64 starts x 10 steps"
    ),
    # TAD-SC's positives (the paper's temperature 0.1 kept: a variant's task_loss_kwargs replace the YAML's)
    "tad_sc": Variant("tad_sc", note="TAD-SC, every same-task step of the batch a positive (the class default)"),
    "tad_sc_per_step": Variant(
        "tad_sc", {"task_loss_kwargs": {"sc_temperature": 0.1, "sc_positives": "per_step"}},
        note="TAD-SC, the authors' form: contrast per time step, one positive per anchor",
    ),
    "tad_authors_loss": Variant(
        "tad", {"world_model_kwargs": dict(_AUTHORS_KL), "task_loss_kwargs": {"weight": 0.25}},
        note="the authors' loss balance: plain KL, 3 free nats, task weight 0.5 on their scale",
    ),
    "tad_authors_kl": Variant(
        "tad", {"world_model_kwargs": dict(_AUTHORS_KL)},
        note="the authors' KL (plain, 3 free nats) with our task weight 1 (the class default at f32e006)",
    ),
    # the class default's KL, named for runs beside the other
    "tad_balanced_kl": Variant(
        "tad", {"world_model_kwargs": dict(_BALANCED_KL)},
        note="DreamerV3's balanced KL (0.8 to the prior), 1 free nat on the posterior side, unit weight",
    ),
    "tad_plain_kl_1nat": Variant(
        "tad", {"world_model_kwargs": {**_AUTHORS_KL, "free_nats": 1.0}},
        note="the authors' plain KL with 1 free nat (which of floor and form matters)",
    ),
    "dreamer_balanced_kl": Variant(
        "dreamer", {"world_model_kwargs": dict(_BALANCED_KL)},
        note="Dreamer with DreamerV3's balanced KL (0.8 to the prior), 1 free nat on the posterior side, unit weight",
    ),
    "dreamer_authors_kl": Variant(
        "dreamer", {"world_model_kwargs": dict(_AUTHORS_KL)},
        note="Dreamer with the authors' KL (plain, 3 free nats): the world-model loss is shared, so a KL default moves both",
    ),
}


def _hyperparams(rung: Rung, variant: Variant) -> dict[str, Any]:
    params = dict(variant.params)
    if variant.policy_kwargs:
        sizes = _MUJOCO_SIZES if "HalfCheetah" in rung.env_id else _DMC_SIZES
        params["policy_kwargs"] = f"dict({sizes}, {variant.policy_kwargs})"
    return params


def run(
    rungs: Sequence[str],
    variants: Sequence[str],
    seeds: Sequence[int],
    out: Path,
    max_workers: int = 2,
    eval_episodes: int = 1,
    final_episodes: int = 3,
    n_timesteps: int | None = None,
) -> None:
    """Run (or resume) every (rung, variant, seed) job, ``max_workers`` at a time, one torch thread each.

    :param n_timesteps: replaces every rung's budget (smoke runs; the table then answers no rung's question)
    """
    jobs = []
    for rung_name in rungs:
        rung = RUNGS[rung_name]
        if n_timesteps is not None:
            rung = Rung(rung.env_id, n_timesteps, rung.task, min(rung.eval_freq, n_timesteps), rung.question)
        for name in variants:
            variant = VARIANTS[name]
            env_kwargs = {"task": dict(rung.task)} if rung.task else {}
            jobs += make_jobs(
                [variant.algo], seeds, rung.env_id, rung.n_timesteps, str(out / rung_name / name),
                {variant.algo: _hyperparams(rung, variant)}, eval_freq=rung.eval_freq, eval_episodes=eval_episodes,
                final_episodes=final_episodes, env_kwargs=env_kwargs, threads=1,
            )  # fmt: skip
    # seed-major across rungs and variants too: a stopped ladder holds comparable first seeds
    jobs.sort(key=lambda j: j.seed)
    todo = [j for j in jobs if not j.result_path.is_file()]
    print(f"{len(jobs)} ladder jobs, {len(jobs) - len(todo)} finished; running {len(todo)} with {max_workers} workers", flush=True)
    if todo:
        _run_local(todo, max_workers, 60.0, lambda line: print(line, flush=True))


R4_LEARNERS = ("tad", "dreamer_r", "dreamer")


def r4_kwargs(name: str) -> dict[str, Any]:
    """A variant's constructor arguments on R4: its overrides laid over the toy test's preset.

    Nested settings (``behavior_kwargs``, ``policy_kwargs``...) are merged key by key, so a variant that changes the
    KL keeps the preset's small network. Zoo-only settings (collection noise) have no meaning here and are refused.
    """
    from tests.test_tad_learning import LEARN

    variant = VARIANTS[name]
    if variant.algo == "sac" or any(k.startswith("noise_") for k in variant.params):
        raise ValueError(f"R4 runs the model-based learners' own settings; variant {name!r} needs the zoo ({dict(variant.params)})")
    kwargs: dict[str, Any] = {k: dict(v) if isinstance(v, Mapping) else v for k, v in LEARN.items()}
    overrides = dict(variant.params)
    if variant.policy_kwargs:  # the zoo's string form, e.g. "reward_target='next'"
        overrides["policy_kwargs"] = eval(f"dict({variant.policy_kwargs})", {})  # noqa: S307 (our own table)
    for key, value in overrides.items():
        kwargs[key] = {**kwargs.get(key, {}), **value} if isinstance(value, Mapping) else value
    return kwargs


def run_r4(seeds: Sequence[int], out: Path, steps: int = 1500, variants: Sequence[str] = R4_LEARNERS) -> None:
    """The toy rung: each variant and seed once (lines already in ``results.jsonl`` are skipped)."""
    import torch as th

    from sb3_tad import TAD, Dreamer, DreamerWithReward
    from tests.test_tad_learning import _zero_shot_return
    from tests.toy_envs import ToySpeedEnv

    th.set_num_threads(1)
    classes = {"tad": TAD, "tad_sc": TAD, "dreamer_r": DreamerWithReward, "dreamer": Dreamer}
    settings = {name: r4_kwargs(name) for name in variants}  # refuse a bad variant before any run
    path = out / "R4" / "results.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    done = {(r["variant"], r["seed"]) for r in map(json.loads, path.read_text().splitlines())} if path.exists() else set()
    for seed in seeds:
        for name in variants:
            if (name, seed) in done:
                continue
            algo = VARIANTS[name].algo
            extra = {"task_loss": "sc"} if algo == "tad_sc" else {}
            model = classes[algo]("MultiInputPolicy", ToySpeedEnv(), seed=seed, **extra, **settings[name]).learn(steps)
            row = {"variant": name, "seed": seed, "steps": steps, "test_return": _zero_shot_return(model)}
            with path.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)


def table(out: Path) -> dict[str, Any]:
    """Collect every finished job under ``out`` into rows per (rung, variant): final deterministic returns."""
    rows: dict[str, dict[str, Any]] = {}
    for result_path in sorted(out.glob("*/*/jobs/*/result.json")):
        rung, variant = result_path.parts[-5], result_path.parts[-4]
        result = json.loads(result_path.read_text())
        final = result["final"]["train"]
        row = rows.setdefault(f"{rung}/{variant}", {"rung": rung, "variant": variant, "seeds": [], "return": [], "tasks": [], "curves": []})
        row["seeds"].append(result["job"]["seed"])
        row["return"].append(final["mean"])
        row["tasks"].append([t["mean"] for t in final["tasks"]])
        row["curves"].append([(p["timesteps"], p.get("train")) for p in result["curve"]])
        row["wall_s"] = row.get("wall_s", 0.0) + result["train_seconds"]
        row["hyperparams"] = result["job"]["hyperparams"]
    r4 = out / "R4" / "results.jsonl"
    for line in (r4.read_text().splitlines() if r4.exists() else []):
        result = json.loads(line)
        row = rows.setdefault(f"R4/{result['variant']}", {"rung": "R4", "variant": result["variant"], "seeds": [], "return": [], "tasks": [], "curves": []})
        row["seeds"].append(result["seed"])
        row["return"].append(result["test_return"])
        row["tasks"].append([])
    for row in rows.values():
        row["mean"], row["std"], row["n"] = float(np.mean(row["return"])), float(np.std(row["return"])), len(row["return"])
    return {"rungs": {k: vars(v) for k, v in RUNGS.items()}, "rows": rows}


def markdown(summary: Mapping[str, Any]) -> str:
    lines = [
        "| rung | variant | final return (mean ± std) | n | per seed | per task (seed order) | train min per job | setting |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key in sorted(summary["rows"]):
        row = summary["rows"][key]
        spread = f"{row['mean']:.1f} ± {row['std']:.1f}" if row["n"] > 1 else f"{row['mean']:.1f}"
        per_seed = ", ".join(f"s{s}: {r:.1f}" for s, r in zip(row["seeds"], row["return"]))
        tasks = "; ".join("/".join(f"{x:.0f}" for x in t) for t in row["tasks"])
        setting = VARIANTS[row["variant"]].note if row["variant"] in VARIANTS else ""
        if row["rung"] == "R4":
            setting = f"toy distribution (the test's preset, the variant's overrides over it), zero-shot test return; {setting}"
        minutes = f"{row['wall_s'] / row['n'] / 60:.0f}" if "wall_s" in row else ""
        lines.append(f"| {row['rung']} | {row['variant']} | {spread} | {row['n']} | {per_seed} | {tasks} | {minutes} | {setting} |")
    return "\n".join(lines) + "\n"


def write_table(out: Path, copy_to: Path | None = None) -> dict[str, Any]:
    summary = table(out)
    for folder in [out] + ([copy_to] if copy_to else []):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "ladder.json").write_text(json.dumps(summary, indent=1))
        (folder / "ladder.md").write_text(markdown(summary))
    if copy_to:  # the learning curves of every job, small JSON lines
        for curve in out.glob("*/*/jobs/*/curve.jsonl"):
            dest = copy_to / "curves" / curve.parts[-5] / curve.parts[-4] / f"{curve.parts[-2]}.jsonl"
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(curve, dest)
    return summary


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rungs", nargs="+", default=list(RUNGS), choices=[*RUNGS, "R4"])
    parser.add_argument(
        "--variants", nargs="+", default=None, choices=list(VARIANTS),
        help="default: sac dreamer tad (R4: tad dreamer_r dreamer)",
    )  # fmt: skip
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--out", required=True, type=Path, help="run folder (rerun the same command to resume)")
    parser.add_argument("--max-workers", type=int, default=2)
    parser.add_argument("--eval-episodes", type=int, default=1, help="episodes per evaluation along the curve")
    parser.add_argument("--final-episodes", type=int, default=3, help="episodes per task of the final evaluation")
    parser.add_argument("--table-only", action="store_true", help="only rebuild the table from finished jobs")
    parser.add_argument("-n", "--n-timesteps", type=int, default=None, help="replace every rung's budget (smoke runs)")
    parser.add_argument("--copy-to", type=Path, default=None, help="also write the table and curves here")
    args = parser.parse_args(argv)
    if not args.table_only:
        interrupt_on_sigterm()
        try:
            if "R4" in args.rungs:
                run_r4(args.seeds, args.out, args.n_timesteps or 1500, args.variants or R4_LEARNERS)
            rungs = [r for r in args.rungs if r != "R4"]
            if rungs:
                variants = args.variants or ["sac", "dreamer", "tad"]
                run(rungs, variants, args.seeds, args.out, args.max_workers, args.eval_episodes, args.final_episodes,
                    args.n_timesteps)
        except KeyboardInterrupt:
            raise SystemExit(130) from None  # the jobs' checkpoints stay; rerun the same command to resume
    summary = write_table(args.out, args.copy_to)
    print(markdown(summary))


if __name__ == "__main__":
    main()
