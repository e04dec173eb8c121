"""Exporting a grid job as a shipped agent: its VecNormalize statistics travel with it, and ``promote`` ships the
best seed of a row by its final train mean."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from tests.test_harness import ENV_ID, EPISODE, TINY

import tad_envs  # noqa: F401
from sb3_tad.experiments import jobs, trained
from sb3_tad.experiments.evaluation import load_run

COMMAND = "python -m sb3_tad.experiments.grid --env TadPendulumAngle-v0 --algos ppo ...  # test"


@pytest.fixture(scope="module")
def ppo_job(tmp_path_factory) -> Path:
    """A finished tiny grid job behind VecNormalize (``normalize: True``), with its rl_zoo3 layout."""
    out = tmp_path_factory.mktemp("grid")
    job = jobs.Job("ppo", 0, ENV_ID, 64, str(out), eval_freq=64, eval_episodes=1, final_episodes=1,
                   hyperparams=TINY["ppo"], env_kwargs=EPISODE)  # fmt: skip
    jobs.run_job(job)
    assert (job.dir / "zoo" / ENV_ID / "vecnormalize.pkl").is_file()
    return job.dir


def _promote(job_dir: Path, folder: Path) -> tuple[Path, dict, bool]:
    return trained.promote_agent(job_dir, "ppo", ENV_ID, "HEAD", COMMAND, "test grid", folder)


def _seed_copy(job_dir: Path, seed: int, train_shift: float = 0.0, test_shift: float = 0.0, **job_changes) -> Path:
    """The job's folder as another seed of its row, its final means shifted (a selection-rule fixture)."""
    copy = job_dir.parent / f"ppo_s{seed}_{train_shift}_{test_shift}_{len(job_changes)}"
    shutil.copytree(job_dir, copy)
    run = json.loads((copy / "result.json").read_text())
    run["job"].update(seed=seed, **job_changes)
    run["final"]["train"]["mean"] += train_shift
    run["final"]["test"]["mean"] += test_shift
    (copy / "result.json").write_text(json.dumps(run))
    return copy


def test_a_normalized_agent_ships_its_statistics_and_reproduces_its_runs_numbers(ppo_job, tmp_path):
    folder = tmp_path / "trained"
    path, entry, exported = _promote(ppo_job, folder)
    stats = trained.stats_path(folder, ENV_ID, "ppo")
    assert exported and stats.is_file() and entry["vecnormalize"]["sha256"] == trained.sha256(stats)
    trained.check_agent(folder, ENV_ID, "ppo", n_steps=5)

    # The shipped agent, evaluated as its run evaluated it (seed, episodes, env kwargs, statistics), scores the
    # run's own final numbers on this machine.
    run = json.loads((ppo_job / "result.json").read_text())
    result, _ = trained.evaluate_shipped(ENV_ID, folder, split="test")["ppo"]
    assert [t.mean for t in result.tasks] == [t["mean"] for t in run["final"]["test"]["tasks"]]
    model, kwargs = load_run("ppo", ENV_ID, folder=folder)
    assert kwargs["vec_normalize"] == str(stats) and kwargs["env_kwargs"] == EPISODE
    _, by_file = load_run("ppo", ENV_ID, model_path=path)  # the plots' --model route: the same statistics
    assert by_file["vec_normalize"] == str(stats) and by_file["env_kwargs"] == EPISODE

    # The statistics are part of the policy: on raw observations it acts otherwise.
    with_stats = trained.predict_actions(model, ENV_ID, 5, **trained.evaluation_kwargs(folder, ENV_ID, "ppo"))
    raw = trained.predict_actions(model, ENV_ID, 5, env_kwargs=EPISODE)
    assert not np.allclose(with_stats, raw)

    # A missing or altered statistics file is refused by name.
    stats.write_bytes(stats.read_bytes() + b"\0")
    with pytest.raises(ValueError, match="vecnormalize.pkl is not the file"):
        trained.check_agent(folder, ENV_ID, "ppo", n_steps=2)
    stats.unlink()
    with pytest.raises(FileNotFoundError, match="statistics .*vecnormalize.pkl are missing"):
        trained.check_agent(folder, ENV_ID, "ppo", n_steps=2)


def test_exporting_a_normalized_run_without_its_statistics_is_refused(ppo_job, tmp_path):
    job_dir = tmp_path / "ppo_s0"
    shutil.copytree(ppo_job, job_dir)
    (job_dir / "zoo" / ENV_ID / "vecnormalize.pkl").unlink()
    with pytest.raises(FileNotFoundError, match="trained behind VecNormalize"):
        _promote(job_dir, tmp_path / "trained")


def test_promote_ships_the_best_train_seed_and_remembers_what_it_chose_from(ppo_job, tmp_path):
    folder = tmp_path / "trained"
    base = json.loads((ppo_job / "result.json").read_text())["final"]["train"]["mean"]
    _, first, exported = _promote(ppo_job, folder)
    assert exported and first["seed"] == 0 and first["candidates"] == {"0": base}

    # A worse seed: the shipped file stays as it was, the candidates grow.
    sha = trained.sha256(trained.agent_path(folder, ENV_ID, "ppo"))
    _, entry, exported = _promote(_seed_copy(ppo_job, 1, train_shift=-1.0, test_shift=+100.0), folder)
    assert not exported and entry["seed"] == 0 and entry["candidates"] == {"0": base, "1": base - 1.0}
    assert trained.sha256(trained.agent_path(folder, ENV_ID, "ppo")) == sha and "0, 1" in entry["selection"]
    trained.check_agent(folder, ENV_ID, "ppo", n_steps=2)

    # A better train mean wins, whatever its test mean (the test tasks pick nothing).
    _, entry, exported = _promote(_seed_copy(ppo_job, 2, train_shift=+1.0, test_shift=-100.0), folder)
    assert exported and entry["seed"] == 2 and entry["candidates"] == {"0": base, "1": base - 1.0, "2": base + 1.0}
    assert trained.read_metadata(folder, ENV_ID)["ppo"]["seed"] == 2

    # An agent of another row (another budget) is not a rival: the grid's seed replaces it.
    _, entry, exported = _promote(_seed_copy(ppo_job, 0, train_shift=-50.0, n_timesteps=128), folder)
    assert exported and entry["candidates"] == {"0": base - 50.0}


def test_promote_names_an_unfinished_or_mismatched_job(ppo_job, tmp_path):
    unfinished = tmp_path / "ppo_s0"
    shutil.copytree(ppo_job, unfinished)
    (unfinished / "result.json").unlink()
    with pytest.raises(FileNotFoundError, match="has no result.json"):
        _promote(unfinished, tmp_path / "trained")
    with pytest.raises(ValueError, match="is a ppo run on TadPendulumAngle-v0, not sac"):
        trained.promote_agent(ppo_job, "sac", ENV_ID, "HEAD", COMMAND, "test grid", tmp_path / "trained")


def test_promote_command_line_reports_what_it_did(ppo_job, tmp_path, capsys):
    argv = ["promote", str(ppo_job), "--algo", "ppo", "--env", ENV_ID, "--commit", "HEAD", "--command", COMMAND,
            "--source", "test grid", "-f", str(tmp_path / "trained")]  # fmt: skip
    trained.main(argv)
    assert "ppo.zip: exported seed 0 (best train mean of seeds 0 (" in capsys.readouterr().out
    shipped = trained.agent_path(tmp_path / "trained", ENV_ID, "ppo")
    before = shipped.read_bytes()
    trained.main(argv)  # the shipped seed offered again: nothing changes (an export would rewrite the zip)
    assert "ppo.zip: kept seed 0" in capsys.readouterr().out and shipped.read_bytes() == before
    assert trained.read_metadata(tmp_path / "trained", ENV_ID)["ppo"]["candidates"] == {"0": pytest.approx(
        json.loads((ppo_job / "result.json").read_text())["final"]["train"]["mean"])}


def test_a_run_whose_clock_restarted_at_each_resume_ships_its_whole_training_time(ppo_job, tmp_path):
    run = json.loads((ppo_job / "result.json").read_text())
    assert trained.whole_run_seconds(run) == run["train_seconds"]  # this harness's clock goes on across resumes

    # A run from a commit whose clock restarted at each resume: two stretches, 30 s to a checkpoint, then 6 s.
    job_dir = tmp_path / "ppo_s0"
    shutil.copytree(ppo_job, job_dir)
    run["curve"] = [{"timesteps": 0, "wall_time": 0.0}, {"timesteps": 32, "wall_time": 30.0},
                    {"timesteps": 64, "wall_time": 4.0}]  # fmt: skip
    run["train_seconds"], run["resumed_from"] = 6.0, 32
    (job_dir / "result.json").write_text(json.dumps(run))
    _, entry = trained.export_agent(job_dir / "zoo" / f"{ENV_ID}.zip", "ppo", ENV_ID, "HEAD", COMMAND, "test grid",
                                    tmp_path / "trained")  # fmt: skip
    assert entry["train_seconds"] == 36.0 and entry["resumed_from"] == 32
