"""Task Distribution Relevance: exact tabular theory (Theorems 1 and 2) and the learned-critic estimator."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sb3_tad.tdr import (
    TabularTaskDistribution,
    policy_evaluation,
    sparse_goal_distribution,
    value_iteration,
    walker_posture_distribution,
)

ATOL = 1e-7


def random_distribution(rng: np.random.Generator, n_states=4, n_actions=3, n_tasks=3, gamma=0.9):
    P = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))
    R = rng.uniform(-1, 1, size=(n_tasks, n_states, n_actions))
    return TabularTaskDistribution(P, R, rng.dirichlet(np.ones(n_tasks)), gamma, rng.dirichlet(np.ones(n_states)))


def random_policy(rng, n_states, n_actions):
    return rng.dirichlet(np.ones(n_actions) * 0.5, size=n_states)


# --------------------------------------------------------------------------- validation
def _valid_parts():
    P = np.full((2, 2, 2), 0.5)
    R = np.zeros((2, 2, 2))
    return dict(P=P, R=R, probs=np.array([0.5, 0.5]), gamma=0.9, init=np.array([1.0, 0.0]))


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(P=np.full((2, 2, 2), 0.6)), "P must sum to 1"),
        (dict(P=np.full((2, 2, 3), 1 / 3)), "P must have shape"),
        (dict(P=np.full((2, 2), 0.5)), "P must have 3 dimensions"),
        (dict(R=np.zeros((2, 3, 2))), "R must have shape"),
        (dict(probs=np.array([0.7, 0.7])), "probs must sum to 1"),
        (dict(probs=np.array([1.0])), "probs must have shape"),
        (dict(probs=np.array([1.5, -0.5])), "probs has negative"),
        (dict(init=np.array([0.5, 0.4])), "init must sum to 1"),
        (dict(init=np.array([1.0, 0.0, 0.0])), "init must have shape"),
        (dict(gamma=1.0), "gamma must be in"),
        (dict(R=np.full((2, 2, 2), np.nan)), "R contains NaN"),
    ],
)
def test_validation_names_the_problem(change, message):
    parts = _valid_parts() | change
    with pytest.raises(ValueError, match=message):
        TabularTaskDistribution(**parts)


def test_gamma_type_and_frozen():
    with pytest.raises(TypeError, match="gamma must be a float"):
        TabularTaskDistribution(**(_valid_parts() | dict(gamma="0.9")))
    dist = TabularTaskDistribution(**_valid_parts())
    with pytest.raises(AttributeError):
        dist.gamma = 0.5
    with pytest.raises(ValueError):  # arrays are read-only, cached Q* cannot go stale
        dist.R[0, 0, 0] = 1.0


def test_policy_validation():
    dist = random_distribution(np.random.default_rng(0))
    with pytest.raises(ValueError, match="policy must sum to 1"):
        dist.expected_return(np.full((4, 3), 0.5))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        dist.expected_return(np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match="actions must lie in"):
        dist.expected_return(np.full(4, 3))
    with pytest.raises(TypeError, match="integer actions"):
        dist.expected_return(np.zeros(4))


# ------------------------------------------------------------------- hand-computed values
def test_one_state_two_actions_by_hand():
    """One state, task k pays 1 for action k: TDR = 1/2, gap = 1/(2(1-gamma)) = the bound."""
    g = 0.8
    R = np.array([[[1.0, 0.0]], [[0.0, 1.0]]])
    dist = TabularTaskDistribution(np.ones((1, 2, 1)), R, [0.5, 0.5], g, [1.0])
    np.testing.assert_allclose(dist.q_star()[0, 0], [1 / (1 - g), g / (1 - g)], atol=ATOL)
    np.testing.assert_allclose(dist.tdr(), [0.5], atol=ATOL)
    assert dist.j_star() == pytest.approx(1 / (1 - g), abs=ATOL)
    assert dist.j_markov() == pytest.approx(0.5 / (1 - g), abs=ATOL)
    assert dist.theorem2_bound() == pytest.approx(dist.gap(), abs=ATOL)  # tight here


def test_value_iteration_matches_policy_evaluation_of_greedy_policy():
    dist = random_distribution(np.random.default_rng(1), gamma=0.95)
    q = dist.q_star()
    for m in range(dist.n_tasks):
        v_greedy = policy_evaluation(dist.P, dist.R[m], dist.gamma, q[m].argmax(axis=1))
        np.testing.assert_allclose(v_greedy, q[m].max(axis=1), atol=1e-8)
    np.testing.assert_allclose(value_iteration(dist.P, dist.R[0], 0.0), dist.R[0])


def test_visitation_is_a_distribution_and_reproduces_the_return():
    rng = np.random.default_rng(2)
    dist = random_distribution(rng)
    pi = random_policy(rng, dist.n_states, dist.n_actions)
    d = dist.discounted_visitation(pi)
    assert d.min() >= 0 and d.sum() == pytest.approx(1.0)
    r_pi = np.einsum("xa,mxa->mx", pi, dist.R)
    np.testing.assert_allclose(r_pi @ d / (1 - dist.gamma), dist.expected_return(pi), atol=1e-10)


# ------------------------------------------------------------------------ Theorem 1
def test_theorem1_mean_return_equals_mean_reward_mdp():
    rng = np.random.default_rng(3)
    for _ in range(20):
        dist = random_distribution(rng, n_states=int(rng.integers(1, 6)), n_actions=int(rng.integers(1, 4)))
        pi = random_policy(rng, dist.n_states, dist.n_actions)
        mean_mdp = dist.mean_mdp()
        assert dist.distribution_return(pi) == pytest.approx(mean_mdp.expected_return(pi)[0], abs=1e-10)
    # ... so the best Markov return is the mean MDP's optimum, attained by its greedy policy
    assert dist.distribution_return(dist.markov_optimal_policy()) == pytest.approx(dist.j_markov(), abs=ATOL)


# ------------------------------------------------------------------------ Theorem 2
@st.composite
def distributions(draw):
    n_s = draw(st.integers(1, 5))
    n_a = draw(st.integers(1, 4))
    n_m = draw(st.integers(1, 4))

    def ints(shape, lo, hi):
        size = int(np.prod(shape))
        return np.array(draw(st.lists(st.integers(lo, hi), min_size=size, max_size=size))).reshape(shape)

    # Small integer weights: deterministic transitions, zero rewards and exact ties are common.
    w = ints((n_s, n_a, n_s), 0, 3).astype(float)
    w[..., 0] += w.sum(axis=-1) == 0  # every row needs some mass
    R = ints((n_m, n_s, n_a), -2, 2) / 2.0
    probs = ints((n_m,), 1, 4).astype(float)
    init = ints((n_s,), 0, 3).astype(float)
    init[0] += init.sum() == 0
    gamma = draw(st.sampled_from([0.0, 0.5, 0.8, 0.9, 0.95]))
    seed = draw(st.integers(0, 2**16))
    dist = TabularTaskDistribution(w / w.sum(-1, keepdims=True), R, probs / probs.sum(), gamma, init / init.sum())
    return dist, np.random.default_rng(seed)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(distributions())
def test_theorem2_bound_holds_on_random_distributions(case):
    dist, rng = case
    tdr = dist.tdr()
    assert tdr.min() >= 0.0
    uniform = dist.theorem2_bound()
    # The chain J*_T - J_T(pi) >= 1/(1-g) E_{d_pi}[TDR] >= E_init[W] >= E_init[TDR] >= 0,
    # for the best Markov policy (giving the gap) and for random stochastic Markov policies.
    assert dist.gap() >= dist.theorem2_bound(dist.markov_optimal_policy()) - ATOL
    assert dist.gap() >= uniform - ATOL
    assert uniform >= dist.one_step_bound() - ATOL
    for _ in range(3):
        pi = random_policy(rng, dist.n_states, dist.n_actions)
        bound_pi = dist.theorem2_bound(pi)
        assert dist.j_star() - dist.distribution_return(pi) >= bound_pi - ATOL
        assert bound_pi >= uniform - ATOL
    # The markov optimum cannot beat the task-aware optimum; no relevance means no loss.
    assert dist.gap() >= -ATOL
    if tdr.max() <= ATOL:
        assert dist.gap() == pytest.approx(0.0, abs=1e-6)


def test_theorem2_equality_behind_the_bound():
    """Performance difference: J*_T - J_T(pi) = 1/(1-g) E_{d_pi}[E_M V*_M - E_M Q*_M(., pi)] exactly."""
    rng = np.random.default_rng(4)
    dist = random_distribution(rng, gamma=0.9)
    pi = random_policy(rng, dist.n_states, dist.n_actions)
    q = dist.q_star()
    regret_per_state = np.einsum("m,mx->x", dist.probs, q.max(2)) - np.einsum("xa,m,mxa->x", pi, dist.probs, q)
    lhs = dist.j_star() - dist.distribution_return(pi)
    assert lhs == pytest.approx(dist.discounted_visitation(pi) @ regret_per_state / (1 - dist.gamma), abs=1e-8)
    assert np.all(regret_per_state >= dist.tdr() - ATOL)


def test_theorem2_needs_the_policys_visitation_not_init():
    """One conflicting step, then an absorbing reward-free state: 1/(1-g) E_init[TDR] overstates the loss.

    The gap is 1/2, TDR(start) = 1/2; the bound with d_pi (mass (1-g) on the start) is exactly
    1/2, while reading ``E_s`` as ``E_{s ~ init}`` would claim 1/(2(1-g)) > gap.
    """
    g = 0.9
    P = np.zeros((2, 2, 2))
    P[:, :, 1] = 1.0
    R = np.zeros((2, 2, 2))
    R[0, 0, 0] = R[1, 0, 1] = 1.0
    dist = TabularTaskDistribution(P, R, [0.5, 0.5], g, [1.0, 0.0])
    np.testing.assert_allclose(dist.tdr(), [0.5, 0.0], atol=ATOL)
    assert dist.gap() == pytest.approx(0.5, abs=ATOL)
    assert dist.theorem2_bound() == pytest.approx(0.5, abs=ATOL)
    assert dist.theorem2_bound(dist.markov_optimal_policy()) == pytest.approx(0.5, abs=ATOL)
    assert dist.one_step_bound() / (1 - g) > dist.gap() + 1.0


def test_single_task_has_zero_tdr_and_gap():
    rng = np.random.default_rng(5)
    d = random_distribution(rng, n_tasks=1)
    assert d.tdr().max() == pytest.approx(0.0, abs=ATOL)
    assert d.gap() == pytest.approx(0.0, abs=1e-8)


# --------------------------------------------------------------- paper examples (App. C.5, A.7)
@pytest.mark.parametrize("gamma", [0.5, 0.9, 0.99])
@pytest.mark.parametrize("n_heights", [2, 3, 5])
def test_walker_stand_and_walk_has_zero_tdr(gamma, n_heights):
    dist = walker_posture_distribution(("stand", "walk"), gamma=gamma, n_heights=n_heights)
    np.testing.assert_allclose(dist.tdr(), 0.0, atol=1e-9)
    assert dist.gap() == pytest.approx(0.0, abs=1e-8)


@pytest.mark.parametrize("gamma", [0.5, 0.9, 0.99])
def test_walker_walk_and_prostrate_has_high_tdr(gamma):
    dist = walker_posture_distribution(("walk", "prostrate"), gamma=gamma)
    upright = dist.n_states - 1
    assert dist.tdr()[upright] >= 0.5 - ATOL
    assert dist.one_step_bound() >= 0.5 - ATOL  # starts upright
    assert dist.gap() >= 0.5 / (1 - gamma) - 1e-6
    assert dist.gap() >= dist.theorem2_bound(dist.markov_optimal_policy()) - 1e-6
    # Each task alone is solvable from the start: J*_T = 1/(1-gamma).
    assert dist.j_star() == pytest.approx(1 / (1 - gamma), rel=1e-8)


def test_walker_mix_of_three_is_as_relevant_as_its_conflicting_pair():
    pair = walker_posture_distribution(("walk", "prostrate"))
    triple = walker_posture_distribution(("stand", "walk", "prostrate"))
    assert triple.tdr().max() > 0.3 and pair.tdr().max() > 0.3
    with pytest.raises(ValueError, match="subset of"):
        walker_posture_distribution(("walk", "flip"))
    with pytest.raises(ValueError, match="n_heights"):
        walker_posture_distribution(n_heights=1)


@pytest.mark.parametrize("n_tasks, depth, n_actions", [(2, 1, 2), (3, 2, 2), (4, 3, 3), (8, 3, 2)])
def test_sparse_example_no_policy_solves_more_than_one_task(n_tasks, depth, n_actions):
    g = 0.9
    dist = sparse_goal_distribution(n_tasks, depth, n_actions, gamma=g)
    solved_value = g ** (depth - 1)  # the paying move is the depth-th step
    np.testing.assert_allclose(dist.q_star().max(axis=2) @ dist.init, solved_value, atol=ATOL)
    assert dist.j_star() == pytest.approx(solved_value, abs=ATOL)
    # Best reward-blind policy solves exactly one task (probability 1/n each).
    assert dist.j_markov() == pytest.approx(solved_value / n_tasks, abs=ATOL)
    rng = np.random.default_rng(6)
    for _ in range(10):
        pi = random_policy(rng, dist.n_states, dist.n_actions)
        tasks_solved = dist.expected_return(pi).sum() / solved_value
        assert tasks_solved <= 1.0 + ATOL
    assert dist.gap() == pytest.approx(solved_value * (1 - 1 / n_tasks), abs=ATOL)
    assert dist.gap() >= dist.theorem2_bound() - ATOL > 0
    with pytest.raises(ValueError, match="exceeds"):
        sparse_goal_distribution(n_actions**depth + 1, depth, n_actions)


# =========================================================================================
# Estimated TDR (learned critics): statistics, the sampled-max estimator, SAC end to end.
import json  # noqa: E402

import gymnasium as gym  # noqa: E402
from gymnasium import spaces  # noqa: E402

from sb3_tad.tdr.__main__ import main as tdr_main  # noqa: E402
from sb3_tad.tdr.estimate import (  # noqa: E402
    PinTaskWrapper,
    TDREstimate,
    bootstrap_mean_ci,
    estimate_tdr_from_critics,
    estimate_tdr_from_models,
    plot_tdr_histograms,
    sac_critic_q,
    tdr_from_q_values,
    train_task_critics,
)


class _ToyTasks:
    """Stands in for ``tad_envs``' ``task_distribution`` (only ``n_train`` / ``n_test`` are read)."""

    def __init__(self, n):
        self.n_train = self.n_test = n


class PointTasksEnv(gym.Env):
    """1-D point, ``x' = clip(x + 0.2 a)``; task ``k`` pays ``weights[k] * x'``.

    Follows the suite's contract: ``reset(options={"task_id": k})`` pins task ``k`` (sticky),
    ``info["task_id"]``, ``unwrapped.task_distribution.n_train``.
    """

    def __init__(self, weights=(1.0, -1.0), horizon=20, split="train"):
        self.weights = tuple(weights)
        self.horizon = horizon
        self.task_distribution = _ToyTasks(len(self.weights))
        self.observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.task_id = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options and "task_id" in options:
            self.task_id = int(options["task_id"])
        self.x, self.t = float(self.np_random.uniform(-0.5, 0.5)), 0
        return np.array([self.x], np.float32), {"task_id": self.task_id}

    def step(self, action):
        self.x = float(np.clip(self.x + 0.2 * float(np.clip(action[0], -1, 1)), -1.0, 1.0))
        self.t += 1
        reward = self.weights[self.task_id] * self.x
        return np.array([self.x], np.float32), reward, False, self.t >= self.horizon, {"task_id": self.task_id}


def test_tdr_from_q_values_by_hand_and_errors():
    q = np.array([[[1.0, 0.0]], [[0.0, 1.0]]])  # (M=2, N=1, K=2): each task prefers its own action
    np.testing.assert_allclose(tdr_from_q_values(q), [0.5])
    np.testing.assert_allclose(tdr_from_q_values(q, probs=np.array([0.75, 0.25])), [0.25])
    rng = np.random.default_rng(0)
    assert np.all(tdr_from_q_values(rng.normal(size=(3, 50, 7))) >= 0.0)
    np.testing.assert_allclose(tdr_from_q_values(np.repeat(rng.normal(size=(1, 5, 4)), 3, axis=0)), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="n_tasks, n_states, n_actions"):
        tdr_from_q_values(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="summing to 1"):
        tdr_from_q_values(q, probs=np.array([0.5, 0.6]))


def test_bootstrap_ci():
    rng = np.random.default_rng(1)
    assert bootstrap_mean_ci(np.full(10, 2.0)) == (2.0, 2.0, 2.0)
    x = rng.normal(3.0, 1.0, size=400)
    point, low, high = bootstrap_mean_ci(x)
    assert low < point < high and low < 3.0 < high and high - low < 0.4
    ratio, r_low, r_high = bootstrap_mean_ci(x, denominator=np.full(400, 2.0))
    assert ratio == pytest.approx(x.mean() / 2) and r_low == pytest.approx(low / 2, rel=0.05)
    with pytest.raises(ValueError, match="non-empty 1-D"):
        bootstrap_mean_ci(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_mean_ci(x, confidence=1.5)


def _linear_q(slope):
    return lambda obs, actions: slope * actions[..., 0]


def _quadratic_q(centre):
    return lambda obs, actions: -((actions[..., 0] - centre) ** 2)


def _const_actor(a):
    return lambda obs: np.full((obs.shape[0], 1), a)


def test_estimator_on_analytic_critics():
    states = np.zeros((30, 1), np.float32)
    # Opposite preferences with the actors' optima among the candidates: exactly 1 - 0.
    opposite = [_const_actor(1.0), _const_actor(-1.0)]
    tdr, max_q, spread = estimate_tdr_from_critics([_linear_q(1.0), _linear_q(-1.0)], states, 1, 64, actors=opposite)
    np.testing.assert_allclose(tdr, 1.0)
    np.testing.assert_allclose(max_q, 1.0)
    # Spread: best (1) minus a uniform action's mean value (~0) -> ~1, so the relative TDR is ~1.
    assert np.all(spread >= tdr - 1e-9) and spread.mean() == pytest.approx(1.0, abs=0.05)
    # Same preferred action, different scales: 0 exactly.
    tdr, _, spread = estimate_tdr_from_critics([_linear_q(1.0), _linear_q(3.0)], states, 1, 64, actors=[_const_actor(1.0)])
    assert spread.mean() == pytest.approx(2.0, abs=0.2)  # mean over tasks of (slope - 0)
    np.testing.assert_allclose(tdr, 0.0, atol=1e-12)
    # Interior optima at +-0.5: mean of max = 0, max of mean = -0.25 at a = 0 -> TDR ~ 0.25.
    optima = [_const_actor(0.5), _const_actor(-0.5)]
    tdr, _, spread = estimate_tdr_from_critics([_quadratic_q(0.5), _quadratic_q(-0.5)], states, 1, 256, actors=optima)
    # E_{a~U[-1,1]}[(a - 0.5)^2] = 1/3 + 1/4: the relative TDR is 0.25 / (7/12) = 3/7.
    assert tdr.mean() / spread.mean() == pytest.approx(3 / 7, abs=0.02)
    assert np.all(tdr >= 0.25 - 1e-6)  # float32 actions
    assert tdr.mean() == pytest.approx(0.25, abs=2e-3)
    with pytest.raises(ValueError, match="candidate actions"):
        estimate_tdr_from_critics([_linear_q(1.0)], states, 1, 0)


def test_pin_task_wrapper():
    env = PinTaskWrapper(PointTasksEnv(), 1)
    _, info = env.reset(seed=0)
    assert info["task_id"] == 1
    env.unwrapped.task_id = 0
    _, info = env.reset()  # the wrapper re-pins at every reset
    assert info["task_id"] == 1
    with pytest.raises(ValueError, match="non-negative int"):
        PinTaskWrapper(PointTasksEnv(), -1)

    class Liar(PointTasksEnv):
        def reset(self, *, seed=None, options=None):
            obs, _ = super().reset(seed=seed)
            return obs, {"task_id": 0}

    with pytest.raises(RuntimeError, match="asked for task 1"):
        PinTaskWrapper(Liar(), 1).reset()


def test_sac_estimator_separates_conflicting_from_agreeing_tasks(tmp_path):
    """Tasks pulling in opposite directions have a high TDR; tasks with one optimum have ~0."""
    weights = (1.0, -1.0, 2.0)  # right, left, right (scaled)

    def make():
        return PointTasksEnv(weights)

    models = train_task_critics(
        make, [0, 1, 2], total_timesteps=300, seed=0, gamma=0.9, learning_starts=50,
        sac_kwargs=dict(policy_kwargs=dict(net_arch=[32, 32]), batch_size=64),
    )
    results = {}
    for name, pair in {"conflict": [0, 1], "agree": [0, 2]}.items():
        ms = [models[k] for k in pair]
        results[name] = estimate_tdr_from_models(
            ms, make, pair, states_per_task=50, n_action_samples=64, stride=2, env_id=name
        )
        assert results[name].state_task.tolist() == [0] * 50 + [1] * 50 and len(results[name].task_returns) == 2
    conflict, agree = results["conflict"], results["agree"]
    assert conflict.normalised_ci_low > 0.05 > agree.normalised_ci_high
    assert conflict.relative_ci_low > 0.3 > 0.05 > agree.relative_ci_high
    assert conflict.ci_low > agree.ci_high
    # The critics learned their task's direction: pushing right is worth more for tasks 0 and 2.
    obs = np.linspace(-0.9, 0.9, 7, dtype=np.float32)[:, None]
    push = np.array([[[1.0], [-1.0]]], np.float32).repeat(7, axis=0)  # (7, 2, 1): right, left
    for k, sign in zip(range(3), np.sign(weights)):
        q = sac_critic_q(models[k])(obs, push)
        assert np.all(sign * (q[:, 0] - q[:, 1]) > 0)
    # Results serialise and plot.
    json.dumps(conflict.to_dict())
    plot_tdr_histograms([conflict, agree], str(tmp_path / "hist.png"))
    assert (tmp_path / "hist.png").stat().st_size > 1000
    plot_tdr_histograms([conflict], str(tmp_path / "raw.png"), scale="raw")
    with pytest.raises(ValueError, match="scale must be"):
        plot_tdr_histograms([conflict], str(tmp_path / "x.png"), scale="log")


def test_cli_prints_table_and_writes_json(tmp_path, capsys):
    env_id = "TdrTestPointTasks-v0"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=PointTasksEnv, kwargs=dict(weights=(1.0, -1.0)), disable_env_checker=True)
    out = tmp_path / "tdr.json"
    argv = ["--env-id", env_id, "--steps", "80", "--learning-starts", "40", "--states-per-task", "20",
            "--action-samples", "16", "--gamma", "0.9", "--json", str(out), "--plot", str(tmp_path / "p.png")]
    assert tdr_main(argv) == 0
    printed = capsys.readouterr().out
    assert env_id in printed and "norm TDR" in printed
    data = json.loads(out.read_text())
    (res,) = data["results"]
    assert res["env_id"] == env_id and res["n_tasks"] == 2 and len(res["tdr_per_state"]) == 40
    assert res["ci_low"] <= res["mean"] <= res["ci_high"]
    bare_id = "TdrTestNoDistribution-v0"
    if bare_id not in gym.registry:
        gym.register(bare_id, entry_point=_NoDistributionEnv, disable_env_checker=True)
    with pytest.raises(ValueError, match="no task_distribution"):
        tdr_main(["--env-id", bare_id, "--steps", "10"])


class _NoDistributionEnv(PointTasksEnv):
    def __init__(self, split="train"):
        super().__init__(split=split)
        del self.task_distribution


def test_tdr_estimate_summary_and_shape_checks():
    tdr = np.array([0.0, 1.0, 2.0, 3.0])
    max_q = np.array([[2.0, 2.0, 4.0, 4.0], [-2.0, -2.0, -4.0, -4.0]])  # mean |max Q| = 3
    est = TDREstimate("toy", tdr, max_q, np.array([0, 0, 1, 1]), [1.0, 2.0], action_spread=np.full(4, 3.0))
    s = est.summary()
    assert s["relative_mean"] == pytest.approx(0.5) and s["action_spread_mean"] == pytest.approx(3.0)
    assert np.isnan(TDREstimate("toy", tdr, max_q, np.zeros(4, int), [0.0, 0.0]).summary()["relative_mean"])
    assert s["mean"] == pytest.approx(1.5) and s["normaliser_mean_abs_max_q"] == pytest.approx(3.0)
    assert s["normalised_mean"] == pytest.approx(0.5) and s["normalised_ci_low"] <= 0.5 <= s["normalised_ci_high"]
    assert s["mean_max_q_per_task"] == [3.0, -3.0] and s["n_tasks"] == 2 and s["n_states"] == 4
    with pytest.raises(ValueError, match="inconsistent shapes"):
        TDREstimate("bad", tdr, max_q[:, :3], np.zeros(4, int), [0.0, 0.0])
