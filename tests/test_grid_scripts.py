"""The issue-15 grids' run scripts (``results/grid_scripts/``): the grids' table, the queue's order and the
checkpoint carry.

They run in a fake ``$HOME`` with a fake ``job.sh`` (the queue) or a throwaway git repository (the carry), so no
grid trains here.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "results" / "grid_scripts"

pytestmark = pytest.mark.skipif(shutil.which("bash") is None or shutil.which("git") is None, reason="needs bash, git")


def _run(script: str, *args: str, home: Path, **env: str) -> subprocess.CompletedProcess:
    full_env = {
        **os.environ, "HOME": str(home), "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t",
        "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t",
        "CARRY_CLONE": str(home / "carry-clone"),  # never the machine's own clone in /tmp
        **env,
    }
    return subprocess.run(["bash", str(home / "tad-runs" / script), *args], env=full_env, capture_output=True,
                          text=True, timeout=120)


def _grid_rows() -> dict[str, list[str]]:
    lines = (SCRIPTS / "grids.txt").read_text().splitlines()
    return {row[0]: row for row in (line.split("|") for line in lines if line and not line.startswith("#"))}


def test_every_queued_job_belongs_to_a_grid_of_the_table_that_reports_its_algorithm():
    rows = _grid_rows()
    assert all(len(row) == 9 for row in rows.values())
    for line in (SCRIPTS / "queue.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            _, grid, algo, _seed = line.split()[:4]
            assert algo in rows[grid][7].split(), line  # land.sh's report would leave the job out


def test_job_dir_maps_each_grid_to_its_run_folder(tmp_path):
    runs = tmp_path / "tad-runs"
    runs.mkdir()
    for f in ("job.sh", "grids.sh", "grids.txt"):
        shutil.copy(SCRIPTS / f, runs)

    def job_dir(grid: str, algo: str) -> str:
        out = _run("job.sh", "--dir", grid, algo, "1", home=tmp_path)
        assert out.returncode == 0, out.stderr
        return out.stdout.strip()

    assert job_dir("cheetah", "sac_r") == f"{runs}/grid-cheetah/jobs/sac_r_s1"
    assert job_dir("walker_sw", "dreamer") == f"{runs}/grid-walker-sw/jobs/dreamer_s1"
    assert job_dir("fwdback", "dreamer") == f"{runs}/grid-fwdback/a/jobs/dreamer_s1"  # the two halves of Fwd-Back
    assert job_dir("fwdback", "sac") == f"{runs}/grid-fwdback/b/jobs/sac_s1"
    unknown = _run("job.sh", "--dir", "cheetha", "tad", "0", home=tmp_path)
    assert unknown.returncode == 2
    assert "unknown grid 'cheetha'" in unknown.stderr and "cheetah" in unknown.stderr


# A job.sh that "trains" a job by writing its result.json and records the order it ran in.
FAKE_JOB = """#!/bin/bash
[ "$1" = --dir ] && { echo $HOME/tad-runs/jobs/$3_s$4; exit 0; }
mkdir -p $HOME/tad-runs/jobs/$2_s$3; echo $2_s$3 >> $HOME/tad-runs/order.txt
echo '{}' > $HOME/tad-runs/jobs/$2_s$3/result.json
"""


def _queue_home(tmp_path: Path, queue: str) -> Path:
    runs = tmp_path / "tad-runs"
    runs.mkdir()
    shutil.copy(SCRIPTS / "queue.sh", runs)
    (runs / "job.sh").write_text(FAKE_JOB)
    (runs / "job.sh").chmod(0o755)
    (runs / "queue.txt").write_text(queue)
    return tmp_path


def test_queue_runs_jobs_that_end_in_time_first_then_the_rest(tmp_path):
    home = _queue_home(tmp_path, "# hours grid algo seed\n0.01 g short 0\n5 g long 0\n0.01 g short 1\n5 g long 1\n")
    (home / "tad-runs" / "jobs" / "long_s1").mkdir(parents=True)
    (home / "tad-runs" / "jobs" / "long_s1" / "result.json").write_text("{}")  # finished: never run again
    end = int(time.time()) + 3600  # the short jobs fit before it, the 5-hour one does not
    out = _run("queue.sh", "slot1", str(end), home=home)
    assert out.returncode == 0, out.stderr
    assert (home / "tad-runs" / "order.txt").read_text().split() == ["short_s0", "short_s1", "long_s0"]
    assert "not starting g long s0 in time" in out.stdout
    assert "past the session's end" in out.stdout


def test_queue_skips_a_job_the_other_slot_holds(tmp_path):
    home = _queue_home(tmp_path, "0.01 g a 0\n0.01 g b 0\n")
    (home / "tad-runs" / "claims" / "g-a-0").mkdir(parents=True)
    out = _run("queue.sh", "slot2", str(int(time.time()) + 3600), home=home)
    assert out.returncode == 0, out.stderr
    assert (home / "tad-runs" / "order.txt").read_text().split() == ["b_s0"]


def test_queue_resumes_the_jobs_under_way_before_fresh_ones_ahead_of_them(tmp_path):
    home = _queue_home(tmp_path, "0.01 g fresh 0\n5 g long 0\n0.01 g begun 0\n0.01 g fresh 1\n5 g later 0\n")
    for name, steps in (("begun_s0", 900), ("long_s0", 10)):  # both under way; only "begun" fits before the end
        (home / "tad-runs" / "jobs" / name).mkdir(parents=True)
        (home / "tad-runs" / "jobs" / name / "progress.json").write_text(json.dumps({"timesteps": steps, "total": 1000}))
    out = _run("queue.sh", "slot1", str(int(time.time()) + 3600), home=home)
    assert out.returncode == 0, out.stderr
    # the one that ends in time, then the other one under way, then the fresh ones that fit, then the rest
    assert (home / "tad-runs" / "order.txt").read_text().split() == ["begun_s0", "long_s0", "fresh_s0", "fresh_s1",
                                                                     "later_s0"]


def test_queue_runs_alone_a_job_that_ends_in_time_only_alone(tmp_path):
    # beside another job, every one runs past the end; "solo" (1 h, half of it alone) ends in time alone
    home = _queue_home(tmp_path, "5 g long 0\n1 g solo 0\n5 g later 0\n")
    out = _run("queue.sh", "slot1", str(int(time.time()) + 3600), home=home, ALONE="0.5")
    assert out.returncode == 0, out.stderr
    assert (home / "tad-runs" / "order.txt").read_text().split() == ["solo_s0", "long_s0", "later_s0"]
    assert "start g solo s0 alone" in out.stdout
    assert not (home / "tad-runs" / "claims" / "solo").exists()  # the other slot may go on once it has ended


def test_queue_runs_nothing_alone_beside_a_job_of_the_other_slot(tmp_path):
    home = _queue_home(tmp_path, "5 g long 0\n1 g solo 0\n")
    (home / "tad-runs" / "claims").mkdir(parents=True)
    (home / "tad-runs" / "claims" / "running-slot2").touch()  # slot2 runs a job
    out = _run("queue.sh", "slot1", str(int(time.time()) + 3600), home=home, ALONE="0.5")
    assert out.returncode == 0, out.stderr
    assert (home / "tad-runs" / "order.txt").read_text().split() == ["long_s0", "solo_s0"]  # in order, past the end
    assert "alone" not in out.stdout


def test_queue_waits_while_the_other_slot_runs_alone(tmp_path):
    home = _queue_home(tmp_path, "0.01 g a 0\n")
    solo = home / "tad-runs" / "claims" / "solo"
    solo.parent.mkdir(parents=True)
    solo.write_text("slot2 g long s0\n")
    env = {**os.environ, "HOME": str(home), "POLL": "0.1"}
    slot = subprocess.Popen(["bash", str(home / "tad-runs" / "queue.sh"), "slot1", str(int(time.time()) + 3600)],
                            env=env, stdout=subprocess.PIPE, text=True)
    try:
        time.sleep(1.5)
        assert not (home / "tad-runs" / "order.txt").exists()  # a job that fits, yet it waits
        solo.unlink()
        out, _ = slot.communicate(timeout=60)
    finally:
        slot.kill()
    assert "waiting: slot2 g long s0 runs alone" in out
    assert (home / "tad-runs" / "order.txt").read_text().split() == ["a_s0"]


def _carry_home(tmp_path: Path) -> tuple[Path, Path]:
    runs = tmp_path / "tad-runs"
    runs.mkdir()
    for f in ("carry.sh", "grids.sh", "grids.txt"):
        shutil.copy(SCRIPTS / f, runs)
    repo = tmp_path / "repo"
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    return tmp_path, repo


def _job(runs: Path, grid: str, name: str, steps: int, *, finished: bool = False) -> Path:
    job = runs / grid / "jobs" / name
    (job / f"ckpt_{steps}").mkdir(parents=True)
    (job / f"ckpt_{steps}" / "model.zip").write_bytes(os.urandom(2048))
    (job / "zoo").mkdir()
    (job / "zoo" / "0.monitor.csv").write_text("r,l,t\n")
    (job / "curve.jsonl").write_text('{"timesteps": 0}\n')
    (job / "checkpoint.json").write_text(json.dumps({"folder": f"ckpt_{steps}", "timesteps": steps, "curve_points": 1}))
    (job / "progress.json").write_text(json.dumps({"timesteps": steps + 1234, "total": 300000}))
    (job / "ckpt_99.tmp").mkdir()  # a checkpoint being written: not part of the carry
    if finished:
        (job / "result.json").write_text("{}")
    return job


def _land(repo: Path, results: str, name: str) -> None:
    """What land.sh does for a finished job: its result.json copied under the repository's results/."""
    landed = repo / "results" / results / "jobs" / name
    landed.mkdir(parents=True)
    landed.joinpath("result.json").write_text("{}")


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _restores(home: Path, repo: Path, job: Path, expected: dict[str, bytes], steps: int) -> None:
    """``carry.sh restore`` brings the job back at ``steps``, its files as carried (progress.json aside)."""
    restored = _run("carry.sh", "restore", home=home, CARRY_REPO=str(repo))
    assert restored.returncode == 0, restored.stderr
    assert f"restored at {steps} steps" in restored.stdout
    tree = _tree(job)
    tree.pop("progress.json")
    assert tree == expected


def _lose_branch_and_worktree(repo: Path) -> None:
    """What a cut-off session lost: the carry's branch and its pinned worktree (the clone and objects aside)."""
    subprocess.run(["git", "-C", str(repo), "branch", "-D", "tad-runs-carry"], check=True, capture_output=True)
    shutil.rmtree(repo.parent / "tad-runs-carry")
    subprocess.run(["git", "-C", str(repo), "worktree", "prune"], check=True)


def test_carry_round_trip_restores_the_checkpoint_and_skips_finished_and_fresh_jobs(tmp_path):
    home, repo = _carry_home(tmp_path)
    runs = home / "tad-runs"
    job = _job(runs, "grid-fwdback/a", "dreamer_s2", 20000)
    _job(runs, "grid-vel", "tad_s0", 0)  # only the step-0 checkpoint: nothing to carry
    _job(runs, "grid-vel", "tad_s1", 10000, finished=True)
    _land(repo, "hc_vel_300k", "tad_s1")  # finished and landed: nothing to carry
    expected = {k: v for k, v in _tree(job).items() if not k.startswith("ckpt_99.tmp") and k != "progress.json"}

    saved = _run("carry.sh", "save", home=home, CARRY_REPO=str(repo))
    assert saved.returncode == 0, saved.stderr
    files = subprocess.run(["git", "-C", str(repo), "ls-tree", "--name-only", "tad-runs-carry"], capture_output=True,
                           text=True, check=True).stdout.split()
    assert files == ["grid-fwdback+a+dreamer_s2.tar.xz"]

    shutil.rmtree(runs / "grid-fwdback")  # the next machine has no run folder
    restored = _run("carry.sh", "restore", home=home, CARRY_REPO=str(repo))
    assert restored.returncode == 0, restored.stderr
    tree = _tree(job)
    # the progress is the checkpoint's, so that the queue counts the carried steps as done
    assert json.loads(tree.pop("progress.json")) == {"timesteps": 20000, "total": 300000}
    assert tree == expected

    # a live folder at or past the carry is left alone
    (job / "curve.jsonl").write_text("newer\n")
    again = _run("carry.sh", "restore", home=home, CARRY_REPO=str(repo))
    assert "at or past the carry here; skipped" in again.stdout
    assert (job / "curve.jsonl").read_text() == "newer\n"


def test_carry_keeps_the_last_carry_when_a_checkpoint_cannot_be_taken(tmp_path):
    home, repo = _carry_home(tmp_path)
    runs = home / "tad-runs"
    job = _job(runs, "grid-cheetah", "tad_s0", 10000)
    assert _run("carry.sh", "save", home=home, CARRY_REPO=str(repo)).returncode == 0
    before = subprocess.run(["git", "-C", str(repo), "rev-parse", "tad-runs-carry"], capture_output=True, text=True,
                            check=True).stdout
    # checkpoint.json points at a folder that is gone (a broken run folder): the save refuses to replace the carry
    shutil.rmtree(job / "ckpt_10000")
    (job / "checkpoint.json").write_text(json.dumps({"folder": "ckpt_20000", "timesteps": 20000, "curve_points": 1}))
    failed = _run("carry.sh", "save", home=home, CARRY_REPO=str(repo), CARRY_RETRY_WAIT="0")
    assert failed.returncode != 0
    assert "no complete checkpoint could be taken" in failed.stdout
    after = subprocess.run(["git", "-C", str(repo), "rev-parse", "tad-runs-carry"], capture_output=True, text=True,
                           check=True).stdout
    assert after == before


def test_carry_deletes_the_branch_once_nothing_is_unfinished(tmp_path):
    home, repo = _carry_home(tmp_path)
    runs = home / "tad-runs"
    job = _job(runs, "grid-vel", "tad_s0", 10000)
    assert _run("carry.sh", "save", home=home, CARRY_REPO=str(repo)).returncode == 0
    (job / "result.json").write_text("{}")
    _land(repo, "hc_vel_300k", "tad_s0")
    done = _run("carry.sh", "save", home=home, CARRY_REPO=str(repo))
    assert done.returncode == 0, done.stderr
    branches = subprocess.run(["git", "-C", str(repo), "branch", "--list", "tad-runs-carry"], capture_output=True,
                              text=True, check=True).stdout
    assert branches.strip() == ""


def test_carry_outlives_the_branch_in_its_pinned_worktree(tmp_path):
    home, repo = _carry_home(tmp_path)
    runs = home / "tad-runs"
    job = _job(runs, "grid-cheetah", "dreamer_s0", 30000)
    expected = {k: v for k, v in _tree(job).items() if not k.startswith("ckpt_99.tmp") and k != "progress.json"}
    saved = _run("carry.sh", "save", home=home, CARRY_REPO=str(repo))
    assert saved.returncode == 0, saved.stderr
    carry = subprocess.run(["git", "-C", str(repo), "rev-parse", "tad-runs-carry"], capture_output=True, text=True,
                           check=True).stdout.strip()

    # a replacement keeps main and the worktrees at their commits, but no other branch
    subprocess.run(["git", "-C", str(repo), "branch", "-D", "tad-runs-carry"], check=True, capture_output=True)
    shutil.rmtree(runs / "grid-cheetah")
    _restores(home, repo, job, expected, 30000)
    again = subprocess.run(["git", "-C", str(repo), "rev-parse", "tad-runs-carry"], capture_output=True, text=True,
                           check=True).stdout.strip()
    assert again == carry

    # once nothing is unfinished (or unlanded) the pinned worktree goes with the branch
    (job / "result.json").write_text("{}")
    _land(repo, "cheetah_speed_500k", "dreamer_s0")
    assert _run("carry.sh", "save", home=home, CARRY_REPO=str(repo)).returncode == 0
    assert not (tmp_path / "tad-runs-carry").exists()
    worktrees = subprocess.run(["git", "-C", str(repo), "worktree", "list"], capture_output=True, text=True,
                               check=True).stdout
    assert "tad-runs-carry" not in worktrees


def test_carry_outlives_the_branch_and_the_worktree_in_its_clone_then_in_the_objects(tmp_path):
    home, repo = _carry_home(tmp_path)
    runs = home / "tad-runs"
    job = _job(runs, "grid-walker-sw", "tad_s0", 40000)
    expected = {k: v for k, v in _tree(job).items() if not k.startswith("ckpt_99.tmp") and k != "progress.json"}
    assert _run("carry.sh", "save", home=home, CARRY_REPO=str(repo)).returncode == 0
    carry = subprocess.run(["git", "-C", str(repo), "rev-parse", "tad-runs-carry"], capture_output=True, text=True,
                           check=True).stdout.strip()
    clone = home / "carry-clone"
    held = subprocess.run(["git", "-C", str(clone), "rev-parse", "refs/remotes/origin/tad-runs-carry"],
                          capture_output=True, text=True, check=True).stdout.strip()
    assert held == carry

    # a session cut off mid-way: the branch, the pinned worktree and their objects are gone, the clone is kept
    _lose_branch_and_worktree(repo)
    subprocess.run(["git", "-C", str(repo), "reflog", "expire", "--expire=now", "--all"], check=True)
    subprocess.run(["git", "-C", str(repo), "gc", "-q", "--prune=now"], check=True)
    lost = subprocess.run(["git", "-C", str(repo), "cat-file", "-e", carry], capture_output=True)
    assert lost.returncode != 0
    shutil.rmtree(runs / "grid-walker-sw")
    _restores(home, repo, job, expected, 40000)

    # neither the clone: the newest carry commit left in the objects
    newer = _job(runs, "grid-cheetah", "dreamer_s0", 50000)
    time.sleep(1.1)  # the newest carry by its commit time
    assert _run("carry.sh", "save", home=home, CARRY_REPO=str(repo)).returncode == 0
    _lose_branch_and_worktree(repo)
    shutil.rmtree(clone)
    shutil.rmtree(runs / "grid-cheetah")
    restored = _run("carry.sh", "restore", home=home, CARRY_REPO=str(repo))
    assert restored.returncode == 0, restored.stderr
    assert "grid-cheetah/dreamer_s0 restored at 50000 steps" in restored.stdout
    assert (newer / "checkpoint.json").exists()


def test_carry_keeps_a_finished_job_until_it_is_landed(tmp_path):
    home, repo = _carry_home(tmp_path)
    runs = home / "tad-runs"
    job = _job(runs, "grid-walker-wp", "dreamer_s0", 300000, finished=True)
    (job / "zoo" / "TadWalkerWalkProstrate-v0.zip").write_bytes(os.urandom(4096))  # the final model
    (job / "result.json").write_text('{"final": 1}')
    saved = _run("carry.sh", "save", home=home, CARRY_REPO=str(repo))
    assert saved.returncode == 0, saved.stderr
    assert "grid-walker-wp/dreamer_s0 finished, not landed" in saved.stdout
    final = {k: v for k, v in _tree(job).items() if k in ("result.json", "curve.jsonl") or k.startswith("zoo")}

    # the machine is replaced before land.sh ran: the next one gets the finished run back, for land.sh
    shutil.rmtree(runs / "grid-walker-wp")
    restored = _run("carry.sh", "restore", home=home, CARRY_REPO=str(repo))
    assert restored.returncode == 0, restored.stderr
    assert "grid-walker-wp/dreamer_s0 restored finished" in restored.stdout
    assert {k: v for k, v in _tree(job).items() if k in final} == final

    # landed (the same result.json under results/): nothing left to carry
    landed = repo / "results" / "walker_walk_prostrate_300k" / "jobs" / "dreamer_s0"
    landed.mkdir(parents=True)
    shutil.copy(job / "result.json", landed)
    done = _run("carry.sh", "save", home=home, CARRY_REPO=str(repo))
    assert done.returncode == 0, done.stderr
    assert "nothing unfinished or unlanded" in done.stdout
