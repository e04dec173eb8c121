"""The dm_control-based ids of ``tad_envs``: contract, rewards recomputed from the physics,
dynamics against dm_control's own suite, splits, masses, padding, sparse rewards, errors."""

from __future__ import annotations

import math
import os

# dm_control picks its GL backend at import; EGL is the headless default we document.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from dm_control import suite
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import tad_envs
from tad_envs import dmc, dmc_base
from tad_envs.rendering import check_rendering

DMC_IDS = [
    "TadCheetahSpeed-v0",
    "TadCheetahSpeedB015-v0",
    "TadCheetahSpeedB01-v0",
    "TadCheetahSpeedSparse5-v0",
    "TadCheetahSpeedSparse10-v0",
    "TadPendulumAngle-v0",
    "TadWalkerSpeed-v0",
    "TadCartpoleBalanceMix-v0",
    "TadWalkerMix-v0",
    "TadCheetahMix-v0",
    "TadWalkerStandWalk-v0",
    "TadWalkerWalkProstrate-v0",
    "TadCheetahRunMass-v0",
    "TadWalkerWalkMass-v0",
    "TadAcrobotCartpolePendulum-v0",
    "TadWalkerCheetahHopper-v0",
]
PIXEL_IDS = ["TadCheetahSpeed-v0", "TadPendulumAngle-v0", "TadWalkerSpeed-v0"]


def make(env_id: str, **kwargs) -> dmc.DMCEnv:
    return gym.make(env_id, **kwargs).unwrapped


def rollout_actions(env: gym.Env, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    return [rng.uniform(low, high).astype(np.float32) for _ in range(n)]


# Our own tolerance formulas (dm_control's definitions), to recompute rewards independently.
def tol_linear(x: float, lo: float, hi: float, margin: float, value_at_margin: float) -> float:
    if lo <= x <= hi:
        return 1.0
    d = (lo - x if x < lo else x - hi) / margin
    return max(0.0, 1.0 - d * (1.0 - value_at_margin))


def tol_gaussian(x: float, lo: float, hi: float, margin: float, value_at_margin: float = 0.1) -> float:
    if lo <= x <= hi:
        return 1.0
    if margin == 0:
        return 0.0
    d = (lo - x if x < lo else x - hi) / margin
    return value_at_margin ** (d * d)


def walker_stand(physics) -> float:
    height = physics.named.data.xpos["torso", "z"]
    upright = physics.named.data.xmat["torso", "zz"]
    return (3 * tol_gaussian(height, 1.2, math.inf, 0.6) + (1 + upright) / 2) / 4


def torso_angmom(physics) -> float:
    # Recompute the subtree momenta so the test does not trust the env's cached values.
    mujoco.mj_subtreeVel(physics.model.ptr, physics.data.ptr)
    return float(physics.named.data.subtree_angmom["torso"][1])


def gl_available() -> bool:
    try:
        check_rendering()
    except RuntimeError:
        return False
    return True


# ------------------------------------------------------------------- registration, checkers
def test_all_dmc_ids_registered():
    for env_id in DMC_IDS:
        assert env_id in gym.registry, env_id
        assert env_id in tad_envs.ENV_IDS


@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value is")
@pytest.mark.parametrize("env_id", DMC_IDS)
def test_check_env_state(env_id):
    env = gym.make(env_id)
    assert env.observation_space.dtype == np.float32
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(make(env_id), warn=True)
    obs, info = env.reset(seed=1)
    assert set(info) >= {"task_id", "task", "split", "task_vector"}
    for action in rollout_actions(env, 5):
        obs, reward, terminated, truncated, info = env.step(action)
        assert env.observation_space.contains(obs) and np.isfinite(reward)
        assert not terminated and not truncated
    env.close()


@pytest.mark.parametrize("env_id", PIXEL_IDS)
def test_check_env_pixels(env_id):
    if not gl_available():
        pytest.skip("no working MuJoCo GL backend (set MUJOCO_GL=egl or osmesa)")
    env = make(env_id, obs_type="pixels")
    assert env.observation_space.shape == (64, 64, 3) and env.observation_space.dtype == np.uint8
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)
    obs, _ = env.reset(seed=0)
    first = obs.copy()
    frames = [obs] + [env.step(a)[0] for a in rollout_actions(env, 3)]
    assert all(f.shape == (64, 64, 3) and f.dtype == np.uint8 for f in frames)
    assert frames[0].std() > 5  # a real image, not a blank buffer
    np.testing.assert_array_equal(frames[0], first)  # later frames do not overwrite earlier ones
    assert not np.array_equal(frames[0], frames[-1])
    env.close()


def test_render_mode_rgb_array():
    if not gl_available():
        pytest.skip("no working MuJoCo GL backend (set MUJOCO_GL=egl or osmesa)")
    env = make("TadCheetahSpeed-v0", render_mode="rgb_array", render_size=(48, 80))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 80, 3) and frame.dtype == np.uint8
    assert make("TadCheetahSpeed-v0").render() is None
    env.close()


# -------------------------------------------------------- rewards recomputed from the physics
def _rollout_rewards(env, n=40, seed=0, options=None):
    """(reward, physics) pairs along a random-action rollout at action_repeat=1."""
    env.reset(seed=seed, options=options)
    out = []
    for action in rollout_actions(env, n, seed):
        _, reward, _, _, info = env.step(action)
        out.append((reward, info))
    return out


def test_cheetah_speed_reward_matches_formula():
    # A slow target so that random actions land inside, on the slope and outside the band.
    a, b = 0.1, 0.3
    env = make("TadCheetahSpeed-v0", action_repeat=1, task={"a": a, "b": b})
    env.reset(seed=0)
    values = []
    for action in rollout_actions(env, 60):
        _, reward, _, _, info = env.step(action)
        expected = tol_linear(env.physics.speed(), a - b, a + b, b / 2, 0.0)
        assert reward == pytest.approx(expected, abs=1e-9)
        assert info["task"] == {"a": a, "b": b} and info["task_id"] == -1
        values.append(reward)
    assert 0 < np.mean(values) < 1


def test_cheetah_speed_listed_tasks_use_their_band():
    env = make("TadCheetahSpeedB01-v0", action_repeat=1)
    for k, (a, b) in enumerate([(0.5, 0.1), (1.5, 0.1), (2.0, 0.1), (3.0, 0.1)]):
        env.reset(seed=k, options={"task_id": k})
        assert env.task.params == {"a": a, "b": b}
        for action in rollout_actions(env, 5, k):
            _, reward, *_ = env.step(action)
            assert reward == pytest.approx(tol_linear(env.physics.speed(), a - b, a + b, b / 2, 0.0), abs=1e-9)


def test_walker_speed_reward_matches_formula():
    a, b = 0.1, 0.3
    env = make("TadWalkerSpeed-v0", action_repeat=1, task={"a": a, "b": b})
    env.reset(seed=0)
    values = []
    for action in rollout_actions(env, 40):
        _, reward, *_ = env.step(action)
        expected = walker_stand(env.physics) * tol_linear(env.physics.horizontal_velocity(), a - b, a + b, b / 2, 0.0)
        assert reward == pytest.approx(expected, abs=1e-9)
        values.append(reward)
    assert np.ptp(values) > 0


def test_pendulum_angle_reward_matches_formula():
    a, b = -0.5, 0.5
    env = make("TadPendulumAngle-v0", action_repeat=1, task={"a": a, "b": b})
    values = []
    for seed in range(3):
        env.reset(seed=seed)
        for action in rollout_actions(env, 40, seed):
            _, reward, *_ = env.step(action)
            cos = env.physics.named.data.xmat["pole", "zz"]
            assert reward == (1.0 if a <= cos <= b else 0.0)
            values.append(reward)
    assert 0 < np.mean(values) < 1


def test_pendulum_initial_angle_uniform():
    env = make("TadPendulumAngle-v0")
    angles = []
    for seed in range(40):
        env.reset(seed=seed)
        angles.append(float(env.physics.named.data.qpos["hinge"][0]))
    assert min(angles) >= -np.pi and max(angles) < np.pi
    assert min(angles) < -1.5 and max(angles) > 1.5


@pytest.mark.parametrize(
    "member, formula",
    [
        ("run", lambda p: tol_linear(p.speed(), 10, math.inf, 10, 0.0)),
        ("run_backward", lambda p: tol_linear(-p.speed(), 10, math.inf, 10, 0.0)),
        ("flip", lambda p: tol_linear(torso_angmom(p), 5, math.inf, 5, 0.0)),
        ("flip_backward", lambda p: tol_linear(-torso_angmom(p), 5, math.inf, 5, 0.0)),
    ],
)
def test_cheetah_mix_rewards_match_formula(member, formula):
    env = make("TadCheetahMix-v0", action_repeat=1, task={"member": member})
    env.reset(seed=0)
    values = []
    for action in rollout_actions(env, 40):
        _, reward, _, _, info = env.step(action)
        assert reward == pytest.approx(formula(env.physics), abs=1e-9)
        values.append(reward)
    assert info["task"] == {"member": member}
    assert max(values) > 0


@pytest.mark.parametrize(
    "member, formula",
    [
        ("prostrate", lambda p: (3 * tol_gaussian(p.named.data.xpos["torso", "z"], 0, 0.2, 0.1) + (1 + p.named.data.xmat["torso", "zz"]) / 2) / 4),
        ("flip", lambda p: walker_stand(p) * (5 * tol_linear(torso_angmom(p), 5, math.inf, 5, 0.0) + 1) / 6),
        ("stand", lambda p: walker_stand(p)),
        ("walk", lambda p: walker_stand(p) * (5 * tol_linear(p.horizontal_velocity(), 1, math.inf, 0.5, 0.5) + 1) / 6),
    ],
)
def test_walker_mix_rewards_match_formula(member, formula):
    env = make("TadWalkerMix-v0", action_repeat=1, task={"member": member})
    env.reset(seed=0)
    values = []
    for action in rollout_actions(env, 40):
        _, reward, *_ = env.step(action)
        assert reward == pytest.approx(formula(env.physics), abs=1e-9)
        values.append(reward)
    assert np.ptp(values) > 0


def test_action_repeat_sums_rewards():
    one = make("TadCheetahSpeed-v0", action_repeat=1, task={"a": 0.1, "b": 0.3})
    two = make("TadCheetahSpeed-v0", action_repeat=2, task={"a": 0.1, "b": 0.3})
    obs1, _ = one.reset(seed=5)
    obs2, _ = two.reset(seed=5)
    np.testing.assert_array_equal(obs1, obs2)
    for action in rollout_actions(one, 20):
        r_a = one.step(action)[1]
        obs1, r_b, *_ = one.step(action)
        obs2, r2, *_ = two.step(action)
        np.testing.assert_array_equal(obs1, obs2)
        assert r2 == pytest.approx(r_a + r_b, abs=1e-12)


def test_episode_is_1000_control_steps():
    for repeat, agent_steps in [(2, 500), (4, 250)]:
        env = make("TadCheetahSpeed-v0", action_repeat=repeat)
        env.reset(seed=0)
        action = np.zeros(env.action_space.shape, np.float32)
        for t in range(agent_steps):
            _, _, terminated, truncated, _ = env.step(action)
            assert not terminated
            assert truncated == (t == agent_steps - 1)


# ----------------------------------------------------- dynamics and obs against dm_control
@pytest.mark.parametrize(
    "env_id, member, domain, task_name",
    [
        ("TadCheetahMix-v0", "run", "cheetah", "run"),
        ("TadWalkerMix-v0", "walk", "walker", "walk"),
        ("TadWalkerCheetahHopper-v0", "hopper_hop", "hopper", "hop"),
        ("TadAcrobotCartpolePendulum-v0", "cartpole_swingup", "cartpole", "swingup"),
        ("TadAcrobotCartpolePendulum-v0", "acrobot_swingup", "acrobot", "swingup"),
        ("TadAcrobotCartpolePendulum-v0", "pendulum_swingup", "pendulum", "swingup"),
        ("TadCartpoleBalanceMix-v0", "balance_sparse", "cartpole", "balance_sparse"),
    ],
)
def test_matches_dm_control_suite(env_id, member, domain, task_name):
    """Same state, same actions: our obs and reward equal dm_control's suite.load(domain, task)."""
    env = make(env_id, action_repeat=1, task={"member": member})
    obs, _ = env.reset(seed=3)
    ref = suite.load(domain, task_name, task_kwargs={"random": 0})
    ref.reset()
    with ref.physics.reset_context():
        ref.physics.set_state(env.physics.get_state())
    ref.physics.data.qacc_warmstart[:] = env.physics.data.qacc_warmstart
    assert ref.control_timestep() == pytest.approx(env.physics.timestep() * env._domain.n_sub_steps)

    def flat(time_step):
        return np.concatenate([np.asarray(v, np.float64).ravel() for v in time_step.observation.values()])

    n_ref = flat(ref.step(np.zeros(ref.action_spec().shape))).size  # warm-up step on both sides
    zero = np.zeros(env.action_space.shape, np.float32)
    env.step(zero)
    for action in rollout_actions(env, 30):
        obs, reward, *_ = env.step(action)
        ts = ref.step(action[: ref.action_spec().shape[0]])
        np.testing.assert_allclose(obs[:n_ref], flat(ts), rtol=1e-5, atol=1e-5)
        assert np.all(obs[n_ref:] == 0)
        assert reward == pytest.approx(ts.reward, abs=1e-6)


@pytest.mark.parametrize("domain", ["cheetah", "walker", "pendulum"])
def test_fast_observation_equals_dm_control_observation(domain):
    d = dmc_base._Domain(domain)
    task = dmc_base._DOMAIN_TASKS[domain](np.random.RandomState(1))
    with d.physics.reset_context():
        task.initialize_episode(d.physics)
    rng = np.random.default_rng(0)
    for _ in range(10):
        d.data.ctrl[:] = rng.uniform(-1, 1, d.nu)
        d.physics.step(d.n_sub_steps)
        np.testing.assert_array_equal(d.observe(), dmc_base._flatten(task.get_observation(d.physics)))


# ------------------------------------------------------------------- splits and task lists
def _params(env, split):
    return [t.params for t in env.task_distribution.tasks(split)]


def test_task_lists_match_spec():
    speed = [(0.5, 0.2), (1.5, 0.2), (2.0, 0.2), (3.0, 0.2)], [(1.0, 0.2), (2.5, 0.2)]
    for env_id in ["TadCheetahSpeed-v0", "TadWalkerSpeed-v0"]:
        env = make(env_id)
        assert _params(env, "train") == [{"a": a, "b": b} for a, b in speed[0]]
        assert _params(env, "test") == [{"a": a, "b": b} for a, b in speed[1]]
    for env_id, b in [("TadCheetahSpeedB015-v0", 0.15), ("TadCheetahSpeedB01-v0", 0.1)]:
        assert {p["b"] for p in _params(make(env_id), "train") + _params(make(env_id), "test")} == {b}
    env = make("TadPendulumAngle-v0")
    assert _params(env, "train") == [{"a": a, "b": b} for a, b in [(-0.95, -0.9), (-0.85, -0.8), (-0.8, -0.75), (-0.7, -0.65)]]
    assert _params(env, "test") == [{"a": a, "b": b} for a, b in [(-0.9, -0.85), (-0.75, -0.7)]]
    for env_id in ["TadCheetahRunMass-v0", "TadWalkerWalkMass-v0"]:
        env = make(env_id)
        assert _params(env, "train") == [{"m": m} for m in (0.6, 1.0, 1.2, 1.6)]
        assert _params(env, "test") == [{"m": m} for m in (0.8, 1.4)]
    mixes = {
        "TadCartpoleBalanceMix-v0": ["balance", "balance_sparse"],
        "TadWalkerMix-v0": ["stand", "walk", "prostrate", "flip"],
        "TadCheetahMix-v0": ["run", "run_backward", "flip", "flip_backward"],
        "TadWalkerStandWalk-v0": ["stand", "walk"],
        "TadWalkerWalkProstrate-v0": ["walk", "prostrate"],
        "TadAcrobotCartpolePendulum-v0": [
            "cartpole_balance", "cartpole_balance_sparse", "cartpole_swingup", "cartpole_swingup_sparse",
            "acrobot_swingup", "acrobot_swingup_sparse", "pendulum_swingup",
        ],
        "TadWalkerCheetahHopper-v0": ["walker_prostrate", "walker_stand", "walker_walk", "cheetah_run", "hopper_stand", "hopper_hop"],
    }
    for env_id, members in mixes.items():
        env = make(env_id)
        assert _params(env, "train") == _params(env, "test") == [{"member": m} for m in members]
        np.testing.assert_array_equal(env.task_distribution.vector({"member": members[-1]}), np.eye(len(members))[-1])


def test_reset_samples_every_task_of_its_split():
    env = make("TadCheetahSpeed-v0", split="test")
    env.reset(seed=0)
    seen = {env.reset()[1]["task"]["a"] for _ in range(30)}
    assert seen == {1.0, 2.5}
    info = env.reset()[1]
    assert info["split"] == "test" and env.task_distribution.tasks("test")[info["task_id"]].params == info["task"]


def test_same_seed_same_tasks_and_observations():
    def run(seed):
        env = make("TadWalkerMix-v0")
        obs, info = env.reset(seed=seed)
        ids, observations = [info["task_id"]], [obs]
        for _ in range(6):
            obs, info = env.reset()
            ids.append(info["task_id"])
            observations.append(env.step(np.full(6, 0.3, np.float32))[0])
        return ids, np.stack(observations)

    ids_a, obs_a = run(7)
    ids_b, obs_b = run(7)
    ids_c, obs_c = run(8)
    assert ids_a == ids_b
    np.testing.assert_array_equal(obs_a, obs_b)
    assert ids_a != ids_c or not np.array_equal(obs_a, obs_c)


def test_pinned_task_stays_pinned():
    env = make("TadCheetahMix-v0")
    _, info = env.reset(seed=0, options={"task_id": 2})
    assert info["task"] == {"member": "flip"}
    assert all(env.reset()[1]["task_id"] == 2 for _ in range(5))
    pinned = make("TadCheetahSpeed-v0", task={"a": 1.7, "b": 0.2})
    infos = [pinned.reset(seed=s)[1] for s in range(4)]
    assert all(i["task"] == {"a": 1.7, "b": 0.2} and i["task_id"] == -1 for i in infos)
    listed = make("TadCheetahSpeed-v0", split="test", task={"a": 2.5, "b": 0.2})
    assert listed.reset(seed=0)[1]["task_id"] == 1


# ------------------------------------------------------------------------------- masses
@pytest.mark.parametrize("env_id", ["TadCheetahRunMass-v0", "TadWalkerWalkMass-v0"])
def test_mass_variants_change_masses_and_dynamics(env_id):
    env = make(env_id, action_repeat=1)
    nominal = env._domain.nominal_mass.copy()
    finals = {}
    for k, m in enumerate((0.6, 1.0, 1.2, 1.6)):
        env.reset(seed=0, options={"task_id": k})
        model = env.physics.model
        np.testing.assert_allclose(model.body_mass, nominal * m)  # from the nominal values, not compounded
        assert model.body_subtreemass[0] == pytest.approx(nominal.sum() * m)  # mj_setConst ran
        for action in rollout_actions(env, 30):
            obs = env.step(action)[0]
        finals[m] = obs
    env.reset(seed=0, options={"task_id": 1})
    np.testing.assert_allclose(env.physics.model.body_mass, nominal)
    assert not np.allclose(finals[0.6], finals[1.6], atol=1e-3)
    test_env = make(env_id, split="test", task={"m": 1.9})
    test_env.reset(seed=0)
    np.testing.assert_allclose(test_env.physics.model.body_mass, nominal * 1.9)
    np.testing.assert_allclose(test_env.physics.model.body_inertia, test_env._domain.nominal_inertia)
    dense = make(env_id, task={"m": 1.9}, scale_inertia=True)
    dense.reset(seed=0)
    np.testing.assert_allclose(dense.physics.model.body_inertia, dense._domain.nominal_inertia * 1.9)



def subtree_com_velocity(physics, body: str) -> np.ndarray:
    """Mass-weighted mean of the COM velocities of ``body`` and its descendants, from the current masses."""
    model, data = physics.model.ptr, physics.data.ptr
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)

    def in_subtree(b: int) -> bool:
        while b != root and b > 0:
            b = int(model.body_parentid[b])
        return b == root

    jac, momentum, mass = np.zeros((3, model.nv)), np.zeros(3), 0.0
    for b in filter(in_subtree, range(model.nbody)):
        mujoco.mj_jacBodyCom(model, data, jac, None, b)
        momentum += model.body_mass[b] * (jac @ data.qvel)
        mass += model.body_mass[b]
    return momentum / mass


@pytest.mark.parametrize("env_id, suite_task", [("TadCheetahRunMass-v0", ("cheetah", "run")), ("TadWalkerWalkMass-v0", ("walker", "walk"))])
def test_mass_variant_speed_is_the_true_com_velocity(env_id, suite_task):
    # Ours: the speed the reward reads is the torso subtree's centre-of-mass x velocity at any mass.
    env = make(env_id, action_repeat=1)
    for m in (0.6, 1.6):
        env.reset(seed=0, options={"task_id": (0.6, 1.0, 1.2, 1.6).index(m)})
        readings, true_vx = [], []
        for action in rollout_actions(env, 30):
            env.step(action)
            readings.append(env._domain.speed())
            true_vx.append(subtree_com_velocity(env.physics, "torso")[0])
        assert np.max(np.abs(true_vx)) > 1e-2
        np.testing.assert_allclose(readings, true_vx, rtol=1e-9, atol=1e-12)
    # The authors' env.py scales body_mass without mj_setConst: body_subtreemass stays nominal, so the
    # same sensor reads m x the true velocity (the difference the DMCMassEnv docstring states).
    theirs = suite.load(*suite_task, task_kwargs={"random": 0})
    theirs.physics.model.body_mass = 1.6 * theirs.physics.model.body_mass
    theirs.reset()
    for action in rollout_actions(env, 30):
        theirs.step(action[: theirs.action_spec().shape[0]])
    reading = float(theirs.physics.named.data.sensordata["torso_subtreelinvel"][0])
    assert reading == pytest.approx(1.6 * subtree_com_velocity(theirs.physics, "torso")[0], rel=1e-9)


# ---------------------------------------------------------------- cross-embodiment padding
def test_cross_embodiment_padding():
    env = make("TadWalkerCheetahHopper-v0", action_repeat=1)
    assert env.observation_space.shape == (24,) and env.action_space.shape == (6,)
    sizes = {"walker_walk": 24, "cheetah_run": 17, "hopper_hop": 15}
    for member, size in sizes.items():
        obs, _ = env.reset(seed=0, options={"task_id": env.task_distribution.index_of("train", {"member": member})})
        assert env.domain == member.split("_")[0]
        assert np.all(obs[size:] == 0) and np.any(obs[:size] != 0)
    # hopper (nu=4) ignores the two padded action dimensions
    hop = env.task_distribution.index_of("train", {"member": "hopper_hop"})
    trajectories = []
    for pad in (0.0, 1.0):
        env.reset(seed=1, options={"task_id": hop})
        for action in rollout_actions(env, 10):
            action[4:] = pad
            obs, reward, *_ = env.step(action)
        trajectories.append((obs, reward))
    np.testing.assert_array_equal(trajectories[0][0], trajectories[1][0])
    small = make("TadAcrobotCartpolePendulum-v0")
    assert small.observation_space.shape == (6,) and small.action_space.shape == (1,)
    obs, _ = small.reset(seed=0, options={"task_id": 6})  # pendulum: 3 dims
    assert np.all(obs[3:] == 0)


# -------------------------------------------------------------------------- sparse rewards
def control_step_dense_rewards(task, actions, repeat, seed):
    """Dense reward of every control step: a dense env at action_repeat=1 runs each action `repeat` times."""
    env = make("TadCheetahSpeed-v0", task=task, action_repeat=1)
    env.reset(seed=seed)
    return np.array([env.step(action)[1] for action in actions for _ in range(repeat)])


def sparse_by_hand(dense: np.ndarray, n: int, mode: str, repeat: int) -> np.ndarray:
    """The agent-step rewards: control step k pays at (k + 1) % n == 0; agent steps sum their control steps."""
    paid = np.zeros_like(dense)
    for k in range(len(dense)):
        if (k + 1) % n == 0:
            paid[k] = dense[k - n + 1 : k + 1].sum() if mode == "sum" else dense[k]
    return paid.reshape(-1, repeat).sum(axis=1)


@pytest.mark.parametrize(
    "n, mode, repeat", [(5, "sum", 2), (5, "same", 2), (10, "sum", 2), (10, "same", 2), (4, "sum", 3), (3, "sum", 1)]
)
def test_sparse_reward_counts_control_steps(n, mode, repeat):
    task, seed = {"a": 0.1, "b": 0.3}, 2
    sparse = make("TadCheetahSpeed-v0", task=task, reward_every=n, sparse_mode=mode, action_repeat=repeat)
    sparse.reset(seed=seed)
    actions = rollout_actions(sparse, math.ceil(3 * n / repeat) + 2)
    dense = control_step_dense_rewards(task, actions, repeat, seed)
    rewards, infos = [], []
    for action in actions:
        _, r, _, _, info = sparse.step(action)
        rewards.append(r)
        infos.append(info["dense_reward"])
    expected = sparse_by_hand(dense, n, mode, repeat)
    np.testing.assert_allclose(rewards, expected, atol=1e-12)
    np.testing.assert_allclose(infos, dense.reshape(-1, repeat).sum(axis=1), atol=1e-12)
    assert np.any(expected > 0)


def test_sparse_payment_steps_at_repeat_2():
    # Sparse10 pays every 10 control steps = every 5 agent steps; n=5 is not a multiple of the
    # repeat, so its payments fall alternately in the first and second control step of an agent step.
    task = {"a": 0.1, "b": 0.3}
    for n, first_paying in [(10, [4, 9, 14, 19]), (5, [2, 4, 7, 9, 12, 14])]:
        env = make("TadCheetahSpeed-v0", task=task, reward_every=n, sparse_mode="same")
        env.reset(seed=2)
        actions = rollout_actions(env, first_paying[-1] + 1)
        dense = control_step_dense_rewards(task, actions, 2, 2)
        rewards = np.array([env.step(action)[1] for action in actions])
        paying = [j for j in range(len(actions)) if any((k + 1) % n == 0 for k in (2 * j, 2 * j + 1))]
        assert paying == first_paying
        assert np.all(rewards[[j for j in range(len(actions)) if j not in paying]] == 0)
        if n == 5:  # "same" pays the paying control step's dense reward: the first of step 2's, the second of step 4's
            assert rewards[2] == pytest.approx(dense[4], abs=1e-12) and rewards[4] == pytest.approx(dense[9], abs=1e-12)


def test_sparse_count_restarts_at_reset():
    task = {"a": 0.1, "b": 0.3}
    env = make("TadCheetahSpeed-v0", task=task, reward_every=10)
    env.reset(seed=2)
    for action in rollout_actions(env, 3):  # 6 control steps: the running sum holds rewards
        env.step(action)
    env.reset(seed=2)
    actions = rollout_actions(env, 5)
    rewards = [env.step(action)[1] for action in actions]
    expected = sparse_by_hand(control_step_dense_rewards(task, actions, 2, 2), 10, "sum", 2)
    np.testing.assert_allclose(rewards, expected, atol=1e-12)
    assert rewards[4] > 0


def test_sparse_registered_ids():
    for env_id, n in [("TadCheetahSpeedSparse5-v0", 5), ("TadCheetahSpeedSparse10-v0", 10)]:
        env = make(env_id)
        assert env.reward_every == n and env.sparse_mode == "sum" and env.action_repeat == 2


# ----------------------------------------------------------------------------- bad input
def test_bad_input_names_the_problem():
    with pytest.raises(ValueError, match="split"):
        make("TadCheetahSpeed-v0", split="validation")
    env = make("TadCheetahSpeed-v0")
    with pytest.raises(ValueError, match="out of range"):
        env.reset(options={"task_id": 4})
    with pytest.raises(ValueError, match="outside"):
        make("TadCheetahSpeed-v0", task={"a": 5.0, "b": 0.2})
    with pytest.raises(ValueError, match="keys"):
        make("TadCheetahSpeed-v0", task={"speed": 1.0})
    with pytest.raises(ValueError, match="outside"):
        make("TadCheetahRunMass-v0", task={"m": 3.0})
    with pytest.raises(ValueError, match="a < b"):
        make("TadPendulumAngle-v0", task={"a": 0.5, "b": 0.2})
    with pytest.raises(ValueError, match="unknown task"):
        make("TadWalkerMix-v0", task={"member": "dance"})
    with pytest.raises(ValueError, match="obs_type"):
        make("TadCheetahSpeed-v0", obs_type="rgb")
    with pytest.raises(ValueError, match="sparse_mode"):
        make("TadCheetahSpeed-v0", sparse_mode="mean")
    with pytest.raises(ValueError, match="reward_every"):
        make("TadCheetahSpeed-v0", reward_every=0)
    with pytest.raises(ValueError, match="width"):
        make("TadCheetahSpeed-v0", width=0.0)
    with pytest.raises(ValueError, match="unknown member"):
        dmc.DMCMixEnv(members=("walker_walk", "walker_moonwalk"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5, np.float32))


# ----------------------------------------------------------------------------- vec envs
def test_sb3_vec_envs():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    kwargs = {"split": "test", "episode_steps": 6}
    # Worker processes have not imported tad_envs: "module:id" makes gymnasium import it there.
    for env_id, vec_cls in (("TadCheetahMix-v0", DummyVecEnv), ("tad_envs:TadCheetahMix-v0", SubprocVecEnv)):
        venv = make_vec_env(env_id, n_envs=2, seed=0, vec_env_cls=vec_cls, env_kwargs=kwargs)
        obs = venv.reset()
        assert obs.shape == (2, 17)
        for t in range(3):  # 6 control steps = 3 agent steps at repeat 2
            obs, rewards, dones, infos = venv.step(np.zeros((2, 6), np.float32))
            assert dones.all() == (t == 2)
        assert obs.shape == (2, 17) and rewards.shape == (2,)
        assert all(info["split"] == "test" and info["TimeLimit.truncated"] for info in infos)
        obs, *_ = venv.step(np.zeros((2, 6), np.float32))  # auto-reset happened
        assert obs.shape == (2, 17)
        venv.close()


def _model_arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(model):
        value = getattr(model, name) if not name.startswith("_") else None
        if isinstance(value, np.ndarray) and value.dtype.kind in "fiub":
            out[name] = value
    return out


@pytest.mark.parametrize("domain", ["cheetah", "walker", "hopper"])
def test_models_equal_dm_controls_compiled_with_settotalmass(domain):
    # Our domains compile the suite XML without the deprecated compile-time settotalmass and set the total
    # mass afterwards (mj_setTotalmass + mj_setConst): the compiled model must be the same, field for field.
    module = dmc_base._SUITE_MODULES[domain]
    reference = _model_arrays(module.Physics.from_xml_string(*module.get_model_and_assets()).model.ptr)
    ours = _model_arrays(dmc_base._Domain(domain).model)
    assert reference.keys() == ours.keys()
    for name, value in reference.items():
        np.testing.assert_array_equal(ours[name], value, err_msg=name)
