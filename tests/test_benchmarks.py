"""Smoke tests of the benchmarks: each runs at tiny sizes and writes results with the documented schema."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `benchmarks` is a folder of scripts, not installed

from benchmarks import throughput, time_to_result  # noqa: E402


def test_throughput_tiny_writes_schema(tmp_path: Path) -> None:
    out = tmp_path / "throughput.json"
    throughput.run(out, tiny=True, configs=["a_dreamer_pytorch", "b_cpu_default"], env_ids=["TadPendulumAngle-v0"], pixels=False, threads=1)
    data = json.loads(out.read_text())
    assert data["schema_version"] == throughput.SCHEMA_VERSION and data["mode"] == "tiny"
    assert data["machine"]["torch_threads"] == 1 and len(data["machine"]["load_avg_start"]) == 3
    assert data["square_matmul_gflops"] > 0
    assert set(data["update"]) == {"a_dreamer_pytorch", "b_cpu_default"}
    for r in data["update"].values():
        parts = ("total", "world_model", "actor", "critic", "other")
        assert set(r["seconds"]) == set(parts) and set(r["gflop"]) == set(parts)
        s = r["seconds"]
        assert 0 < s["total"]["p10"] <= s["total"]["median"] <= s["total"]["p90"]
        for part in ("world_model", "actor", "critic"):
            assert s[part]["median"] > 0 and r["gflop"][part] > 0
        # the split accounts for the whole update (the remainder is replay sampling and logging, small)
        assert 0 <= s["other"]["median"] < s["total"]["median"]
        assert r["gflop"]["other"] == pytest.approx(0.0, abs=1e-9)
        # the reference replays exactly the FLOP-carrying ops the counter saw in one update
        assert r["reference"]["flops"] == pytest.approx(r["gflop"]["total"] * 1e9, rel=1e-6)
        assert r["reference"]["gflops_per_s"] > 0 and r["achieved_gflops_per_s"] > 0
        assert r["fraction_of_reference"] == pytest.approx(r["achieved_gflops_per_s"] / r["reference"]["gflops_per_s"])
    assert {(a["n_envs"], a["deterministic"]) for a in data["acting"]} == {(1, True), (1, False), (8, True), (8, False)}
    assert all(a["ms_per_env_step"] > 0 for a in data["acting"])
    (env,) = data["env_steps"]
    assert env["env"] == "TadPendulumAngle-v0" and env["error"] is None and env["steps_per_s"] > 0
    (state,) = data["memory"]["replay"]
    assert state["obs"] == "state" and not state["stores_next_obs"] and state["bytes_per_step"] > 0
    assert data["memory"]["peak_rss_mb"] > 0
    assert set(data["targets"]) >= {"dreamer_sizes_flops_fraction_ge_0.9", "cpu_default_5x_cheaper", "1m_state_steps_le_0.5gb"}
    assert "| b_cpu_default |" in out.with_suffix(".md").read_text()


def test_throughput_rejects_unknown_config(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown update configs"):
        throughput.run(tmp_path / "x.json", tiny=True, configs=["nope"], pixels=False)


def test_time_to_result_tiny_writes_and_resumes(tmp_path: Path) -> None:
    tiny = {
        "learning_starts": 20, "batch_size": 2, "seq_len": 4, "behavior_kwargs": {"imagination_batch": 4, "imagination_horizon": 3},
        "policy_kwargs": {"deter_size": 8, "stoch_size": 4, "hidden_size": 8},
    }  # fmt: skip
    args = [
        "--seeds", "0", "--budget-minutes", "5", "--eval-every", "30", "--n-eval-episodes", "1", "--threads", "1",
        "--out-dir", str(tmp_path), "--env-kwargs", json.dumps({"episode_steps": 20}), "--tad-kwargs", json.dumps(tiny),
    ]  # fmt: skip
    time_to_result.main([*args, "--max-env-steps", "30"])
    state = json.loads((tmp_path / "seed0" / "state.json").read_text())
    assert state["env_steps"] == 30 and not state["finished"] and state["stop_reason"] == "max_env_steps"
    assert (tmp_path / "seed0" / "model.zip").exists() and (tmp_path / "seed0" / "replay.pkl").exists()
    # resuming continues from the checkpoint: the step count and the training clock keep growing
    summary = time_to_result.main([*args, "--max-env-steps", "60"])
    lines = [json.loads(x) for x in (tmp_path / "seed0" / "progress.jsonl").read_text().splitlines()]
    assert [x["env_steps"] for x in lines] == [30, 60]
    assert lines[1]["train_minutes"] > lines[0]["train_minutes"] and lines[1]["n_updates"] > lines[0]["n_updates"]
    assert {"test_return", "per_task", "load_avg"} <= set(lines[0])
    assert summary["n_seeds"] == 1 and summary["n_reached"] == 0 and summary["mean_minutes_to_target"] is None
    assert json.loads((tmp_path / "summary.json").read_text())["target"] == 800.0
    assert not list(tmp_path.rglob("*.tmp*"))  # atomic writes leave no temporary files behind


def test_random_policy_rewards_finds_the_exploration_gap(tmp_path: Path) -> None:
    from benchmarks import random_policy_rewards as rpr

    rows = rpr.random_policy_rewards("TadCheetahSpeed-v0", episodes=1)
    assert [(r["split"], r["task"]) for r in rows][:1] == [("train", "speed=0.5,b=0.2")] and len(rows) == 6
    share = {r["task"]: r["rewarded_share"] for r in rows}
    # random actions move the cheetah well below 1 m/s: only the slowest task pays, the 3 m/s band never does
    assert share["speed=0.5,b=0.2"] > 0.02 and share["speed=3,b=0.2"] == 0.0
    assert all(r["speed_p99"] is not None and r["speed_p99"] < 2.0 for r in rows)
    out = tmp_path / "table.md"
    rpr.main(["--env", "TadCheetahSpeed-v0", "--episodes", "1", "--out", str(out)])
    assert "| train | speed=0.5,b=0.2 |" in out.read_text()
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        rpr.random_policy_rewards("TadCheetahSpeed-v0", episodes=0)


def test_pinned_task_writes_one_line_per_evaluation(tmp_path: Path) -> None:
    from benchmarks import pinned_task

    out = tmp_path / "curve.jsonl"
    argv = ["--task", '{"a": 0.5, "b": 0.2}', "-n", "100", "--eval-every", "50", "--learning-starts", "100", "--out", str(out)]
    lines = pinned_task.main(["--algo", "dreamer", *argv])
    assert [line["env_steps"] for line in lines] == [50, 100]
    assert lines[-1]["task"] == {"a": 0.5, "b": 0.2} and lines[-1]["mean_speed"] is not None
    assert [json.loads(line)["env_steps"] for line in out.read_text().splitlines()] == [50, 100]
    with pytest.raises(SystemExit):
        pinned_task.main(["--task", "[0.5]", "-n", "10"])


def test_actor_saturation_reads_the_actor_means(tmp_path: Path) -> None:
    from benchmarks import actor_saturation

    from sb3_tad import TAD

    model = TAD("MultiInputPolicy", "TadPendulumAngle-v0", seed=0, learning_starts=10, policy_kwargs=dict(deter_size=8, stoch_size=4, hidden_size=8))
    out = actor_saturation.actor_saturation(model, "TadPendulumAngle-v0", task_id=1)
    assert out["steps"] == 500 and len(out["median_abs_mean_per_dim"]) == 1 and 0.0 <= out["share_above_threshold"] <= 1.0
    layer = model.policy.actor.net[-1]  # zero output weights: every mean is exactly 0, nothing is saturated
    for p in layer.parameters():
        p.data.zero_()
    assert actor_saturation.actor_saturation(model, "TadPendulumAngle-v0")["median_abs_mean"] == 0.0


def test_reward_shortcut_action_sensitivity_tells_a_blind_model(tmp_path: Path) -> None:
    """The action-sensitivity measure is zero exactly when no action can change an imagined reward (the action's
    input weights zeroed), and positive otherwise; the one-step probe reads the GRU's reward input."""
    from benchmarks import reward_shortcut
    from tests.toy_envs import ToySpeedEnv

    from sb3_tad import TAD, Dreamer

    tiny = dict(learning_starts=60, batch_size=4, seq_len=8, train_freq=10, behavior_kwargs=dict(imagination_batch=16), policy_kwargs=dict(deter_size=8, stoch_size=4, hidden_size=8))
    model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, reward_input="gru", **tiny)  # the probe's route
    model.learn(120)
    model.save_replay_buffer(tmp_path / "replay.pkl")
    model.save(tmp_path / "model")
    out = reward_shortcut.main([str(tmp_path / "model.zip"), "--replay", str(tmp_path / "replay.pkl"), "--sequences", "8"])
    assert out["reward_input"] == "gru" and out["sequences"] == 8
    sens = out["action_sensitivity"]
    assert sens["rewarded"]["rows"] > 0 and sens["rewarded"]["grad_abs"] > 0
    step = out["imagined_step"]["rewarded"]
    assert step["fed_zero"] != step["fed_max"]
    model.policy.world_model.rssm.img_in_action.weight.data.zero_()  # actions no longer reach the dynamics
    blind = reward_shortcut.reward_shortcut(model, n_sequences=8)["action_sensitivity"]
    assert blind["rewarded"]["grad_abs"] == 0.0
    # the zeroed-input filtering error of a reward-blind model equals the true-input one; it is still measured
    dreamer = Dreamer("MultiInputPolicy", ToySpeedEnv(), seed=0, **tiny)
    dreamer.learn(80)
    out = reward_shortcut.reward_shortcut(dreamer, n_sequences=8)
    assert out["filtering"]["mse_true_input"] == out["filtering"]["mse_zeroed_input"]
    assert "rewarded" not in out["imagined_step"] and out["action_sensitivity"]["rewarded"]["grad_abs"] > 0


def test_threads_benchmark_runs_each_setting_in_its_own_process(tmp_path: Path) -> None:
    from benchmarks import threads

    out = tmp_path / "threads.json"
    rows = threads.main(["--steps", "60", "--learning-starts", "20", "--threads", "1", "--out", str(out)])
    assert [(r["threads"], r["loaded"]) for r in rows] == [(1, False), (1, True)]
    assert all(r["updates"] > 0 and r["fps"] > 0 for r in rows)
    assert json.loads(out.read_text())["rows"] == rows
    table = out.with_suffix(".md").read_text()
    assert "| none added | 1 |" in table and "| +1 busy-loop process | 1 |" in table


def test_behavior_probe_measures_a_saved_model_and_fresh_updates(tmp_path: Path) -> None:
    """The probe's first row describes the saved behaviour (per training task too); later rows follow updates of a
    fresh behaviour on the frozen world model, which must not change."""
    from benchmarks import behavior_probe

    from sb3_tad import TAD
    from tests.presets import TINY_TAD
    from tests.toy_envs import ToySpeedEnv

    model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, **TINY_TAD)
    model.learn(120)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "replay.pkl")
    wm_before = {k: v.clone() for k, v in model.policy.world_model.state_dict().items()}
    argv = [str(tmp_path / "model.zip"), "--replay", str(tmp_path / "replay.pkl"), "--updates", "4", "--every", "2",
            "--policy-kwargs", '{"actor_dist": "bounded_normal"}', "--out", str(tmp_path / "probe.jsonl")]  # fmt: skip
    rows = behavior_probe.main(argv)
    assert [r["update"] for r in rows] == [0, 2, 4]
    assert rows[0]["per_task"] and all(np.isfinite(r["value"]) and np.isfinite(r["value_if_consistent"]) for r in rows)
    assert len((tmp_path / "probe.jsonl").read_text().splitlines()) == 3
    behavior_probe.probe(model, updates=3, every=3, policy_kwargs={"actor_dist": "bounded_normal"})
    assert model.policy.behavior.actor.dist == "bounded_normal"  # a fresh behaviour with the overrides
    for key, value in model.policy.world_model.state_dict().items():
        assert th.equal(value, wm_before[key]), f"the probe changed the world model ({key})"


def test_kl_floor_counts_the_steps_under_the_free_nats(tmp_path: Path, capsys) -> None:
    """The share under the floor is all steps for a huge floor, none for a zero one; a folder without replay is named."""
    from benchmarks import kl_floor

    from sb3_tad import TAD
    from tests.presets import TINY_TAD
    from tests.toy_envs import ToySpeedEnv

    rows = []
    for free_nats in (1e3, 0.0):
        wm_kwargs = {"free_nats": free_nats, "kl_form": "plain"}  # the form whose floor stops all gradient
        model = TAD("MultiInputPolicy", ToySpeedEnv(), seed=0, world_model_kwargs=wm_kwargs, **TINY_TAD)
        model.learn(120)
        folder = tmp_path / f"fn{free_nats}"
        model.save(folder / "model")
        model.save_replay_buffer(folder / "replay_buffer.pkl")
        rows += kl_floor.main([str(folder), "--batches", "2", "--batch-size", "4"])
    assert [r["below_floor"] for r in rows] == [1.0, 0.0]
    assert [r["free_nats"] for r in rows] == [1e3, 0.0] and all(r["kl_mean"] > 0 and r["kl_form"] == "plain" for r in rows)
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        kl_floor.main([str(tmp_path / "empty")])
    assert "has no model.zip" in capsys.readouterr().err
    from stable_baselines3 import SAC

    sac = SAC("MlpPolicy", ToySpeedEnv(), learning_starts=10, seed=0).learn(20)
    sac.save(tmp_path / "sac" / "model")
    sac.save_replay_buffer(tmp_path / "sac" / "replay_buffer.pkl")
    with pytest.raises(SystemExit):
        kl_floor.main([str(tmp_path / "sac"), "--algos", "sac"])
    assert "'sac' has no world model" in capsys.readouterr().err


def test_a_stopped_ladder_exits_130_and_leaves_no_job_training(tmp_path: Path) -> None:
    """``kill`` on the ladder (a chain of runs being stopped) stops its job too, without a traceback."""
    import signal

    from tests.test_harness import _stop_mid_job

    command = [sys.executable, "-m", "benchmarks.ladder", "--rungs", "R1", "--variants", "sac", "--seeds", "0",
               "-n", "10000", "--out", str(tmp_path), "--max-workers", "1"]
    done = _stop_mid_job(command, tmp_path / "R1" / "sac" / "jobs" / "sac_s0" / "progress.json", signal.SIGTERM)
    assert done.returncode == 130 and "Traceback" not in done.stderr, done.stderr


def test_ladder_r4_rows_and_table(tmp_path: Path) -> None:
    """R4 runs each learner once per seed, skips what is done, and lands in the ladder table."""
    from benchmarks import ladder

    ladder.run_r4([0], tmp_path, steps=30)
    rows = [json.loads(line) for line in (tmp_path / "R4" / "results.jsonl").read_text().splitlines()]
    assert [r["variant"] for r in rows] == list(ladder.R4_LEARNERS) and all(np.isfinite(r["test_return"]) for r in rows)
    ladder.run_r4([0], tmp_path, steps=30)  # nothing left to run
    assert len((tmp_path / "R4" / "results.jsonl").read_text().splitlines()) == 3
    summary = ladder.write_table(tmp_path)
    assert set(summary["rows"]) == {f"R4/{v}" for v in ladder.R4_LEARNERS}
    assert "| R4 | tad |" in (tmp_path / "ladder.md").read_text()


def test_ladder_r4_variants_lay_their_overrides_over_the_toy_preset(tmp_path: Path, monkeypatch) -> None:
    """An R4 variant keeps the toy preset's small network and changes only what the variant names."""
    import sb3_tad
    from benchmarks import ladder
    from tests.test_tad_learning import LEARN

    kl = ladder.r4_kwargs("tad_authors_kl")  # the class default KL in place of the preset's
    assert kl["world_model_kwargs"] == dict(ladder._AUTHORS_KL) and kl["policy_kwargs"] == LEARN["policy_kwargs"]
    nxt = ladder.r4_kwargs("tad_next")
    assert nxt["reward_input"] == "gru" and nxt["policy_kwargs"] == {**LEARN["policy_kwargs"], "reward_target": "next"}
    entropy = ladder.r4_kwargs("tad_fixed_entropy")["behavior_kwargs"]
    assert entropy == {**LEARN["behavior_kwargs"], "actor_entropy": 3e-4, "entropy_lr": None}
    assert "actor_entropy" not in LEARN["behavior_kwargs"]  # the preset itself is left alone
    for name in ("tad_noise", "sac"):
        with pytest.raises(ValueError, match=name):
            ladder.r4_kwargs(name)

    built = []

    class Recording(sb3_tad.TAD):
        def __init__(self, *args, **kwargs):
            built.append(kwargs)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(sb3_tad, "TAD", Recording)
    ladder.run_r4([0], tmp_path, steps=30, variants=["tad_gru"])
    assert built[0]["reward_input"] == "gru" and built[0]["policy_kwargs"] == LEARN["policy_kwargs"]
    rows = [json.loads(line) for line in (tmp_path / "R4" / "results.jsonl").read_text().splitlines()]
    assert [(r["variant"], r["seed"]) for r in rows] == [("tad_gru", 0)]


def test_reference_update_names_a_missing_checkout(tmp_path: Path) -> None:
    """The dreamer-pytorch side-by-side benchmark says what it needs when the path is not a checkout."""
    from benchmarks import reference_update

    (tmp_path / "models.py").write_text("")
    with pytest.raises(FileNotFoundError, match=r"not a dreamer-pytorch checkout: models.py and utils.py"):
        reference_update.main(["--reference", str(tmp_path)])


def test_update_speed_times_updates_and_learn_end_to_end(tmp_path: Path) -> None:
    """One round of one variant (this tree) in a child process: s/update and, with --learn-steps, env steps/s."""
    from benchmarks import update_speed

    root = str(Path(__file__).resolve().parents[1])
    out = tmp_path / "us.json"
    argv = ["--variant", f"here={root}", "--rounds", "1", "--fill", "60", "--warmup", "1", "--updates", "1", "--learn-steps", "20", "--out", str(out)]
    results = update_speed.main(argv)
    (variant,) = results["variants"]
    assert variant["round_medians"][0] > 0 and variant["round_fps"][0] > 0 and variant["fps_ratio_vs_reference"] == 1.0
    assert "env steps/s over learn(20)" in out.with_suffix(".md").read_text()


def test_update_profile_splits_an_update_into_products_and_the_rest(tmp_path: Path) -> None:
    """The eager child profiles real updates: every part is timed, the products carry the counted FLOPs, and the
    floor (products only) is the unprofiled median scaled by the products' share."""
    from benchmarks import update_profile

    out = tmp_path / "up.json"
    root = str(Path(__file__).resolve().parents[1])  # this tree as its own reference checkout
    argv = ["--no-compiled", "--rounds", "1", "--fill", "60", "--warmup", "1", "--updates", "1", "--profiled", "1",
            "--reference", root, "--out", str(out)]  # fmt: skip
    results = update_profile.main(argv)
    child = results["rounds"][0]["eager"]
    parts = child["profiled_s_per_update"]
    assert parts["gemm"] > 0 and parts["other"] > 0 and parts["compiled_kernels"] == 0.0  # nothing compiled eagerly
    assert results["flops_per_update"] > 1e9  # the class defaults: ~5.7 GFLOP of products per update
    share = parts["gemm"] / sum(parts.values())
    row = next(line for line in out.with_suffix(".md").read_text().splitlines() if line.startswith("| eager |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == f"{share:.0%}" and cells[5] == f"{child['median_s'] * share:.3f}"
    ref_s = results["rounds"][0]["reference"]["median_s"]
    assert cells[7] == f"{ref_s / child['median_s']:.2f}x / {ref_s / (child['median_s'] * share):.2f}x"
