"""The trained agents that ship (``trained/<env id>/<algo>.zip``) keep loading with the current code."""

from __future__ import annotations

import io
import json
import shutil
import zipfile
from types import SimpleNamespace

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy

import tad_envs  # noqa: F401
from sb3_tad.experiments import demo, trained, zoo
from sb3_tad.experiments.evaluation import main as evaluation_main
from sb3_tad.experiments.evaluation import make_eval_env

SHIPPED = trained.shipped_agents(trained.TRAINED_DIR)
FWD_BACK = "TadHalfCheetahFwdBack-v0"


def test_the_ladder_agents_ship():
    assert {(env, algo) for env, algo, _ in SHIPPED} >= {(FWD_BACK, "tad"), (FWD_BACK, "sac"), (FWD_BACK, "dreamer")}


@pytest.mark.parametrize("env_id,algo", [(env, algo) for env, algo, _ in SHIPPED])
def test_shipped_agent_loads_and_predicts_reproducibly(env_id, algo):
    entry = trained.check_agent(trained.TRAINED_DIR, env_id, algo)  # load, metadata, two fresh loads act alike
    path = trained.agent_path(trained.TRAINED_DIR, env_id, algo)
    assert path.stat().st_size < 3_000_000
    with zipfile.ZipFile(path) as archive:
        sizes = {info.filename: info.file_size for info in archive.infolist()}
    assert all(size < 64_000 for name, size in sizes.items() if name != "policy.pth"), sizes  # optimisers emptied
    assert entry["source"] and entry["commit"] and len(entry["commit"]) == 40 and entry["env_steps"] > 0
    for split in ("train", "test"):
        assert {"mean", "std", "tasks"} <= set(entry["results"][split])


def _copy(tmp_path):
    folder = tmp_path / "trained"
    shutil.copytree(trained.TRAINED_DIR / FWD_BACK, folder / FWD_BACK)
    return folder


def _restamp(folder, algo):
    """Make the copy's metadata describe the (damaged) file, so that only loading can fail."""
    meta_path = folder / FWD_BACK / trained.METADATA
    meta = json.loads(meta_path.read_text())
    path = trained.agent_path(folder, FWD_BACK, algo)
    meta[algo].update(sha256=trained.sha256(path), size_bytes=path.stat().st_size)
    meta_path.write_text(json.dumps(meta))


@pytest.mark.parametrize("algo", ["tad", "sac"])
def test_check_fails_when_a_shipped_file_stops_loading(tmp_path, algo):
    folder = _copy(tmp_path)
    trained.check_agent(folder, FWD_BACK, algo, n_steps=2)  # the intact copy passes
    path = trained.agent_path(folder, FWD_BACK, algo)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(ValueError, match="not the file its metadata describes"):
        trained.check_agent(folder, FWD_BACK, algo, n_steps=2)
    _restamp(folder, algo)
    with pytest.raises(Exception):  # TAD: "corrupt checkpoint ..."; SAC: SB3's own zip error
        trained.check_agent(folder, FWD_BACK, algo, n_steps=2)


def test_check_fails_when_a_parameter_is_renamed(tmp_path):
    # what a refactor that forgets sb3_tad/legacy.py does to a shipped file
    folder = _copy(tmp_path)
    path = trained.agent_path(folder, FWD_BACK, "tad")
    with zipfile.ZipFile(path) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    params = th.load(io.BytesIO(members["policy.pth"]), weights_only=True)
    name = next(k for k in params if k.startswith("world_model."))
    params["renamed." + name] = params.pop(name)
    buffer = io.BytesIO()
    th.save(params, buffer)
    members["policy.pth"] = buffer.getvalue()
    with zipfile.ZipFile(path, "w") as archive:
        for member, blob in members.items():
            archive.writestr(member, blob)
    _restamp(folder, "tad")
    with pytest.raises(Exception, match="renamed"):
        trained.check_agent(folder, FWD_BACK, "tad", n_steps=2)


def test_shipped_agent_runs_under_evaluate_policy():
    model = trained.load_agent(trained.agent_path(trained.TRAINED_DIR, FWD_BACK, "tad"), "tad")
    mean, _ = evaluate_policy(model, make_eval_env(FWD_BACK, "test", model, task_id=1), n_eval_episodes=1)
    assert np.isfinite(mean)


def test_a_shipped_agent_that_acts_otherwise_than_recorded_is_refused(tmp_path):
    folder = tmp_path / "trained"
    shutil.copytree(trained.TRAINED_DIR, folder)
    metadata = trained.read_metadata(folder, FWD_BACK)
    actions = np.asarray(metadata["sac"]["reference"]["actions"])
    actions[3] += 10 * trained.PROBE_ATOL
    metadata["sac"]["reference"]["actions"] = actions.tolist()
    (folder / FWD_BACK / trained.METADATA).write_text(json.dumps(metadata))
    with pytest.raises(AssertionError, match="differ from the recorded reference"):
        trained.check_agent(folder, FWD_BACK, "sac", n_steps=2)


def _skip_unless_recorded_here(ref):
    """Exact returns hold only where the reference was recorded: skip elsewhere, naming what differs."""
    here = trained.machine()
    if here != ref["machine"]:
        differ = {k: (ref["machine"].get(k), v) for k, v in here.items() if ref["machine"].get(k) != v}
        pytest.skip(f"returns recorded on another machine or library build {differ}: a rollout's floats drift there")


def test_evaluation_cli_reproduces_the_recorded_numbers(capsys):
    entry = trained.read_metadata(trained.TRAINED_DIR, FWD_BACK)["tad"]
    ev, ref = entry["evaluation"], entry["reference"]
    results = evaluation_main(
        ["--algo", "tad", "--env", FWD_BACK, "-f", str(trained.TRAINED_DIR), "--splits", "test",
         "--n-episodes", str(ev["n_episodes"]), "--seed", str(ev["seed"])]
    )  # fmt: skip
    assert "| **test** | **all 2 tasks** |" in capsys.readouterr().out
    returns = [t.mean for t in results["test"].tasks]
    assert len(returns) == len(ref["test"]) and np.all(np.isfinite(returns))
    _skip_unless_recorded_here(ref)
    assert returns == pytest.approx(ref["test"], abs=1e-6)


def test_zoo_enjoy_runs_a_shipped_agent(capsys):
    zoo.enjoy(["--algo", "sac", "--env", FWD_BACK, "-f", str(trained.TRAINED_DIR), "-n", "3", "--deterministic"])
    out = capsys.readouterr().out
    assert f"sac/{FWD_BACK}_1/{FWD_BACK}.zip" in out  # rl_zoo3 loaded the shipped file through the staged layout


def test_set_option_replaces_every_spelling():
    assert zoo._set_option(["-f", "trained", "--algo", "tad"], ("-f", "--folder"), "/x") == ["--algo", "tad", "--folder", "/x"]
    assert zoo._set_option(["--folder=trained"], ("-f", "--folder"), "/x") == ["--folder", "/x"]


def test_demo_prints_the_shipped_table_beside_the_papers(capsys):
    th_threads = th.get_num_threads()
    try:
        demo.main(["--no-train", "--shipped-episodes", "1"])
    finally:
        th.set_num_threads(th_threads)
    out = capsys.readouterr().out
    assert "| TAD-CE |" in out and "| Dreamer |" in out and "| SAC |" in out
    assert "1455.8" in out and "127.4" in out and "1541.5" in out  # the paper's numbers (SPEC-envs.md)
    # the note names every shipped agent's source (a ladder run or a grid's best seed) and says that this table's
    # episodes are not the run's own evaluation, which the 'at training's end' column shows
    sources = {e["source"] for e in trained.read_metadata(trained.TRAINED_DIR, FWD_BACK).values()}
    note = out[out.index("What these agents are:"):]
    assert sources and all(src in note for src in sources), (sources, note)
    assert "not the paper's budget" in note and "1 episode(s) per task instead, so the two differ" in note


def test_demo_note_by_default_says_the_table_replays_the_runs_own_evaluation(tmp_path):
    folder = _copy(tmp_path)  # SAC alone: its 5 episodes per task take seconds
    meta_path = folder / FWD_BACK / trained.METADATA
    entry = json.loads(meta_path.read_text())["sac"]
    meta_path.write_text(json.dumps({"sac": entry}))
    report = trained.shipped_report(FWD_BACK, folder)
    note = report[report.index("What these agents are:"):]
    assert "the table replays its episode seeds, so the two agree" in note and "differ" not in note
    header, row = (
        [c.strip() for c in line.strip("| ").split("|")]
        for line in report.splitlines() if line.startswith(("| agent |", "| SAC |"))
    )  # fmt: skip
    cells = dict(zip(header, row))
    assert cells["agent"] == "SAC" and report.splitlines()[0].endswith(" 5 episode(s) per task:")  # the run's own
    _skip_unless_recorded_here(entry["reference"])
    per_task = [float(cells[t]) for t in ("forward", "backward")]
    assert per_task == pytest.approx(entry["reference"]["test"], abs=0.05)
    assert float(cells["test (mean ± std)"].split(" ± ")[0]) == pytest.approx(float(cells["at training's end"]), abs=0.05)


def test_cheetah_speed_table_sets_the_shipped_agent_beside_the_papers_test_returns():
    report = trained.shipped_report("TadCheetahSpeed-v0", trained.TRAINED_DIR, n_episodes=1)
    assert "paper (1e6 env steps, pixels, 5 seeds)" in report
    for label, value in (("TAD-CE", "909.8"), ("TAD-SC", "906.7"), ("Dreamer", "3.0")):
        assert f"| {label} (not shipped) |" in report and report.count(value) >= 1, (label, report)


def test_a_table_of_many_tasks_gives_the_worst_and_best_task_instead_of_a_column_each():
    tasks = [SimpleNamespace(name=f"velocity={v / 10:g}", mean=0.0 - v, zero_shot=[0.0]) for v in range(30)]
    result = SimpleNamespace(split="test", tasks=tasks, mean=-14.5, std=8.7)
    entry = {"label": "TAD-CE", "results": {"test": {"mean": -14.5}}, "env_steps": 300000, "seed": 0}
    table = trained.format_shipped_table("TadHalfCheetahVel-v0", {"tad": (result, entry)})
    header, _, row, *rest = table.splitlines()
    assert header.startswith("| agent | worst of 30 tasks | best task | test (mean ± std) |")
    assert row.startswith("| TAD-CE | -29.0 (velocity=2.9) | 0.0 (velocity=0) | -14.5 ± 8.7")
    assert row.endswith("| -47.1 |") and any(line.startswith("| VariBAD (not shipped) |") for line in rest)
