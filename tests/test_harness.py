"""The comparison harness (tiny grid, resume, table) and the figures of sb3_tad.experiments.plots."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3 import SAC
from tests.test_evaluation import TEST_SPEEDS, PixelPointSpeedEnv, PointSpeedEnv  # the toy task distribution

import sb3_tad
from sb3_tad.experiments import grid, jobs, plots, report, zoo

ENV_ID = "TadPendulumAngle-v0"
EPISODE = {"episode_steps": 20}  # 10 agent steps at action repeat 2
TINY = {
    "sac": {"learning_starts": 20, "buffer_size": 500, "batch_size": 16, "policy_kwargs": "dict(net_arch=[16])"},
    "ppo": {"n_envs": 1, "n_steps": 32, "batch_size": 32, "n_epochs": 1, "policy_kwargs": "dict(net_arch=[16])",
            "normalize": True},
    "tad": {"learning_starts": 20, "buffer_size": 500, "batch_size": 2, "seq_len": 4,
            "behavior_kwargs": {"imagination_batch": 8, "imagination_horizon": 3}, "train_freq": 10, "policy_kwargs": "dict(deter_size=16, stoch_size=4, hidden_size=16)"},
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
toy = functools.partial(PointSpeedEnv, episode_steps=20)
pixel_toy = functools.partial(PixelPointSpeedEnv, episode_steps=20)


def _is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG_MAGIC


# ----------------------------------------------------------------------------- the grid
def test_tiny_grid_writes_table_json_and_png(tmp_path):
    lines: list[str] = []
    summary = grid.run_grid(
        ["sac", "ppo"], [0, 1], ENV_ID, 64, tmp_path, max_workers=2, hyperparams={a: TINY[a] for a in ("sac", "ppo")}, eval_freq=32,
        eval_episodes=1, final_episodes=1, env_kwargs=EPISODE, status_every=1.0, log=lines.append,
    )
    table = (tmp_path / "results.md").read_text()
    assert "| distribution | SAC train / test | PPO train / test |" in table and f"| {ENV_ID} |" in table
    data = json.loads((tmp_path / "results.json").read_text())
    assert len(data["jobs"]) == 4 and not any("error" in j for j in data["jobs"])
    for algo in ("sac", "ppo"):
        row = summary["algorithms"][algo]
        per_seed = row["test"]["per_seed"]
        assert len(per_seed) == 2 and row["test"]["mean"] == pytest.approx(np.mean(per_seed))
        assert row["test"]["std"] == pytest.approx(np.std(per_seed))
    for job in data["jobs"]:
        steps = [p["timesteps"] for p in job["curve"]]
        assert steps[0] == 0 and steps[-1] >= 64 and steps == sorted(steps)
        assert len(job["final"]["train"]["tasks"]) == 4 and len(job["final"]["test"]["tasks"]) == 2
    assert _is_png(tmp_path / "learning_curves.png")
    assert any("4/4 done" in line for line in lines)  # progress was shown

    # Rerunning skips every finished job and rewrites identical numbers.
    lines.clear()
    again = grid.run_grid(["sac", "ppo"], [0, 1], ENV_ID, 64, tmp_path, hyperparams={a: TINY[a] for a in ("sac", "ppo")}, eval_freq=32,
                             eval_episodes=1, final_episodes=1, env_kwargs=EPISODE, log=lines.append)
    assert "(4 already finished)" in lines[0] and again == summary


def test_interrupted_tad_job_resumes_from_its_checkpoint(tmp_path):
    job = jobs.Job("tad", 0, ENV_ID, 40, str(tmp_path), eval_freq=20, eval_episodes=1, final_episodes=2,
                      hyperparams=TINY["tad"], env_kwargs=EPISODE)
    first = jobs.run_job(job)
    assert [p["timesteps"] for p in first["curve"]] == [0, 20, 40] and first["resumed_from"] == 0
    # The curve ends at the final evaluation, the table's numbers (not at a point of fewer trials).
    for split in ("train", "test"):
        assert first["curve"][-1][split] == first["final"][split]["mean"]
    checkpoint = json.loads((job.dir / "checkpoint.json").read_text())
    assert checkpoint["timesteps"] == 40 and (job.dir / checkpoint["folder"] / "replay_buffer.pkl").is_file()
    # Simulate an interruption after the checkpoint at 40 steps: an unfinished job with a longer budget and
    # a curve line written after the checkpoint (it must be dropped and redone).
    (job.dir / "result.json").unlink()
    with open(job.dir / "curve.jsonl", "a") as f:
        f.write(json.dumps({"timesteps": 50, "train": 0.0, "test": 0.0}) + "\n")
    (job.dir / "progress.json").write_text(json.dumps({"timesteps": 50, "total": 40}))  # the stopped run's last count
    longer = dataclasses.replace(job, n_timesteps=80)
    progress_at_start = []
    learn = sb3_tad.TAD.learn

    progress_at_evaluations = []
    evaluate = jobs.TaskCurveCallback.evaluate

    def record_progress(model, *args, **kwargs):
        progress_at_start.append(json.loads((job.dir / "progress.json").read_text()))
        return learn(model, *args, **kwargs)

    def record_phase(callback, *args, **kwargs):
        progress_at_evaluations.append(json.loads((job.dir / "progress.json").read_text()).get("phase"))
        return evaluate(callback, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sb3_tad.TAD, "learn", record_progress)
        mp.setattr(jobs.TaskCurveCallback, "evaluate", record_phase)
        second = jobs.run_job(longer)
    assert progress_at_start == [{"timesteps": 40, "total": 80}]  # where this run starts, not where the last stopped
    # the evaluations along training (60, 80), then the final one, which the status line names
    assert progress_at_evaluations == [None, None, "final evaluation"]
    assert json.loads((job.dir / "progress.json").read_text()) == {"timesteps": 80, "total": 80}  # finished
    assert second["resumed_from"] == 40 and second["timesteps"] == 80
    assert [p["timesteps"] for p in second["curve"]] == [0, 20, 40, 60, 80]
    # The clock goes on from the checkpoint's seconds: curve times keep rising and train_seconds counts both runs.
    times = [p["wall_time"] for p in second["curve"]]
    assert times == sorted(times) and second["train_seconds"] > checkpoint["wall_seconds"] >= first["curve"][-2]["wall_time"]
    assert len([p for p in (job.dir).iterdir() if p.name.startswith("ckpt_")]) == 1  # older checkpoints removed
    # The final model is saved in rl_zoo3's layout, so the figures (and enjoy) load it with its wrapper.
    written = report.write_figures([second], tmp_path, EPISODE)
    assert [p.name for p in written] == ["latents_tad.png"] and _is_png(written[0])  # Pendulum: no speed figure


def test_job_stopped_after_its_step_0_checkpoint_does_not_evaluate_step_0_again(tmp_path, monkeypatch):
    job = jobs.Job("tad", 0, ENV_ID, 40, str(tmp_path), eval_freq=20, eval_episodes=1, final_episodes=1,
                   hyperparams=TINY["tad"], env_kwargs=EPISODE)
    checkpoint = jobs.TaskCurveCallback.checkpoint

    def stop_after_the_first(callback):
        checkpoint(callback)
        raise KeyboardInterrupt  # the process ends right after writing ckpt_0 (a session's end)

    monkeypatch.setattr(jobs.TaskCurveCallback, "checkpoint", stop_after_the_first)
    with pytest.raises(KeyboardInterrupt):
        jobs.run_job(job)
    monkeypatch.undo()
    assert json.loads((job.dir / "checkpoint.json").read_text())["timesteps"] == 0
    resumed = jobs.run_job(job)
    assert resumed["resumed_from"] == 0 and [p["timesteps"] for p in resumed["curve"]] == [0, 20, 40]


def test_job_stopped_in_its_final_evaluation_resumes_to_evaluate_the_trained_weights(tmp_path, monkeypatch):
    def job(out: str) -> jobs.Job:
        return jobs.Job("tad", 0, ENV_ID, 40, str(tmp_path / out), eval_freq=20, eval_episodes=1, final_episodes=2,
                        hyperparams=TINY["tad"], env_kwargs=EPISODE)  # fmt: skip

    whole = jobs.run_job(job("whole"))
    evaluate = jobs.TaskCurveCallback.evaluate

    def stop_in_the_final(callback, n_episodes, few_shot_episodes=0):
        if n_episodes == 2:
            raise KeyboardInterrupt  # a session's end during the final evaluation
        return evaluate(callback, n_episodes, few_shot_episodes)

    monkeypatch.setattr(jobs.TaskCurveCallback, "evaluate", stop_in_the_final)
    with pytest.raises(KeyboardInterrupt):
        jobs.run_job(job("stopped"))
    monkeypatch.undo()
    resumed = jobs.run_job(job("stopped"))
    assert resumed["resumed_from"] == 40 and resumed["final"] == whole["final"]
    # the weights evaluated (and saved as the final model) are the uninterrupted run's, its last update included
    weights = [sb3_tad.TAD.load(r["model_path"]).policy.state_dict() for r in (whole, resumed)]
    assert all(th.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_job_checkpoints_by_wall_time_between_evaluations_and_resumes_there(tmp_path, monkeypatch):
    # One evaluation round (steps 0 and 40) and a checkpoint whenever any time has passed: the process is
    # stopped right after the first checkpoint that is not an evaluation's (a session's end in a slow run).
    job = jobs.Job("tad", 0, ENV_ID, 40, str(tmp_path), eval_freq=40, eval_episodes=1, final_episodes=1,
                   hyperparams=TINY["tad"], env_kwargs=EPISODE, checkpoint_seconds=1e-6)
    checkpoint = jobs.TaskCurveCallback.checkpoint

    def stop_after_a_timed_one(callback):
        checkpoint(callback)
        if callback.model.num_timesteps > 0:
            raise KeyboardInterrupt

    monkeypatch.setattr(jobs.TaskCurveCallback, "checkpoint", stop_after_a_timed_one)
    with pytest.raises(KeyboardInterrupt):
        jobs.run_job(job)
    monkeypatch.undo()
    stopped_at = json.loads((job.dir / "checkpoint.json").read_text())
    assert 0 < stopped_at["timesteps"] < 40 and stopped_at["curve_points"] == 1  # after step 0's evaluation only
    resumed = dataclasses.replace(job, checkpoint_seconds=None)  # at evaluations only: the rest runs as before
    result = jobs.run_job(resumed)
    assert result["resumed_from"] == stopped_at["timesteps"] and result["timesteps"] == 40
    assert [p["timesteps"] for p in result["curve"]] == [0, 40]


def test_checkpoint_interval_is_checked(capsys):
    with pytest.raises(ValueError, match="checkpoint_seconds must be > 0"):
        jobs.Job("tad", 0, ENV_ID, 40, "out", checkpoint_seconds=0)
    with pytest.raises(SystemExit):
        grid.main(["--env", ENV_ID, "--algos", "sac", "-n", "10", "--out", "out", "--checkpoint-minutes", "-1"])
    assert "--checkpoint-minutes must be >= 0" in capsys.readouterr().err


def test_failed_job_is_reported_not_fatal(tmp_path):
    bad = {"sac": {"learning_starts": 20, "buffer_size": 500, "not_an_argument": 1}}
    summary = grid.run_grid(["sac"], [0], ENV_ID, 20, tmp_path, max_workers=1, hyperparams=bad, eval_freq=20,
                               env_kwargs=EPISODE, log=lambda _: None)
    assert summary["algorithms"]["sac"]["failed_seeds"] == [0]
    assert "not_an_argument" in (tmp_path / "jobs" / "sac_s0" / "error.txt").read_text()
    assert "| SAC | n/a | n/a | 0 | 0 |" in (tmp_path / "results.md").read_text()


def test_report_only_tables_the_finished_and_shows_the_unfinished_without_running(tmp_path):
    """Beside a grid still running: finished seeds make the table, an unfinished seed shows its latest evaluation,
    a seed not started says so, and nothing is trained."""
    kw = dict(hyperparams={"sac": TINY["sac"]}, eval_freq=20, eval_episodes=1, final_episodes=1, env_kwargs=EPISODE)
    grid.run_grid(["sac"], [0], ENV_ID, 20, tmp_path, max_workers=1, log=lambda _: None, **kw)
    (running := tmp_path / "jobs" / "sac_s1").mkdir(parents=True)
    points = [{"timesteps": t, "train": -float(t), "test": -2.0 * t} for t in (0, 20)]
    (running / "curve.jsonl").write_text("".join(json.dumps(p) + "\n" for p in points))
    summary = grid.run_grid(["sac"], [0, 1, 2], ENV_ID, 40, tmp_path, max_workers=1, log=lambda _: None,
                            report_only=True, figures=False, **kw)
    row = summary["algorithms"]["sac"]
    assert row["seeds"] == [0] and row["failed_seeds"] == []
    assert row["unfinished"] == [{"seed": 1, "timesteps": 20, "train": -20.0, "test": -40.0}, {"seed": 2}]
    table = (tmp_path / "results.md").read_text()
    assert "| SAC | 1 | 20 | -20.0 | -40.0 |" in table and "| SAC | 2 | not started | | |" in table
    assert not (running / "result.json").exists() and not (tmp_path / "jobs" / "sac_s2").exists()  # nothing ran
    assert _is_png(tmp_path / "learning_curves.png")  # seed 0's curve and seed 1's so far


def test_markdown_table_layout_from_hand_made_numbers():
    results = []
    for seed, (train, test) in enumerate([(10.0, 4.0), (20.0, 8.0)]):
        final = {s: {"mean": v, "few_shot_means": []} for s, v in (("train", train), ("test", test))}
        results.append({"job": {"algo": "tad", "seed": seed}, "final": final})
    summary = report.summarize(results, ["tad"], "TadCheetahSpeed-v0", 1000)
    table = report.markdown_table(summary)
    assert "| TadCheetahSpeed-v0 | 15.0 ± 5.0 / 6.0 ± 2.0 |" in table  # population std over seeds
    assert "| TAD-CE | 15.0 ± 5.0 | 6.0 ± 2.0 | 2 | - |" in table


def test_one_seed_reads_n1_not_a_zero_std():
    final = {s: {"mean": v, "few_shot_means": []} for s, v in (("train", 12.5), ("test", 3.0))}
    summary = report.summarize([{"job": {"algo": "tad", "seed": 0}, "final": final}], ["tad"], "TadCheetahSpeed-v0", 1000)
    table = report.markdown_table(summary)
    assert "| TadCheetahSpeed-v0 | 12.5 (n=1) / 3.0 (n=1) |" in table
    assert "| TAD-CE | 12.5 (n=1) | 3.0 (n=1) | 1 | - |" in table and "± 0.0" not in table


def test_jobs_run_seed_major_with_their_own_overrides():
    jobs = grid.make_jobs(["tad", "sac"], [0, 1], ENV_ID, 10, "out", hyperparams={"*": {"gamma": 0.9}, "sac": {"tau": 0.01}})
    assert [j.name for j in jobs] == ["tad_s0", "sac_s0", "tad_s1", "sac_s1"]  # a stopped grid keeps comparable seeds
    assert jobs[0].hyperparams == {"gamma": 0.9} and jobs[1].hyperparams == {"gamma": 0.9, "tau": 0.01}


def test_without_a_budget_each_algorithm_trains_for_its_yaml_budget(tmp_path):
    """``-n`` left out: each job takes ``n_timesteps`` of its algorithm's YAML entry for the id (PlaNet's CPU
    budget beside TAD's grid budget), and the table names each budget where they differ."""
    from sb3_tad.experiments.zoo import load_hyperparams

    env_id = "TadCheetahSpeed-v0"
    expected = {a: int(float(load_hyperparams(a, env_id)["n_timesteps"])) for a in ("tad", "planet")}
    assert expected["tad"] != expected["planet"]  # the case this guards
    jobs = grid.make_jobs(["tad", "planet"], [0, 1], env_id, None, tmp_path)
    assert {(j.algo, j.n_timesteps) for j in jobs} == set(expected.items())
    assert {j.n_timesteps for j in grid.make_jobs(["tad", "planet"], [0], env_id, 64, tmp_path)} == {64}

    summary = grid.main(["--env", env_id, "--algos", "tad", "planet", "--seeds", "0", "--out", str(tmp_path),
                         "--report-only", "--no-figures"])
    assert summary["n_timesteps"] is None
    assert {a: r["n_timesteps"] for a, r in summary["algorithms"].items()} == expected
    table = (tmp_path / "results.md").read_text()
    assert f"| PlaNet ({expected['planet']} steps) train / test |" in table and "after each algorithm's budget" in table
    assert f"| TAD-CE ({expected['tad']} steps) | n/a | n/a | 0 | - |" in table
    assert not (tmp_path / "learning_curves.png").exists()  # no job has an evaluation to draw yet


def test_an_entry_without_n_timesteps_names_the_file(tmp_path):
    conf = tmp_path / "mine.yml"
    conf.write_text("TadCheetahSpeed-v0:\n  policy: MultiInputPolicy\n")
    with pytest.raises(ValueError, match=r"mine\.yml: the entry for 'TadCheetahSpeed-v0' has no n_timesteps"):
        zoo.budget("tad", "TadCheetahSpeed-v0", conf)
    assert zoo.budget("tad", "TadCheetahSpeed-v0") == int(float(zoo.load_hyperparams("tad", "TadCheetahSpeed-v0")["n_timesteps"]))


def test_progress_tells_apart_jobs_of_the_same_name_in_different_grids(tmp_path):
    """The ladder runs one grid per variant, each with a ``tad_s0``: one finishing must not hide the others."""
    ladder_jobs = [j for v in ("noise", "bounded") for j in grid.make_jobs(["tad"], [0], "TadPendulumAngle-v0", 100, tmp_path / "R1" / v)]
    labels = grid.job_labels(ladder_jobs)
    assert sorted(labels.values()) == ["bounded/tad_s0", "noise/tad_s0"]
    second = ladder_jobs[1]
    second.dir.mkdir(parents=True)
    (second.dir / "progress.json").write_text(json.dumps({"timesteps": 40, "total": 100}))
    line = grid._progress_line(ladder_jobs, {ladder_jobs[0].dir}, labels)
    assert line.endswith("1/2 done | bounded/tad_s0 40%"), line
    # one grid keeps the plain names
    one_grid = grid.make_jobs(["tad", "sac"], [0, 1], "TadPendulumAngle-v0", 100, tmp_path / "g")
    assert sorted(grid.job_labels(one_grid).values()) == ["sac_s0", "sac_s1", "tad_s0", "tad_s1"]


def test_progress_estimates_the_time_to_each_budget_from_the_rate_seen(tmp_path):
    job = grid.make_jobs(["tad"], [0], "TadPendulumAngle-v0", 10_000, tmp_path)[0]
    job.dir.mkdir(parents=True)
    labels, seen = grid.job_labels([job]), {}

    def line_at(now: float, steps: int) -> str:
        (job.dir / "progress.json").write_text(json.dumps({"timesteps": steps, "total": 10_000}))
        return grid._progress_line([job], set(), labels, seen, now=now)

    assert line_at(0.0, 1000).endswith("tad_s0 10%")  # no rate yet
    assert line_at(300.0, 1000).endswith("tad_s0 10%")  # still starting up: the clock starts here
    assert line_at(900.0, 2000).endswith("tad_s0 20% (~1.3 h to go)")  # 1000 steps in 10 min, 8000 left
    assert line_at(3900.0, 9000).endswith("tad_s0 90% (~8 min to go)")  # 8000 steps in an hour, 1000 left
    (job.dir / "progress.json").write_text(json.dumps({"timesteps": 10_000, "total": 10_000, "phase": "final evaluation"}))
    assert grid._progress_line([job], set(), labels, seen, now=5000.0).endswith("tad_s0 100% (final evaluation)")


def _stop_mid_job(command: list[str], progress: Path, sig: int) -> subprocess.CompletedProcess:
    """Start ``command``, send ``sig`` once its job has written ``progress``, and check that the job stops too."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=Path(__file__).resolve().parents[1])
    deadline = time.time() + 120
    while not progress.is_file() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    assert progress.is_file(), proc.communicate(timeout=30)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    time.sleep(2.5)  # an orphaned worker notices within a second
    before = progress.read_text()
    time.sleep(3.0)  # a job still training would rewrite progress.json every 1% of its budget (well under 3 s)
    assert progress.read_text() == before, "a job went on training after its command was stopped"
    return subprocess.CompletedProcess(command, proc.returncode, out, err)


SAC_TINY_ARGS = ["-params", "learning_starts:20", "buffer_size:500", "batch_size:16", "policy_kwargs:dict(net_arch=[16])"]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_stopped_grid_leaves_no_job_training(tmp_path, sig):
    """Killed, even by SIGKILL, the grid leaves no worker training into its run folder (a rerun resumes there);
    SIGTERM stops it as Ctrl-C does: exit status 130, a line that says the checkpoints are kept, no traceback."""
    command = [sys.executable, "-m", "sb3_tad.experiments.grid", "--env", ENV_ID, "--algos", "sac", "--seeds", "0",
               "-n", "20000", "--out", str(tmp_path), "--eval-freq", "20000", "--max-workers", "1", "--threads", "1",
               "--no-figures", "--env-kwargs", "episode_steps:20", *SAC_TINY_ARGS]
    done = _stop_mid_job(command, tmp_path / "jobs" / "sac_s0" / "progress.json", sig)
    if sig == signal.SIGTERM:
        assert done.returncode == 130 and "checkpoints are kept" in done.stdout and "Traceback" not in done.stderr


@pytest.mark.skipif(sys.version_info >= (3, 14), reason="Python 3.14's pool.terminate_workers() does this itself")
def test_stopped_pool_has_closed_its_wake_up_pipe_before_returning(monkeypatch):
    """After ``_terminate_workers`` the pool's manager thread has finished (and closed its wake-up pipe), so the
    interpreter's exit-time wake-up cannot race the close and print a traceback. The manager's clean-up is slowed
    here so that returning before it ends would show."""
    import concurrent.futures.process as cf_process
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    original = cf_process._ExecutorManagerThread.join_executor_internals

    def slow_join(self):
        time.sleep(1.0)
        original(self)

    monkeypatch.setattr(cf_process._ExecutorManagerThread, "join_executor_internals", slow_join)
    pool = ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn"))
    pool.submit(time.sleep, 60)
    manager = pool._executor_manager_thread
    assert manager is not None and manager.is_alive()
    grid._terminate_workers(pool)
    assert not manager.is_alive() and manager.thread_wakeup._closed


def test_threads_flag_is_checked(capsys):
    with pytest.raises(SystemExit):
        grid.main(["--env", ENV_ID, "--algos", "sac", "-n", "10", "--out", "out", "--threads", "0"])
    assert "--threads must be >= 1" in capsys.readouterr().err


def test_grid_inputs_are_checked():
    with pytest.raises(ValueError, match="unknown algorithm"):
        grid.make_jobs(["sacc"], [0], ENV_ID, 10, "out")
    with pytest.raises(ValueError, match="duplicate"):
        grid.make_jobs(["sac"], [0, 0], ENV_ID, 10, "out")
    with pytest.raises(ValueError, match="not in the grid"):
        grid.make_jobs(["sac"], [0], ENV_ID, 10, "out", hyperparams={"ppo": {"n_steps": 8}})
    with pytest.raises(ValueError, match="max_workers must be >= 1"):
        grid.run_grid(["sac"], [0], ENV_ID, 10, "out", max_workers=0)
    with pytest.raises(ValueError, match="unknown backend"):
        grid.run_grid(["sac"], [0], ENV_ID, 10, "out", backend="slurm")
    assert grid._parse_overrides(["batch_size:64", "tad.seq_len:8", "policy:MlpPolicy"]) == {
        "*": {"batch_size": 64, "policy": "MlpPolicy"}, "tad": {"seq_len": 8}}
    with pytest.raises(ValueError, match="key:value"):
        grid._parse_overrides(["batch_size=64"])


def test_ray_backend_without_ray_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(ImportError, match=r'pip install "ray\[default\]"'):
        grid.run_grid(["sac"], [0], ENV_ID, 10, tmp_path, backend="ray", log=lambda _: None)


@pytest.mark.slow
def test_ray_backend_runs_the_grid_locally(tmp_path):
    pytest.importorskip("ray")
    summary = grid.run_grid(["sac"], [0, 1], ENV_ID, 40, tmp_path, backend="ray", hyperparams={"sac": TINY["sac"]}, eval_freq=20,
                               final_episodes=1, env_kwargs=EPISODE, log=lambda _: None)
    assert len(summary["algorithms"]["sac"]["seeds"]) == 2 and _is_png(tmp_path / "learning_curves.png")


# ----------------------------------------------------------------------------- figures
class ConstantSpeed:
    """A "model" that always asks for speed 0.4 (PointSpeedEnv's velocity is the action)."""

    def __init__(self, observation_space):
        self.observation_space = observation_space

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        n = len(obs)
        return np.full((n, 1), 0.4, np.float32), None


def test_speed_vs_time_per_task(tmp_path):
    model = ConstantSpeed(toy().observation_space)
    traces = plots.speed_traces(model, toy, split="test", speed_fn=lambda env: env._v)
    assert list(traces) == [f"speed={v:g}" for v in TEST_SPEEDS]
    for name, v in zip(traces, TEST_SPEEDS):
        np.testing.assert_allclose(traces[name]["speed"], [0.4] * 20, atol=1e-6)
        assert traces[name]["target"] == v
    assert _is_png(plots.plot_speed_vs_time(traces, tmp_path / "speed.png"))
    with pytest.raises(ValueError, match="pass speed_fn"):
        plots.speed_traces(model, toy, split="test")


def test_speed_against_target_averages_each_episodes_tail(tmp_path):
    model = ConstantSpeed(toy().observation_space)
    points = plots.speed_against_target(plots.speed_traces(model, toy, split="test", speed_fn=lambda env: env._v))
    np.testing.assert_allclose(points["target"], TEST_SPEEDS)
    np.testing.assert_allclose(points["speed"], 0.4, atol=1e-6)  # task-blind: a horizontal line
    traces = {"ramp": {"speed": np.arange(10.0), "target": 3.0}, "no target": {"speed": np.ones(10), "target": None}}
    points = plots.speed_against_target(traces, tail=0.3)
    np.testing.assert_allclose([points["target"][0], points["speed"][0]], [3.0, 8.0])  # the mean of 7, 8, 9
    np.testing.assert_allclose(points["std"], [np.std([7.0, 8.0, 9.0])])
    assert _is_png(plots.plot_speed_vs_target(traces, tmp_path / "goal_speed.png"))
    with pytest.raises(ValueError, match="no task has a target speed"):
        plots.speed_against_target({"fwd": {"speed": np.ones(5), "target": None}})
    with pytest.raises(ValueError, match="tail must be in"):
        plots.speed_against_target(traces, tail=0.0)


@pytest.mark.parametrize("figure", ["speed", "goal-speed"])
def test_plots_cli_draws_a_shipped_agent(tmp_path, figure):
    shipped = Path(__file__).resolve().parents[1] / "trained" / "TadHalfCheetahVel-v0" / "tad.zip"
    out = tmp_path / f"{figure}.png"
    assert plots.main([figure, "--algo", "tad", "--env", "TadHalfCheetahVel-v0", "--model", str(shipped),
                       "--max-steps", "5", "--out", str(out)]) == out and _is_png(out)


def test_harness_figures_of_a_speed_target_task_include_goal_speed(tmp_path):
    """A grid result on Vel (a target speed per task) draws all three figures; Fwd-Back's (a direction) no goal-speed."""
    root = Path(__file__).resolve().parents[1]
    vel = json.loads((root / "results" / "hc_vel_300k" / "results.json").read_text())["jobs"][0]
    vel = {**vel, "model_path": str(root / "trained" / "TadHalfCheetahVel-v0" / "tad.zip")}
    written = report.write_figures([vel], tmp_path, {"episode_steps": 20})
    assert [p.name for p in written] == ["speed_tad.png", "goal_speed_tad.png", "latents_tad.png"]
    assert all(_is_png(p) for p in written)
    fwd_back = json.loads((root / "results" / "hc_fwd_back_300k" / "results.json").read_text())["jobs"]
    fwd_back = {**next(j for j in fwd_back if j["job"]["algo"] == "sac"),
                "model_path": str(root / "trained" / "TadHalfCheetahFwdBack-v0" / "sac.zip")}
    written = report.write_figures([fwd_back], tmp_path / "fb", {"episode_steps": 20})
    assert [p.name for p in written] == ["speed_sac.png"]


def test_height_vs_time_per_task(tmp_path):
    model = ConstantSpeed(toy().observation_space)
    traces = plots.height_traces(model, toy, split="test", height_fn=lambda env: 2.0 * env._v)
    assert list(traces) == [f"speed={v:g}" for v in TEST_SPEEDS]
    for trace in traces.values():
        np.testing.assert_allclose(trace["height"], [0.8] * 20, atol=1e-6)
    assert _is_png(plots.plot_height_vs_time(traces, tmp_path / "height.png"))
    with pytest.raises(ValueError, match="torso_height"):
        plots.height_traces(model, toy, split="test")


class NoTorque:
    """A "model" that applies no torque: the walker, started upright, falls."""

    def __init__(self, observation_space, n_actions):
        self.observation_space, self.n_actions = observation_space, n_actions

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.zeros((len(obs), self.n_actions), np.float32), None


def test_height_reads_the_walkers_torso():
    import gymnasium as gym

    env = gym.make("TadWalkerWalkProstrate-v0")
    model = NoTorque(env.observation_space, env.action_space.shape[0])
    env.close()
    traces = plots.height_traces(model, "TadWalkerWalkProstrate-v0", split="test", max_steps=30)
    assert list(traces) == ["walk", "prostrate"]
    for trace in traces.values():
        assert trace["height"].shape == (30,)
        assert 1.0 < trace["height"][0] < 1.5 and trace["height"][-1] < trace["height"][0]  # starts upright


def _tiny_tad(env):
    from sb3_tad.tad import TAD

    return TAD("MultiInputPolicy", env, learning_starts=10, batch_size=2, seq_len=4,
               behavior_kwargs=dict(imagination_batch=4, imagination_horizon=2), buffer_size=200, seed=0,
               policy_kwargs={"deter_size": 8, "stoch_size": 4, "hidden_size": 8, "cnn_depth": 4})


def test_latent_embedding_of_tad_and_recurrent_ppo(tmp_path):
    tad = _tiny_tad(toy())
    z, labels, names = plots.collect_latents(tad, toy, split="test", skip=5)
    assert z.shape == (len(TEST_SPEEDS) * 15, 8 + 4) and sorted(set(labels)) == list(range(len(TEST_SPEEDS)))
    assert _is_png(plots.plot_latent_embedding(z, labels, tmp_path / "tsne.png", names, method="tsne"))
    rppo = RecurrentPPO("MlpLstmPolicy", toy(), n_steps=8, batch_size=8, policy_kwargs={"lstm_hidden_size": 6})
    z, labels, _ = plots.collect_latents(rppo, toy, split="train", skip=0)
    assert z.shape == (5 * 20, 6)
    assert _is_png(plots.plot_latent_embedding(z, labels, tmp_path / "pca.png", method="pca"))
    sac = SAC("MlpPolicy", toy(), buffer_size=10)
    with pytest.raises(TypeError, match="not recurrent"):
        plots.collect_latents(sac, toy, split="test")


def test_latents_of_many_tasks_are_coloured_by_their_one_parameter(tmp_path):
    import gymnasium as gym

    values, name = plots.scalar_task_values(plots.split_tasks(toy, "test"))
    np.testing.assert_allclose(values, TEST_SPEEDS)
    assert name == "speed"
    assert plots.latent_colours(toy, "test") == {}  # 4 tasks: a legend
    assert plots.latent_colours("TadHalfCheetahFwdBack-v0", "test") == {}
    env = gym.make("TadHalfCheetahVel-v0", split="test")
    goals = [t.params["velocity"] for t in env.unwrapped.task_distribution.tasks("test")]
    env.close()
    colours = plots.latent_colours("TadHalfCheetahVel-v0", "test")
    assert colours["value_name"] == "velocity" and len(goals) == 30
    np.testing.assert_allclose(colours["values"], goals)
    z, labels = np.random.default_rng(0).normal(size=(60, 5)), np.repeat(np.arange(30), 2)
    assert _is_png(plots.plot_latent_embedding(z, labels, tmp_path / "by_goal.png", method="pca", **colours))
    with pytest.raises(ValueError, match="one number per task"):
        plots.plot_latent_embedding(z, labels, tmp_path / "bad.png", method="pca", values=colours["values"][:10])


def test_real_vs_imagined_frames_of_a_pixel_tad(tmp_path):
    tad = _tiny_tad(pixel_toy())
    real, imagined = plots.imagine_frames(tad, pixel_toy, split="test", task_id=1, context=3, horizon=4)
    assert real.shape == imagined.shape == (7, 64, 64, 3) and real.dtype == imagined.dtype == np.uint8
    assert _is_png(plots.plot_frame_strip(real, imagined, tmp_path / "frames.png", context=3))
    with pytest.raises(ValueError, match="state observations"):
        plots.imagine_frames(_tiny_tad(toy()), toy)


def test_learning_curves_need_points(tmp_path):
    curve = [{"timesteps": t, "train": float(t), "test": t / 2} for t in (0, 10, 20)]
    short = curve[:2]  # an unfinished seed
    assert _is_png(plots.plot_learning_curves({"A": [curve, short], "B": [curve]}, tmp_path / "c.png"))
    with pytest.raises(ValueError, match="no curves"):
        plots.plot_learning_curves({}, tmp_path / "d.png")


def test_a_just_started_seed_does_not_cut_the_finished_seeds_curves():
    """Two seeds finished at 20, a third just started (and resumed at step 0: that step twice)."""
    done_a = [{"timesteps": t, "train": float(t)} for t in (0, 10, 20)]
    done_b = [{"timesteps": t, "train": float(t) + 2.0} for t in (0, 10, 20)]
    started = [{"timesteps": 0, "train": 4.0}, {"timesteps": 0, "train": 99.0}]
    steps, mean, std, n = plots.seed_mean_curve([done_a, done_b, started], "train")
    assert steps.tolist() == [0, 10, 20]
    assert n.tolist() == [3, 2, 2]
    np.testing.assert_allclose(mean, [2.0, 11.0, 21.0])  # step 0: (0 + 2 + 4) / 3, the repeated step's first value
    np.testing.assert_allclose(std, [np.std([0.0, 2.0, 4.0]), 1.0, 1.0])


def test_final_evaluations_past_the_budget_meet_at_the_budget():
    """On-policy seeds stop at their own step past the budget (a whole last rollout) and evaluate once more there."""
    def seed(last: int, final: float) -> list[dict]:
        return [{"timesteps": 0, "train": 0.0}, {"timesteps": 20, "train": 1.0}, {"timesteps": last, "train": final}]

    seeds = [seed(24, 10.0), seed(28, 20.0), seed(20, 30.0)]  # the third stopped at the budget: two points at 20
    steps, mean, std, n = plots.seed_mean_curve(seeds, "train", budget=20)
    assert steps.tolist() == [0, 20] and n.tolist() == [3, 3]
    np.testing.assert_allclose(mean, [0.0, 20.0])  # the final evaluations, not the periodic ones at 20
    steps, _, _, n = plots.seed_mean_curve(seeds, "train")  # without the budget each final point stands alone
    assert steps.tolist() == [0, 20, 24, 28] and n.tolist() == [3, 3, 1, 1]


def test_the_report_draws_each_algorithms_final_evaluations_at_its_budget(tmp_path, monkeypatch):
    drawn = []
    seed_mean_curve = plots.seed_mean_curve
    monkeypatch.setattr(plots, "seed_mean_curve", lambda *a: drawn.append(a[2]) or seed_mean_curve(*a))
    final = {s: {"mean": 1.0, "few_shot_means": []} for s in ("train", "test")}
    results = [{"job": {"algo": algo, "seed": 0, "n_timesteps": budget}, "final": final,
                "curve": [{"timesteps": 0, "train": 0.0, "test": 0.0}, {"timesteps": budget + 8, "train": 1.0, "test": 1.0}]}
               for algo, budget in (("recurrentppo_r", 20), ("sac", 30))]
    summary = report.summarize(results, ["recurrentppo_r", "sac"], ENV_ID, {"recurrentppo_r": 20, "sac": 30})
    assert _is_png(report.write_outputs(summary, results, tmp_path)[-1])
    assert drawn == [20, 30, 20, 30]  # two panels (train, test), one line per algorithm
