"""The rl_zoo3 launcher: registration, argv defaults, the YAMLs, train / enjoy through rl_zoo3 itself.

Sampling (the whole grid is 10 algorithms x 19 ids): the ``.dmc`` / ``.mujoco`` anchors are the only
settings an entry has besides ``n_timesteps``, so CI trains every algorithm on one DMC id (Pendulum
angle: the cheapest physics) for a few hundred steps with tiny sizes; ``-m slow`` also trains every
algorithm on a MuJoCo id and every id of the suite with one algorithm each (round robin).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
import yaml

import tad_envs
from sb3_tad.experiments import zoo

FAST_ID = "TadPendulumAngle-v0"
MUJOCO_ID = "TadHalfCheetahFwdBack-v0"
REWARD_INFORMED = {"sac_r", "recurrentppo_r", "tad", "tad_sc", "tad_param", "dreamer", "dreamer_r", "planet"}

# Tiny sizes so that a few hundred steps run in seconds; keys each family's constructor accepts.
TINY = {
    "sac": ["learning_starts:50", "buffer_size:1000", "batch_size:32", "policy_kwargs:dict(net_arch=[32, 32])"],
    "ppo": ["n_envs:2", "n_steps:32", "batch_size:32", "n_epochs:1", "policy_kwargs:dict(net_arch=[32, 32])"],
    "recurrentppo": [
        "n_envs:2", "n_steps:32", "batch_size:32", "n_epochs:1",
        "policy_kwargs:dict(net_arch=[32], lstm_hidden_size=16, enable_critic_lstm=True)",
    ],
    "tad": [
        "learning_starts:50", "buffer_size:2000", "batch_size:4", "seq_len:8",
        "behavior_kwargs:dict(imagination_batch=16, imagination_horizon=5)", "train_freq:10", "policy_kwargs:dict(deter_size=16, stoch_size=4, hidden_size=16)",
    ],
}
TINY["planet"] = [*TINY["tad"], "planner_kwargs:dict(horizon=3, iterations=2, candidates=16, top_k=4)"]
FAMILY = {
    "sac": "sac", "sac_r": "sac", "ppo": "ppo", "recurrentppo": "recurrentppo", "recurrentppo_r": "recurrentppo",
    "tad": "tad", "tad_sc": "tad", "tad_param": "tad", "dreamer": "tad", "dreamer_r": "tad", "planet": "planet",
}


def _train(algo: str, env_id: str, folder: Path, n: int = 200, episode_steps: int = 40, params: Sequence[str] = ()) -> Path:
    zoo.train(
        ["--algo", algo, "--env", env_id, "-n", str(n), "--seed", "0", "-f", str(folder), "--eval-freq", str(n // 2),
         "--eval-episodes", "2", "--verbose", "0", "--env-kwargs", f"episode_steps:{episode_steps}",
         "-params", *TINY[FAMILY[algo]], *params]
    )
    runs = sorted((folder / algo).glob(f"{env_id}_*"))
    assert runs, f"no run folder under {folder / algo}"
    return runs[-1]


# ----------------------------------------------------------------------------- registration and argv
def test_register_adds_every_name_to_rl_zoo3_algos():
    from rl_zoo3 import ALGOS
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import SAC

    from sb3_tad.tad import TAD, Dreamer, DreamerWithReward

    assert zoo.register_algorithms() == {}
    expected = {"tad": TAD, "tad_sc": TAD, "tad_param": TAD, "dreamer": Dreamer, "dreamer_r": DreamerWithReward,
                "sac_r": SAC, "recurrentppo": RecurrentPPO, "recurrentppo_r": RecurrentPPO}
    for name, cls in expected.items():
        assert ALGOS[name] is cls
    # rl_zoo3's scripts read the very same dict object.
    import rl_zoo3.enjoy
    import rl_zoo3.train

    assert rl_zoo3.train.ALGOS is ALGOS and rl_zoo3.enjoy.ALGOS is ALGOS


def test_train_argv_fills_config_and_gym_packages():
    argv = zoo.train_argv(["--algo", "tad", "--env", FAST_ID])
    assert argv[argv.index("--conf-file") + 1] == str(zoo.CONFIG_DIR / "tad.yml")
    assert argv[argv.index("--gym-packages") + 1 :][:1] == ["tad_envs"]
    # a user's own packages are kept (nargs="+" keeps only the last occurrence, so no second flag)
    argv = zoo.train_argv(["--algo", "sac", "--gym-packages", "my_envs", "--env", FAST_ID, "-conf", "x.yml"])
    assert argv.count("--gym-packages") == 1 and argv.count("--conf-file") == 0
    i = argv.index("--gym-packages")
    assert argv[i + 1 : i + 3] == ["tad_envs", "my_envs"] and argv[i + 3] == "--env"


def test_enjoy_argv_defaults_to_local_logs_without_render():
    argv = zoo.enjoy_argv(["--algo", "tad", "--env", FAST_ID])
    assert argv[argv.index("--folder") + 1] == "logs" and "--no-render" in argv
    argv = zoo.enjoy_argv(["--algo", "tad", "--env", FAST_ID, "-f", "runs", "--render"])
    assert "--folder" not in argv and "--render" not in argv and "--no-render" not in argv


def test_package_dispatcher_lists_and_routes_commands(capsys):
    from sb3_tad.__main__ import COMMANDS, main

    main([])
    out = capsys.readouterr().out
    assert all(f"python -m sb3_tad {name}" in out for name in COMMANDS)
    main(["zoo", "--help"])
    assert "tad (TAD-CE)" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="unknown command 'train'"):
        main(["train"])


def test_unknown_algorithm_and_command_are_named():
    with pytest.raises(ValueError, match="unknown algorithm 'nope'"):
        zoo.algorithm_class("nope")
    with pytest.raises(SystemExit, match="unknown command 'fly'"):
        zoo.main(["fly"])
    with pytest.raises(FileNotFoundError, match="no hyperparameter file"):
        zoo.load_hyperparams("nope", FAST_ID)


# ----------------------------------------------------------------------------- the YAMLs
@pytest.mark.parametrize("algo", sorted(zoo.ALGORITHMS))
def test_yaml_has_an_entry_for_every_suite_id(algo):
    path = zoo.config_path(algo)
    entries = yaml.safe_load(path.read_text())
    ids = [k for k in entries if not k.startswith(".")]
    assert set(ids) == set(tad_envs.ENV_IDS), f"{path.name}: missing {set(tad_envs.ENV_IDS) - set(ids)}, extra {set(ids) - set(tad_envs.ENV_IDS)}"
    for env_id in ids:
        hp = zoo.load_hyperparams(algo, env_id)
        assert hp["n_timesteps"] >= 1e4 and isinstance(hp["policy"], str)
        has_wrapper = "env_wrapper" in hp
        assert has_wrapper == (algo in REWARD_INFORMED), f"{algo}/{env_id}: env_wrapper {'present' if has_wrapper else 'missing'}"
        if algo == "recurrentppo_r":  # RL2 sees the previous action too
            assert hp["env_wrapper"][0]["tad_envs.wrappers.RewardObservationWrapper"]["include_action"] is True
    # budgets and sizes name their paper-scale values beside them
    assert len(re.findall(r"#[^\n]*paper-scale", path.read_text())) >= len(tad_envs.ENV_IDS)
    bare = [line for line in path.read_text().splitlines() if "n_timesteps:" in line and "paper-scale" not in line]
    assert not bare, f"{path.name}: budgets without their paper-scale value: {bare}"


def test_yaml_variants_set_their_flags():
    assert zoo.load_hyperparams("tad", FAST_ID)["task_loss"] == "ce"
    assert zoo.load_hyperparams("tad_sc", FAST_ID)["task_loss"] == "sc"
    assert zoo.load_hyperparams("tad_param", FAST_ID)["task_loss"] == "param"
    dreamer = zoo.load_hyperparams("dreamer", FAST_ID)
    assert dreamer["task_loss"] is None and dreamer["reward_input"] is None  # YAML null: the one "off" value
    assert zoo.load_hyperparams("dreamer_r", FAST_ID)["task_loss"] is None
    assert zoo.load_hyperparams("tad_sc", FAST_ID)["task_loss_kwargs"] == {"sc_temperature": 0.1}


# ----------------------------------------------------------------------------- training through rl_zoo3
@pytest.mark.parametrize("algo", sorted(zoo.ALGORITHMS))
def test_each_algorithm_trains_through_the_launcher(algo, tmp_path, capsys):
    run = _train(algo, FAST_ID, tmp_path)
    assert (run / f"{FAST_ID}.zip").is_file() and (run / "best_model.zip").is_file()
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["timesteps"].size >= 1 and evaluations["results"].shape[1] == 2  # --eval-episodes 2
    config = yaml.load((run / FAST_ID / "config.yml").read_text(), Loader=yaml.UnsafeLoader)  # rl_zoo3 dumps an OrderedDict
    assert ("env_wrapper" in dict(config)) == (algo in REWARD_INFORMED)


def test_collection_noise_is_sb3_action_noise_from_rl_zoo3_keys(tmp_path):
    """TAD has no noise argument of its own: rl_zoo3's ``noise_type`` / ``noise_std`` (the ladder's ``tad_noise``)
    give it SB3's NormalActionNoise, which its collection adds to the sampled actions."""
    from stable_baselines3.common.noise import NormalActionNoise

    from benchmarks.ladder import VARIANTS
    from sb3_tad import TAD

    assert dict(VARIANTS["tad_noise"].params) == {"noise_type": "normal", "noise_std": 0.3}
    run = _train("tad", FAST_ID, tmp_path, n=100, params=["noise_type:'normal'", "noise_std:0.3"])
    noise = TAD.load(run / f"{FAST_ID}.zip").action_noise
    assert isinstance(noise, NormalActionNoise) and np.allclose(noise._sigma, 0.3)


@pytest.fixture(scope="module")
def tad_folder(tmp_path_factory) -> Path:
    """One TAD run (300 steps) shared by the enjoy and plot tests."""
    folder = tmp_path_factory.mktemp("tad_run")
    _train("tad", FAST_ID, folder, n=300)
    return folder


def test_enjoy_runs_a_trained_tad(tad_folder, capsys):
    capsys.readouterr()
    zoo.enjoy(["--algo", "tad", "--env", FAST_ID, "-f", str(tad_folder), "-n", "45", "--load-best",
               "--env-kwargs", "episode_steps:40"])
    out = capsys.readouterr().out
    # 40 control steps at action repeat 2: two whole episodes in 45 steps, with the recurrent state carried
    assert out.count("Episode Length 20") == 2 and "2 Episodes" in out


def test_rl_zoo3_plot_train_reads_a_tad_run(tad_folder, monkeypatch):
    pytest.importorskip("seaborn")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    drawn = []
    monkeypatch.setattr(plt, "show", lambda *a, **k: drawn.extend(line for ax in plt.gcf().axes for line in ax.lines))
    zoo.main(["plot_train", "--algo", "tad", "--env", FAST_ID, "-f", str(tad_folder), "-x", "steps", "-y", "reward", "-w", "2"])
    assert drawn and len(drawn[0].get_xdata()) > 0  # the monitor's episodes of the TAD run, on rl_zoo3's own plot


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(zoo.ALGORITHMS))
def test_each_algorithm_trains_on_a_mujoco_id(algo, tmp_path):
    run = _train(algo, MUJOCO_ID, tmp_path, episode_steps=20)
    assert (run / "evaluations.npz").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("k,env_id", list(enumerate(tad_envs.ENV_IDS)))
def test_every_id_trains_with_one_algorithm(k, env_id, tmp_path):
    algo = sorted(zoo.ALGORITHMS)[k % len(zoo.ALGORITHMS)]
    run = _train(algo, env_id, tmp_path, episode_steps=40)
    assert (run / "evaluations.npz").is_file()


def test_launcher_defaults_to_one_torch_thread():
    # torch's default pool collapses beside one busy neighbour process (benchmarks/README.md, "Torch threads")
    for make_argv in (zoo.train_argv, zoo.enjoy_argv):
        argv = make_argv(["--algo", "tad", "--env", FAST_ID])
        assert argv[argv.index("--num-threads") + 1] == "1"
        argv = make_argv(["--algo", "tad", "--env", FAST_ID, "--num-threads", "-1"])  # the user's choice wins
        assert argv.count("--num-threads") == 1 and argv[argv.index("--num-threads") + 1] == "-1"


def test_the_papers_methods_carry_the_papers_names_in_tables():
    paper = {"tad": "TAD-CE", "tad_sc": "TAD-SC", "tad_param": "TAD-Continuous", "dreamer": "Dreamer", "planet": "PlaNet"}
    assert {algo: zoo.LABELS[algo] for algo in paper} == paper
