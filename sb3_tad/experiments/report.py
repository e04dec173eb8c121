"""The grid's outputs: the table in the paper's layout (mean +- std over seeds, train / test), JSON and figures."""


from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tad.checkpoints import atomic_write_json


# ----------------------------------------------------------------------------- outputs
def summarize(
    results: Sequence[Mapping[str, Any]], algos: Sequence[str], env_id: str, n_timesteps: int | Mapping[str, int]
) -> dict[str, Any]:
    """Mean and std over seeds of each algorithm's final train / test (and few-shot) returns.

    :param n_timesteps: the budget of every job, or each algorithm's; the summary's ``n_timesteps`` is the common
        budget, None where they differ (each row keeps its own)
    """
    from sb3_tad.experiments.zoo import LABELS

    if isinstance(n_timesteps, Mapping):
        budgets = {algo: int(n_timesteps[algo]) for algo in algos}
    else:
        budgets = dict.fromkeys(algos, int(n_timesteps))
    rows = {}
    for algo in algos:
        runs = [r for r in results if r["job"]["algo"] == algo]
        ok = [r for r in runs if "error" not in r and not r.get("unfinished")]
        row: dict[str, Any] = {"label": LABELS.get(algo, algo), "n_timesteps": budgets[algo],
                               "seeds": [r["job"]["seed"] for r in ok],
                               "failed_seeds": [r["job"]["seed"] for r in runs if "error" in r]}
        # a grid reported while it runs: each unfinished seed's latest evaluation (None before its first)
        unfinished = [r for r in runs if r.get("unfinished")]
        if unfinished:
            row["unfinished"] = [
                {"seed": r["job"]["seed"], **({k: r["curve"][-1][k] for k in ("timesteps", "train", "test")} if r["curve"] else {})}
                for r in unfinished
            ]
        for split in ("train", "test"):
            values = [r["final"][split]["mean"] for r in ok]
            row[split] = {"mean": float(np.mean(values)) if values else None,
                          "std": float(np.std(values)) if values else None, "per_seed": values}
            few = [r["final"][split]["few_shot_means"] for r in ok if r["final"][split]["few_shot_means"]]
            if few:
                row[f"{split}_few_shot"] = [float(np.mean(col)) for col in zip(*few)]
        rows[algo] = row
    common = set(budgets.values())
    return {"env_id": env_id, "n_timesteps": common.pop() if len(common) == 1 else None, "algorithms": rows}


def _cell(stat: Mapping[str, Any]) -> str:
    """``mean ± std`` over seeds; ``mean (n=1)`` for one seed, whose std of 0 is no spread."""
    if stat["mean"] is None:
        return "n/a"
    if len(stat.get("per_seed", ())) == 1:
        return f"{stat['mean']:.1f} (n=1)"
    return f"{stat['mean']:.1f} ± {stat['std']:.1f}"


def markdown_table(summary: Mapping[str, Any]) -> str:
    """The paper's layout (one row per distribution, ``train / test`` per algorithm), then a detail table."""
    rows = summary["algorithms"]
    common = summary["n_timesteps"]
    # each algorithm's budget in its column's name where they differ (PlaNet's CPU budget beside the actors')
    names = {a: r["label"] if common is not None else f"{r['label']} ({r['n_timesteps']} steps)" for a, r in rows.items()}
    head = ["distribution", *(f"{names[a]} train / test" for a in rows)]
    line = [summary["env_id"], *(f"{_cell(r['train'])} / {_cell(r['test'])}" for r in rows.values())]
    budget = f"{common} env steps" if common is not None else "each algorithm's budget of env steps"
    out = [
        f"Zero-shot return after {budget}, mean ± std over seeds (n=1: one seed); each evaluation episode is a "
        "first episode in its task (fresh recurrent state); the learning curves end at these numbers.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        "| " + " | ".join(line) + " |",
        "",
        "| algorithm | train | test | seeds | failed |",
        "|---|---|---|---|---|",
    ]
    for a, r in rows.items():
        out.append(f"| {names[a]} | {_cell(r['train'])} | {_cell(r['test'])} | {len(r['seeds'])} | "
                   f"{', '.join(map(str, r['failed_seeds'])) or '-'} |")
    running = [(r["label"], u) for r in rows.values() for u in r.get("unfinished", ())]
    if running:
        out += ["", "Unfinished jobs, their latest evaluation (1 episode per task along training; not final numbers):", "",
                "| algorithm | seed | env steps | train | test |", "|---|---|---|---|---|"]
        for label, u in running:
            if "timesteps" in u:
                out.append(f"| {label} | {u['seed']} | {u['timesteps']} | {u['train']:.1f} | {u['test']:.1f} |")
            else:
                out.append(f"| {label} | {u['seed']} | not started | | |")
    few = {a: r for a, r in rows.items() if "test_few_shot" in r}
    if few:
        out += ["", "Few-shot (episodes 2, 3... in the same task, state carried over), mean over seeds:", "",
                "| algorithm | train | test |", "|---|---|---|"]
        for r in few.values():
            out.append(f"| {r['label']} | {', '.join(f'{v:.1f}' for v in r.get('train_few_shot', []))} | "
                       f"{', '.join(f'{v:.1f}' for v in r['test_few_shot'])} |")
    return "\n".join(out) + "\n"


def write_outputs(summary: Mapping[str, Any], results: Sequence[Mapping[str, Any]], out_dir: Path) -> list[Path]:
    """``results.md``, ``results.json`` (summary + every job's numbers) and ``learning_curves.png`` (once a job has
    an evaluation to draw).

    :return: the files written
    """
    from sb3_tad.experiments.plots import plot_learning_curves
    from sb3_tad.experiments.zoo import LABELS

    (out_dir / "results.md").write_text(markdown_table(summary))
    atomic_write_json(out_dir / "results.json", {"summary": summary, "jobs": list(results)})
    curves: dict[str, list[list[dict[str, Any]]]] = {}
    budgets: dict[str, int] = {}
    for r in results:
        if "error" not in r and r["curve"]:  # a job not yet evaluated has no point to draw
            label = LABELS.get(r["job"]["algo"], r["job"]["algo"])
            curves.setdefault(label, []).append(r["curve"])
            budgets[label] = int(r["job"]["n_timesteps"])
    written = [out_dir / "results.md", out_dir / "results.json"]
    if curves:
        written.append(plot_learning_curves(curves, out_dir / "learning_curves.png",
                                            title=f"{summary['env_id']} (zero-shot)", budget=budgets))
    return written


def write_figures(
    results: Sequence[Mapping[str, Any]], out_dir: Path, env_kwargs: Mapping[str, Any] | None = None
) -> list[Path]:
    """For the first finished seed of each algorithm, on the test split: speed vs time (speed tasks only),
    settled speed vs target speed (tasks with a target speed only) and the t-SNE of the recurrent state
    (recurrent models only), in ``figures/``.

    :return: the PNGs written
    """
    from sb3_tad.experiments import plots
    from sb3_tad.experiments.evaluation import load_run

    written: list[Path] = []
    seen: set[str] = set()
    for r in results:
        algo = r["job"]["algo"]
        if "error" in r or algo in seen or not Path(r.get("model_path", "")).is_file():
            continue
        seen.add(algo)
        env_id = r["job"]["env_id"]
        model, kw = load_run(algo, env_id, model_path=r["model_path"], device="cpu")
        kw["env_kwargs"] = {**kw["env_kwargs"], **(env_kwargs or {})}
        label = f"{algo} (seed {r['job']['seed']}) on {env_id}, test tasks"
        params = r["final"]["test"]["tasks"][0]["params"]
        if any(key in params for key in (*plots.SPEED_TARGET_KEYS, "direction")):
            try:
                traces = plots.speed_traces(model, env_id, "test", **kw)
                written.append(plots.plot_speed_vs_time(traces, out_dir / "figures" / f"speed_{algo}.png", title=label))
            except ValueError:
                traces = None  # the env exposes no speed (e.g. Pendulum's "a" is an angle bound)
            if traces is not None and any(key in params for key in plots.SPEED_TARGET_KEYS):
                written.append(plots.plot_speed_vs_target(traces, out_dir / "figures" / f"goal_speed_{algo}.png",
                                                          title=label))
        # Drop the steps before the latent has seen rewards (at most half of an episode).
        skip = min(10, int(r["final"]["test"]["tasks"][0]["lengths"][0][0]) // 2)
        try:
            z, labels, names = plots.collect_latents(model, env_id, "test", skip=skip, **kw)
            colours = plots.latent_colours(env_id, "test", kw["env_kwargs"])
            written.append(plots.plot_latent_embedding(z, labels, out_dir / "figures" / f"latents_{algo}.png", names,
                                                       title=label, **colours))
        except TypeError:
            pass  # a Markov policy has no latent
    return written


