"""The Gymnasium-MuJoCo task distributions: checkers, rewards recomputed from the physics, task lists."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import tad_envs
from tad_envs.mujoco import (
    EPISODE_STEPS,
    N_TEST_TASKS,
    N_TRAIN_TASKS,
    HalfCheetahFwdBackEnv,
    HalfCheetahVelEnv,
    HumanoidDirec2DEnv,
)

MUJOCO_IDS = ("TadHalfCheetahFwdBack-v0", "TadHalfCheetahVel-v0", "TadHumanoidDirec2D-v0")
FRAME_SKIP = 5  # Half-Cheetah-v5 / Humanoid-v5 both step MuJoCo 5 times per control step


def make(env_id: str, **kwargs) -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env_id, **kwargs)


def test_ids_registered():
    for env_id in MUJOCO_IDS:
        assert env_id in tad_envs.ENV_IDS
        assert env_id in gym.registry


@pytest.mark.parametrize("env_id", MUJOCO_IDS)
def test_checkers_pass(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checkers warn about unbounded Box observations
        gym_check_env(make(env_id).unwrapped, skip_render_check=True)
        sb3_check_env(make(env_id), warn=False)


@pytest.mark.parametrize(
    ("env_id", "obs_dim", "act_dim"),
    [("TadHalfCheetahFwdBack-v0", 17, 6), ("TadHalfCheetahVel-v0", 17, 6), ("TadHumanoidDirec2D-v0", 348, 17)],
)
def test_spaces_are_v5_defaults_in_float32(env_id, obs_dim, act_dim):
    env = make(env_id)
    assert env.observation_space.shape == (obs_dim,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (act_dim,) and env.action_space.dtype == np.float32
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (obs_dim,)


# ----------------------------------------------------------------------------- rewards
def _control_dt(model) -> float:
    return float(model.opt.timestep) * FRAME_SKIP


def _half_cheetah_rollout(env_id: str, seed: int, n_steps: int = 60, options: dict | None = None, **kwargs):
    """Yield (forward velocity, action, reward, info); v is read from qpos[0] here, in the test."""
    env = make(env_id, **kwargs)
    env.reset(seed=seed, options=options)
    env.action_space.seed(seed)
    data, model = env.unwrapped.mujoco_env.data, env.unwrapped.mujoco_env.model
    assert _control_dt(model) == pytest.approx(0.05)  # Half-Cheetah: timestep 0.01 x 5
    for _ in range(n_steps):
        action = env.action_space.sample()
        x_before = float(data.qpos[0])
        _, reward, terminated, truncated, info = env.step(action)
        velocity = (float(data.qpos[0]) - x_before) / _control_dt(model)
        assert not terminated and not truncated
        yield velocity, action.astype(np.float64), reward, info


@pytest.mark.parametrize(("task_id", "direction"), [(0, 1.0), (1, -1.0)])
def test_fwd_back_reward_recomputed(task_id, direction):
    moved = 0.0
    for velocity, action, reward, info in _half_cheetah_rollout("TadHalfCheetahFwdBack-v0", 3, options={"task_id": task_id}):
        assert reward == pytest.approx(direction * velocity - 0.05 * np.sum(np.square(action)), rel=1e-9, abs=1e-9)
        assert info["task"] == {"direction": int(direction)}
        moved += abs(velocity)
    assert moved > 0.1  # the rollout actually moved the cheetah


def test_vel_reward_recomputed_on_listed_and_explicit_tasks():
    env = make("TadHalfCheetahVel-v0")
    for seed in range(3):
        _, info = env.reset(seed=seed)
        goal = info["task"]["velocity"]
        assert env.unwrapped.task_distribution.train_tasks[info["task_id"]].params["velocity"] == goal
    for velocity, action, reward, info in _half_cheetah_rollout("TadHalfCheetahVel-v0", seed=11):
        goal = info["task"]["velocity"]
        assert reward == pytest.approx(-abs(velocity - goal) - 0.05 * np.sum(np.square(action)), rel=1e-9, abs=1e-9)
    for velocity, action, reward, info in _half_cheetah_rollout("TadHalfCheetahVel-v0", seed=12, task={"velocity": 1.7}):
        assert info["task_id"] == -1 and info["task"] == {"velocity": 1.7}
        assert reward == pytest.approx(-abs(velocity - 1.7) - 0.05 * np.sum(np.square(action)), rel=1e-9, abs=1e-9)


def _com_xy(model, data) -> np.ndarray:
    mass = np.asarray(model.body_mass)[:, None]
    return (mass * np.asarray(data.xipos)).sum(axis=0)[:2] / mass.sum()


@pytest.mark.parametrize("task", [None, {"angle": 0.0}, {"angle": 2.5}])
def test_humanoid_reward_recomputed(task):
    env = make("TadHumanoidDirec2D-v0", task=task)
    _, info = env.reset(seed=5)
    angle = info["task"]["angle"]
    u = np.array([math.cos(angle), math.sin(angle)])
    np.testing.assert_allclose(info["task_vector"], u.astype(np.float32))
    env.action_space.seed(5)
    model, data = env.unwrapped.mujoco_env.model, env.unwrapped.mujoco_env.data
    dt = float(model.opt.timestep) * FRAME_SKIP
    for t in range(EPISODE_STEPS):
        action = env.action_space.sample()
        com_before = _com_xy(model, data)
        _, reward, terminated, truncated, info = env.step(action)
        np.testing.assert_allclose(data.ctrl, action)
        v_com = (_com_xy(model, data) - com_before) / dt
        contact = min(5e-7 * float(np.sum(np.square(data.cfrc_ext))), 10.0)
        healthy = 1.0 < float(data.qpos[2]) < 2.0
        expected = 1.25 * float(u @ v_com) - 0.1 * float(np.sum(np.square(action.astype(np.float64)))) - contact
        expected += 5.0 if healthy else 0.0
        assert reward == pytest.approx(expected, rel=1e-9, abs=1e-9)
        assert terminated == (not healthy)
        if terminated or truncated:
            break
    assert terminated, "a humanoid under random actions falls within 200 steps"


def test_humanoid_terminates_on_falling():
    env = make("TadHumanoidDirec2D-v0")
    env.reset(seed=0)
    data = env.unwrapped.mujoco_env.data
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for t in range(EPISODE_STEPS):
        _, reward, terminated, truncated, info = env.step(zero)
        if terminated:
            break
        assert 1.0 < data.qpos[2] < 2.0 and info["reward_healthy"] == 5.0
    assert terminated and not truncated and t < EPISODE_STEPS - 1
    assert data.qpos[2] <= 1.0 and info["reward_healthy"] == 0.0
    # A pinned env resets to a fresh, healthy state after the fall.
    env.reset()
    assert 1.0 < data.qpos[2] < 2.0


# ----------------------------------------------------------------------------- task lists
def _pearl_draw(low: float, high: float) -> np.ndarray:
    """PEARL's literal recipe through numpy's global state (restored afterwards)."""
    state = np.random.get_state()
    try:
        np.random.seed(1337)
        return np.random.uniform(low, high, size=(N_TRAIN_TASKS + N_TEST_TASKS,))
    finally:
        np.random.set_state(state)


@pytest.mark.parametrize(
    ("env_cls", "key", "high"), [(HalfCheetahVelEnv, "velocity", 3.0), (HumanoidDirec2DEnv, "angle", 2 * math.pi)]
)
def test_task_lists_as_specified(env_cls, key, high):
    dist = env_cls().task_distribution
    train = np.array([t.params[key] for t in dist.train_tasks])
    test = np.array([t.params[key] for t in dist.test_tasks])
    assert (dist.n_train, dist.n_test) == (100, 30)
    drawn = _pearl_draw(0.0, high)
    np.testing.assert_array_equal(train, drawn[:100])
    np.testing.assert_array_equal(test, drawn[-30:])
    assert np.all((train >= 0) & (train < high)) and np.all((test >= 0) & (test < high))
    assert not set(train.tolist()) & set(test.tolist())
    # A second construction gives the same lists (drawn once, from the fixed seed).
    again = env_cls().task_distribution
    assert again.train_tasks == dist.train_tasks and again.test_tasks == dist.test_tasks


def test_fwd_back_tasks_and_validation():
    dist = HalfCheetahFwdBackEnv().task_distribution
    assert [t.params for t in dist.train_tasks] == [{"direction": 1}, {"direction": -1}]
    assert dist.test_tasks == dist.train_tasks
    env = make("TadHalfCheetahFwdBack-v0", task={"direction": -1})
    _, info = env.reset(seed=0)
    assert info["task_id"] == 1 and info["task"] == {"direction": -1}
    for bad in (0.5, 0, 2):
        with pytest.raises(ValueError, match="direction"):
            make("TadHalfCheetahFwdBack-v0", task={"direction": bad})


def test_explicit_task_ranges():
    with pytest.raises(ValueError, match="velocity"):
        make("TadHalfCheetahVel-v0", task={"velocity": 3.5})
    with pytest.raises(ValueError, match="velocity"):
        make("TadHalfCheetahVel-v0", task={"velocity": -0.1})
    with pytest.raises(ValueError, match="angle"):
        make("TadHumanoidDirec2D-v0", task={"angle": 2 * math.pi})
    with pytest.raises(ValueError, match="angle"):
        make("TadHumanoidDirec2D-v0", task={"goal": 1.0})
    env = make("TadHumanoidDirec2D-v0", task={"angle": 0.0})
    assert env.unwrapped.task_distribution.param_dim == 2
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["task_vector"], np.array([1.0, 0.0], dtype=np.float32))


# ----------------------------------------------------------------------------- horizon / repeat
@pytest.mark.parametrize("env_id", ["TadHalfCheetahFwdBack-v0", "TadHalfCheetahVel-v0"])
def test_horizon_is_200_steps(env_id):
    env = make(env_id)
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for t in range(1, EPISODE_STEPS + 1):
        _, _, terminated, truncated, _ = env.step(zero)
        assert not terminated
        assert truncated == (t == EPISODE_STEPS)


def test_action_repeat_sums_rewards_and_shortens_episode():
    single = make("TadHalfCheetahVel-v0")
    double = make("TadHalfCheetahVel-v0", action_repeat=2)
    obs1, _ = single.reset(seed=4)
    obs2, _ = double.reset(seed=4)
    np.testing.assert_array_equal(obs1, obs2)
    rng = np.random.default_rng(0)
    for t in range(1, EPISODE_STEPS // 2 + 1):
        action = rng.uniform(-1, 1, size=6).astype(np.float32)
        _, r_a, _, _, _ = single.step(action)
        obs1, r_b, _, trunc1, _ = single.step(action)
        obs2, r_2, _, trunc2, _ = double.step(action)
        assert r_2 == pytest.approx(r_a + r_b, rel=1e-12, abs=1e-12)
        np.testing.assert_array_equal(obs1, obs2)
        assert trunc2 == (t == EPISODE_STEPS // 2) == trunc1


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="action_repeat"):
        HalfCheetahVelEnv(action_repeat=0)
    with pytest.raises(ValueError, match="episode_steps"):
        HalfCheetahVelEnv(episode_steps=0)
    with pytest.raises(ValueError, match="render_mode"):
        HalfCheetahVelEnv(render_mode="human")


def test_render_without_gl_fails_with_a_message():
    code = (
        "import tad_envs.mujoco as m\n"
        "env = m.HalfCheetahVelEnv(render_mode='rgb_array'); env.reset(seed=0)\n"
        "try:\n    env.render()\nexcept RuntimeError as e:\n    print('ERR', e)\nelse:\n    print('RENDERED')\n"
    )
    clean = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    clean["MUJOCO_GL"] = "glfw"  # no display: GLFW cannot create a context
    out = subprocess.run([sys.executable, "-W", "ignore", "-c", code], env=clean, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr  # a Python error, never a crash
    if "RENDERED" in out.stdout:
        pytest.skip("GLFW found a display on this machine")
    assert "MUJOCO_GL=egl" in out.stdout


@pytest.mark.pixels
def test_render_rgb_array_with_egl():
    code = (
        "import tad_envs.mujoco as m\n"
        "env = m.HalfCheetahFwdBackEnv(render_mode='rgb_array'); env.reset(seed=0)\n"
        "frame = env.render(); print(frame.shape, frame.dtype, int(frame.std() > 0))\n"
    )
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run([sys.executable, "-W", "ignore", "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[0] == "(480, 480, 3) uint8 1"


def test_half_cheetah_model_equals_gymnasiums_compiled_with_settotalmass():
    # Compiled without the deprecated settotalmass, then mj_setTotalmass: the same model as Gymnasium's.
    import numpy as np
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

    from tad_envs.mujoco import _HalfCheetahV5

    reference, ours = HalfCheetahEnv().model, _HalfCheetahV5().model
    compared = 0
    for name in dir(reference):
        value = getattr(reference, name) if not name.startswith("_") else None
        if isinstance(value, np.ndarray) and value.dtype.kind in "fiub":
            np.testing.assert_array_equal(getattr(ours, name), value, err_msg=name)
            compared += 1
    assert compared > 50
