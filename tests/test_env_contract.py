"""The contract every ``tad_envs`` id keeps (``tad_envs.core``), checked on every registered id.

A reset and a few steps per id and per check, so the whole file stays fast as ids are added.
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import tad_envs
from tad_envs.__main__ import main as cli_main
from tad_envs.core import TaskDistribution

ENV_IDS = tad_envs.ENV_IDS
N_STEPS = 3
NO_RENDER = {"render_mode": None}


def make(env_id: str, **kwargs) -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env_id, **kwargs)


@functools.lru_cache(maxsize=None)
def _cached_train_env(env_id: str) -> gym.Env:
    return make(env_id)


def train_env(env_id: str) -> gym.Env:
    """One train-split env per id, shared by the checks (building a dm_control env takes ~0.3 s)."""
    env = _cached_train_env(env_id)
    env.unwrapped.pin_task(None)  # pins are sticky: start every check unpinned
    return env


def dist_of(env: gym.Env) -> TaskDistribution:
    return env.unwrapped.task_distribution


def check_info(info: dict, env: gym.Env, split: str) -> None:
    dist = dist_of(env)
    assert set(info) >= {"task_id", "task", "split", "task_vector"}
    assert type(info["task_id"]) is int
    assert isinstance(info["task"], dict)
    assert info["split"] == split
    tasks = dist.tasks(split)
    assert -1 <= info["task_id"] < len(tasks)
    if info["task_id"] >= 0:
        assert info["task"] == tasks[info["task_id"]].as_dict()
    vec = info["task_vector"]
    assert isinstance(vec, np.ndarray) and vec.dtype == np.float32 and vec.shape == (dist.param_dim,)
    np.testing.assert_array_equal(vec, dist.vector(info["task"]))


def out_of_range_task(dist: TaskDistribution) -> tuple[dict, str]:
    """Task parameters the distribution must refuse, and the word its error must contain."""
    if dist.members:
        return {"member": "no-such-member"}, "member"
    params = dist.train_tasks[0].as_dict()
    name, lo, hi = dist.param_names[0], dist.param_low[0], dist.param_high[0]
    params[name] = float(hi) + 1.0 if math.isfinite(hi) else float(lo) - 1.0 if math.isfinite(lo) else math.nan
    return params, name


def test_ids_are_registered():
    assert len(ENV_IDS) == len(set(ENV_IDS)) >= 3
    for env_id in ENV_IDS:
        assert env_id.startswith("Tad") and env_id in gym.registry


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_info_on_reset_and_step(env_id):
    env = train_env(env_id)
    assert isinstance(dist_of(env), TaskDistribution)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    check_info(info, env, "train")
    first_task = info["task"]
    env.action_space.seed(0)
    for _ in range(N_STEPS):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert isinstance(reward, float) and math.isfinite(reward)
        assert type(terminated) is bool and type(truncated) is bool
        check_info(info, env, "train")
        assert info["task"] == first_task  # the task is fixed within an episode


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_test_split_uses_test_list(env_id):
    env = make(env_id, split="test")
    dist = dist_of(env)
    seen = set()
    for seed in range(6):
        _, info = env.reset(seed=seed)
        check_info(info, env, "test")
        seen.add(info["task_id"])
        assert info["task"] == dist.test_tasks[info["task_id"]].as_dict()
    last = dist.n_test - 1
    _, info = env.reset(options={"task_id": last})
    assert info["task_id"] == last and info["task"] == dist.test_tasks[last].as_dict()
    with pytest.raises(ValueError, match="task_id"):
        env.reset(options={"task_id": dist.n_test})
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_tasks_and_observations(env_id):
    def rollout(env):
        env.action_space.seed(7)
        obs, info = env.reset(seed=123)
        ids, observations = [info["task_id"]], [obs]
        observations.append(env.step(env.action_space.sample())[0])
        for _ in range(4):
            obs, info = env.reset()
            ids.append(info["task_id"])
            observations.append(obs)
        return ids, observations

    # A fresh instance and one that has already run other episodes must agree.
    fresh = make(env_id)
    ids_a, obs_a = rollout(fresh)
    fresh.close()
    ids_b, obs_b = rollout(train_env(env_id))
    assert ids_a == ids_b
    for a, b in zip(obs_a, obs_b):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_task_id_pin_is_sticky(env_id):
    env = train_env(env_id)
    k = dist_of(env).n_train - 1
    _, info = env.reset(seed=1, options={"task_id": k})
    assert info["task_id"] == k
    env.action_space.seed(1)
    for _ in range(3):
        env.step(env.action_space.sample())
        _, info = env.reset()
        assert info["task_id"] == k
    if dist_of(env).n_train > 1:
        env.reset(options={"task_id": None})
        assert {env.reset()[1]["task_id"] for _ in range(20)} != {k}


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_bad_inputs_raise_value_errors_naming_them(env_id):
    env = train_env(env_id)
    n = dist_of(env).n_train
    for bad_id in (n, -1):
        with pytest.raises(ValueError, match="task_id"):
            env.reset(options={"task_id": bad_id})
    with pytest.raises(ValueError, match="split"):
        make(env_id, split="validation")
    params, word = out_of_range_task(dist_of(env))
    with pytest.raises(ValueError, match=word):
        make(env_id, task=params)
    env.reset(seed=0)
    wrong = np.zeros((env.action_space.shape[0] + 1,), dtype=np.float32)
    with pytest.raises(ValueError, match="shape"):
        env.step(wrong)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_explicit_listed_task_pins_its_id(env_id):
    dist = dist_of(train_env(env_id))
    task = dist.train_tasks[-1]
    env = make(env_id, task=task.as_dict())
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert info["task_id"] == dist.n_train - 1 and info["task"] == task.as_dict()
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_dummy_vec_env(env_id):
    # make_vec_env asks for render_mode="rgb_array" unless told otherwise; state-only here.
    vec_env = make_vec_env(env_id, n_envs=2, seed=0, vec_env_cls=DummyVecEnv, env_kwargs=NO_RENDER)
    obs = vec_env.reset()
    assert obs.shape == (2, *vec_env.observation_space.shape)
    for info in vec_env.reset_infos:
        assert {"task_id", "task", "split", "task_vector"} <= set(info)
    for _ in range(N_STEPS):
        actions = np.stack([vec_env.action_space.sample() for _ in range(2)])
        obs, rewards, dones, infos = vec_env.step(actions)
        assert rewards.shape == (2,) and all("task_id" in i for i in infos)
    # Options reach every sub-env once; the pin is sticky, so later resets (and a VecEnv's
    # auto-resets, which pass no options) keep the task.
    vec_env.set_options({"task_id": 0})
    vec_env.reset()
    assert [i["task_id"] for i in vec_env.reset_infos] == [0, 0]
    vec_env.reset()
    assert [i["task_id"] for i in vec_env.reset_infos] == [0, 0]
    vec_env.close()


@pytest.mark.parametrize(
    ("env_id", "start_method"),
    [
        (ENV_IDS[0], "fork"),
        # forkserver / spawn workers start a fresh interpreter: "module:id" makes gymnasium
        # import tad_envs (and so register the ids) there first.
        ("tad_envs:TadHalfCheetahVel-v0", None),
    ],
)
def test_subproc_vec_env(env_id, start_method):
    vec_env = make_vec_env(
        env_id,
        n_envs=2,
        seed=0,
        vec_env_cls=SubprocVecEnv,
        env_kwargs=NO_RENDER,
        vec_env_kwargs={"start_method": start_method},
    )
    env_id = env_id.split(":")[-1]
    try:
        vec_env.reset()
        n_train = vec_env.get_attr("task_distribution")[0].n_train
        assert n_train == dist_of(train_env(env_id)).n_train
        for _ in range(N_STEPS):
            actions = np.stack([vec_env.action_space.sample() for _ in range(2)])
            _, rewards, _, infos = vec_env.step(actions)
            assert rewards.shape == (2,) and all(i["split"] == "train" for i in infos)
    finally:
        vec_env.close()


# ----------------------------------------------------------------------------- CLI
def test_cli_table_lists_every_id_without_gl():
    clean = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    cmd = [sys.executable, "-W", "ignore", "-m", "tad_envs"]
    out = subprocess.run(cmd, env=clean, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    header, rule, *lines = out.stdout.splitlines()
    assert header.split() == ["id", "observation", "action", "n_train", "n_test", "task_vector_dim", "params"]
    rows = {cells[0]: cells for cells in (re.split(r"\s{2,}", line) for line in lines)}
    assert sorted(rows) == sorted(ENV_IDS)
    for env_id, cells in rows.items():
        env = train_env(env_id)
        dist = dist_of(env)
        assert cells[1] == f"{env.observation_space.shape} float32" or not isinstance(env.observation_space, gym.spaces.Box)
        assert cells[3:6] == [str(dist.n_train), str(dist.n_test), str(dist.param_dim)]


def test_cli_one_id_lists_all_its_tasks(capsys):
    assert cli_main(["--id", "TadHalfCheetahVel-v0"]) == 0
    text = capsys.readouterr().out
    assert "train split (100 tasks)" in text and "test split (30 tasks)" in text
    assert cli_main(["--id", "TadHalfCheetahFwdBack-v0", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["n_train"], info["n_test"], info["params"]) == (2, 2, "direction in {-1, +1}")
    assert [t["params"] for t in info["tasks"]["train"]] == [{"direction": 1}, {"direction": -1}]
    assert info["tasks"]["test"][1]["vector"] == [-1.0]


def test_cli_unknown_id_is_an_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(["--id", "TadNoSuchEnv-v0"])
    assert exc.value.code == 2 and "TadNoSuchEnv-v0" in capsys.readouterr().err
