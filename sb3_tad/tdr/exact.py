"""Task Distribution Relevance (TDR), exact for finite (tabular) task distributions.

The TAD paper (Ying et al., "Task aware dreamer for task generalization in RL") studies a
distribution ``T`` of MDPs ``M`` that share states, actions, transitions ``P`` and initial
distribution ``init`` and differ only in their reward ``R_M``. It defines (Definition 1)

    TDR(T, s) = E_M[ max_a Q*_M(s, a) ] - max_a E_M[ Q*_M(s, a) ]   (>= 0, Jensen)

and proves that policies that cannot tell the tasks apart lose return in proportion to it:

* Theorem 1. A policy ``pi`` of ``Pi_2`` (it sees states and actions, never rewards; ``Pi_1``,
  the Markovian policies, are a subset) induces the same trajectory distribution in every task,
  hence ``E_M[J_M(pi)] = J_{M_bar}(pi)`` where ``M_bar`` has the mean reward ``E_M[R_M]``.
  So the best return any ``Pi_1``/``Pi_2`` policy gets on ``T`` is the optimum of ``M_bar``:
  ``J^1_T = max_pi J_{M_bar}(pi)`` (:meth:`TabularTaskDistribution.j_markov`).
* Theorem 2. ``J*_T - J_T(pi) >= 1/(1-gamma) * E_s[TDR(T, s)]`` for every such ``pi``, where
  ``J*_T = E_M[max_pi J_M(pi)]`` is what a task-aware agent can get
  (:meth:`TabularTaskDistribution.j_star`).

Which state distribution makes Theorem 2 true (and provable)
---------------------------------------------------------------
Returns are unnormalised, ``J_M(pi) = E[sum_t gamma^t R_M(s_t, a_t)]``, ``s_0 ~ init``. The
performance-difference identity, valid for history-dependent ``pi`` too, gives per task

    J*_M - J_M(pi) = E_pi[ sum_t gamma^t (V*_M(s_t) - Q*_M(s_t, a_t)) ].

For ``pi`` in ``Pi_2`` the law of ``(s_t, a_t)`` does not depend on ``M`` and ``a_t`` is chosen
from the history alone, so averaging over ``M`` and using
``E_M[Q*_M(s, a_t)] <= max_a E_M[Q*_M(s, a)]`` gives

    J*_T - J_T(pi) >= sum_t gamma^t E_pi[TDR(s_t)] = 1/(1-gamma) * E_{s ~ d_pi}[TDR(s)],

with ``d_pi(s) = (1-gamma) sum_t gamma^t Pr_pi(s_t = s)`` the normalised discounted state
visitation of ``pi`` itself (:meth:`~TabularTaskDistribution.theorem2_bound` with ``policy``).
This is the precise form used here. Two weaker corollaries hold for *every* ``Pi_2`` policy at
once (``policy=None``, the default): the minimum of the right-hand side over all policies,
``E_{s0~init}[W(s0)]`` with ``W`` the least discounted sum of TDR any policy can collect
(a minimising Bellman equation; history-dependent policies cannot beat Markovian ones on it),
and, dropping all terms but ``t = 0``, the one-step bound ``E_{s0 ~ init}[TDR(s0)]``. Since
``J^1_T`` is attained by a Markov policy, ``J*_T - J^1_T >= theorem2_bound()``.

The estimated (learned-critic) TDR for continuous ``tad_envs`` distributions is in
:mod:`sb3_tad.tdr.estimate`; ``python -m sb3_tad.tdr --help`` runs it on suite ids.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Optional

import numpy as np

__all__ = [
    "TabularTaskDistribution",
    "value_iteration",
    "policy_evaluation",
    "walker_posture_distribution",
    "sparse_goal_distribution",
]

_PROB_ATOL = 1e-8


def _as_float_array(name: str, value: object, ndim: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be array-like of numbers, got {type(value).__name__}") from exc
    if arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _check_distribution(name: str, arr: np.ndarray, axis: int = -1) -> None:
    if np.any(arr < 0):
        raise ValueError(f"{name} has negative probabilities (min {arr.min():.3g})")
    sums = arr.sum(axis=axis)
    bad = np.abs(sums - 1.0) > _PROB_ATOL
    if np.any(bad):
        worst = sums.flat[int(np.argmax(np.abs(sums - 1.0)))]
        raise ValueError(f"{name} must sum to 1 along its last axis; found a sum of {worst:.6g}")


def _check_gamma(gamma: float) -> float:
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.floating, np.integer)):
        raise TypeError(f"gamma must be a float, got {type(gamma).__name__}")
    gamma = float(gamma)
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1) for discounted returns, got {gamma}")
    return gamma


def value_iteration(
    P: np.ndarray,
    R: np.ndarray,
    gamma: float,
    tol: float = 1e-10,
    max_iter: Optional[int] = None,
) -> np.ndarray:
    """Optimal action values of one or several MDPs that share the transitions ``P``.

    Iterates ``Q <- R + gamma * P max_a Q`` for all reward functions at once and stops when the
    sup-norm change of ``V`` is at most ``tol * (1 - gamma) / gamma``, which guarantees
    ``|Q - Q*| <= tol`` (the Bellman operator is a ``gamma``-contraction).

    :param P: transitions, shape ``(S, A, S)``, rows summing to 1
    :param R: rewards, shape ``(M, S, A)`` (or ``(S, A)`` for a single MDP)
    :param gamma: discount in ``[0, 1)``
    :param tol: sup-norm accuracy of the returned ``Q*``
    :param max_iter: iteration cap; the default is enough for ``tol`` from ``Q = 0``
    :return: ``Q*`` with the shape of ``R``
    """
    gamma = _check_gamma(gamma)
    if tol <= 0:
        raise ValueError(f"tol must be positive, got {tol}")
    P = np.asarray(P, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    single = R.ndim == 2
    R3 = R[None] if single else R
    if P.ndim != 3 or R3.ndim != 3 or R3.shape[1:] != P.shape[:2]:
        raise ValueError(f"shapes do not match: P {P.shape} needs R (M, {P.shape[0]}, {P.shape[1]}), got {R.shape}")
    if gamma == 0.0:
        return R.copy()
    r_max = float(np.abs(R3).max(initial=0.0))
    threshold = tol * (1.0 - gamma) / gamma
    if max_iter is None:
        # |V_k - V*| <= gamma^k r_max / (1 - gamma): enough iterations to reach the threshold.
        span = max(r_max / (1.0 - gamma), threshold)
        max_iter = int(math.ceil(math.log(threshold / span) / math.log(gamma))) + 10
    q = R3.copy()
    v = q.max(axis=2)
    for _ in range(max_iter):
        # (M, S, A) = (M, S, A) + gamma * (S, A, S') @ (M, S')
        q = R3 + gamma * np.einsum("xay,my->mxa", P, v)
        v_new = q.max(axis=2)
        delta = float(np.abs(v_new - v).max(initial=0.0))
        v = v_new
        if delta <= threshold:
            break
    else:
        raise RuntimeError(f"value iteration did not reach tol={tol} in {max_iter} iterations")
    return q[0] if single else q


def _policy_matrix(policy: np.ndarray, n_states: int, n_actions: int) -> np.ndarray:
    """Accept ``(S,)`` integer actions or ``(S, A)`` action probabilities; return ``(S, A)``."""
    arr = np.asarray(policy)
    if arr.ndim == 1:
        if arr.shape != (n_states,):
            raise ValueError(f"a deterministic policy needs shape ({n_states},), got {arr.shape}")
        if not np.issubdtype(arr.dtype, np.integer):
            raise TypeError(f"a deterministic policy must hold integer actions, got dtype {arr.dtype}")
        if np.any(arr < 0) or np.any(arr >= n_actions):
            raise ValueError(f"policy actions must lie in [0, {n_actions}), got {arr.min()}..{arr.max()}")
        out = np.zeros((n_states, n_actions))
        out[np.arange(n_states), arr] = 1.0
        return out
    if arr.shape != (n_states, n_actions):
        raise ValueError(f"a stochastic policy needs shape ({n_states}, {n_actions}), got {arr.shape}")
    out = arr.astype(np.float64)
    _check_distribution("policy", out)
    return out


def policy_evaluation(P: np.ndarray, R: np.ndarray, gamma: float, policy: np.ndarray) -> np.ndarray:
    """Exact state values ``V^pi`` of a Markov policy (a linear solve, no iteration).

    :param P: transitions ``(S, A, S)``
    :param R: rewards ``(M, S, A)`` or ``(S, A)``
    :param gamma: discount in ``[0, 1)``
    :param policy: ``(S, A)`` action probabilities or ``(S,)`` integer actions
    :return: ``V^pi`` of shape ``(M, S)`` (or ``(S,)`` for 2-D ``R``)
    """
    gamma = _check_gamma(gamma)
    P = np.asarray(P, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    n_states, n_actions = P.shape[:2]
    pi = _policy_matrix(policy, n_states, n_actions)
    p_pi = np.einsum("xa,xay->xy", pi, P)
    r_pi = np.einsum("xa,...xa->...x", pi, R)
    lhs = np.eye(n_states) - gamma * p_pi
    return np.linalg.solve(lhs, r_pi.T).T


@dataclass(frozen=True, eq=False)
class TabularTaskDistribution:
    """A finite distribution of tabular MDPs that share dynamics and differ in reward.

    :param P: transitions ``P[s, a, s']``, shape ``(S, A, S)``, rows summing to 1
    :param R: rewards ``R[m, s, a]`` of each task, shape ``(M, S, A)``
    :param probs: task probabilities, shape ``(M,)``, summing to 1
    :param gamma: discount in ``[0, 1)``
    :param init: initial state distribution, shape ``(S,)``, summing to 1
    :param tol: accuracy of the value iteration behind every optimal quantity
    """

    P: np.ndarray
    R: np.ndarray
    probs: np.ndarray
    gamma: float
    init: np.ndarray
    tol: float = 1e-10

    def __post_init__(self) -> None:
        P = _as_float_array("P", self.P, 3)
        R = _as_float_array("R", self.R, 3)
        probs = _as_float_array("probs", self.probs, 1)
        init = _as_float_array("init", self.init, 1)
        n_states, n_actions, n_next = P.shape
        if n_states == 0 or n_actions == 0:
            raise ValueError(f"P needs at least one state and one action, got shape {P.shape}")
        if n_next != n_states:
            raise ValueError(f"P must have shape (S, A, S); got {P.shape} (last axis {n_next} != S={n_states})")
        if R.shape[1:] != (n_states, n_actions):
            raise ValueError(f"R must have shape (M, {n_states}, {n_actions}) to match P, got {R.shape}")
        if R.shape[0] == 0:
            raise ValueError("R needs at least one task")
        if probs.shape != (R.shape[0],):
            raise ValueError(f"probs must have shape ({R.shape[0]},), one per task in R, got {probs.shape}")
        if init.shape != (n_states,):
            raise ValueError(f"init must have shape ({n_states},), got {init.shape}")
        _check_distribution("P", P)
        _check_distribution("probs", probs)
        _check_distribution("init", init)
        gamma = _check_gamma(self.gamma)
        if not self.tol > 0:
            raise ValueError(f"tol must be positive, got {self.tol}")
        for name, arr in (("P", P), ("R", R), ("probs", probs), ("init", init)):
            arr.setflags(write=False)  # frozen all the way down: cached values stay valid
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "gamma", gamma)

    # ----------------------------------------------------------------------------- shapes
    @property
    def n_states(self) -> int:
        return self.P.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P.shape[1]

    @property
    def n_tasks(self) -> int:
        return self.R.shape[0]

    @property
    def mean_reward(self) -> np.ndarray:
        """``E_M[R_M]``, shape ``(S, A)``: the reward of ``M_bar`` (Theorem 1)."""
        return np.einsum("m,mxa->xa", self.probs, self.R)

    def mean_mdp(self) -> "TabularTaskDistribution":
        """``M_bar`` as a one-task distribution (same dynamics, mean reward)."""
        return TabularTaskDistribution(self.P, self.mean_reward[None], np.ones(1), self.gamma, self.init, self.tol)

    # ------------------------------------------------------------------- optimal values
    def q_star(self) -> np.ndarray:
        """``Q*_M`` of every task by value iteration, shape ``(M, S, A)``."""
        cache = self.__dict__.get("_q_star")
        if cache is None:
            cache = value_iteration(self.P, self.R, self.gamma, tol=self.tol)
            cache.setflags(write=False)
            object.__setattr__(self, "_q_star", cache)
        return cache

    def q_mean_mdp(self) -> np.ndarray:
        """``Q*`` of the mean-reward MDP ``M_bar``, shape ``(S, A)``."""
        return value_iteration(self.P, self.mean_reward, self.gamma, tol=self.tol)

    def tdr(self) -> np.ndarray:
        """``TDR(T, s) = E_M[max_a Q*_M(s,a)] - max_a E_M[Q*_M(s,a)]`` per state, shape ``(S,)``."""
        q = self.q_star()
        mean_of_max = np.einsum("m,mx->x", self.probs, q.max(axis=2))
        max_of_mean = np.einsum("m,mxa->xa", self.probs, q).max(axis=1)
        # Jensen makes it >= 0; clip the rounding noise of the two sums.
        return np.maximum(mean_of_max - max_of_mean, 0.0)

    def j_star(self) -> float:
        """``J*_T = E_M[max_pi J_M(pi)]``: the return of an agent told the task."""
        v = self.q_star().max(axis=2)
        return float(self.probs @ v @ self.init)

    def markov_optimal_policy(self) -> np.ndarray:
        """A deterministic optimal policy of ``M_bar`` (ties to the lowest action), shape ``(S,)``."""
        return self.q_mean_mdp().argmax(axis=1)

    def j_markov(self) -> float:
        """``J^1_T``: the best return of a Markovian (and, by Theorem 1, any ``Pi_2``) policy."""
        return float(self.q_mean_mdp().max(axis=1) @ self.init)

    def gap(self) -> float:
        """``J*_T - J^1_T``: what not knowing the task costs at best; ``>= theorem2_bound()``."""
        return self.j_star() - self.j_markov()

    # --------------------------------------------------------------------- fixed policy
    def expected_return(self, policy: np.ndarray) -> np.ndarray:
        """``J_M(pi)`` of a Markov policy on each task, shape ``(M,)``.

        :param policy: ``(S, A)`` action probabilities or ``(S,)`` integer actions
        """
        return policy_evaluation(self.P, self.R, self.gamma, policy) @ self.init

    def distribution_return(self, policy: np.ndarray) -> float:
        """``J_T(pi) = E_M[J_M(pi)]``; equals ``J_{M_bar}(pi)`` (Theorem 1)."""
        return float(self.probs @ self.expected_return(policy))

    def discounted_visitation(self, policy: np.ndarray) -> np.ndarray:
        """``d_pi(s) = (1-gamma) sum_t gamma^t Pr_pi(s_t = s)``, shape ``(S,)``, sums to 1."""
        pi = _policy_matrix(policy, self.n_states, self.n_actions)
        p_pi = np.einsum("xa,xay->xy", pi, self.P)
        lhs = np.eye(self.n_states) - self.gamma * p_pi.T
        return (1.0 - self.gamma) * np.linalg.solve(lhs, self.init)

    # -------------------------------------------------------------------------- bounds
    def theorem2_bound(self, policy: Optional[np.ndarray] = None) -> float:
        """Theorem 2's lower bound on the return lost for not knowing the task.

        With ``policy``: ``1/(1-gamma) * E_{s ~ d_pi}[TDR(s)]``, a lower bound on
        ``J*_T - J_T(pi)`` for that policy (``d_pi``: its own discounted visitation; see the
        module docstring for the proof). Without: the least value of that expression over all
        policies, ``E_{s0~init}[W(s0)]`` with ``W = TDR + gamma * min_a P W``, a lower bound on
        ``J*_T - J_T(pi)`` for every ``Pi_1``/``Pi_2`` policy, hence on :meth:`gap`.

        :param policy: ``(S, A)`` or ``(S,)`` Markov policy, or None for the uniform bound
        """
        tdr = self.tdr()
        if policy is not None:
            return float(self.discounted_visitation(policy) @ tdr) / (1.0 - self.gamma)
        # Minimising Bellman equation for the state reward TDR(s), as max of its negation.
        reward = -np.repeat(tdr[:, None], self.n_actions, axis=1)
        w = -value_iteration(self.P, reward, self.gamma, tol=self.tol).max(axis=1)
        return float(w @ self.init)

    def one_step_bound(self) -> float:
        """``E_{s0~init}[TDR(s0)]``: the ``t = 0`` term alone, weaker than :meth:`theorem2_bound`."""
        return float(self.init @ self.tdr())

    def summary(self) -> dict:
        """The headline numbers as plain floats (for tables and JSON)."""
        tdr = self.tdr()
        return {
            "n_states": self.n_states,
            "n_actions": self.n_actions,
            "n_tasks": self.n_tasks,
            "gamma": self.gamma,
            "tdr_max": float(tdr.max()),
            "tdr_init": self.one_step_bound(),
            "theorem2_bound": self.theorem2_bound(),
            "j_star": self.j_star(),
            "j_markov": self.j_markov(),
            "gap": self.gap(),
        }


# ---------------------------------------------------------------------------------------
# The paper's worked examples in a simplified, tabular form.

_WALKER_TASKS = ("stand", "walk", "prostrate")


def walker_posture_distribution(
    tasks: Sequence[str] = ("walk", "prostrate"),
    gamma: float = 0.9,
    probs: Optional[Sequence[float]] = None,
    n_heights: int = 2,
) -> TabularTaskDistribution:
    """Tabular abstraction of the walker pairs of App. C.5 (stand & walk, walk & prostrate).

    States are torso height levels ``0`` (lying, height <= 0.2) .. ``n_heights - 1`` (upright,
    height >= 1.2); the walker starts upright. Actions: ``0`` lower one level, ``1`` raise one
    level, ``2`` walk (moves forward when upright, otherwise stumbles in place). As in
    dm_control the reward is computed on the state *after* the action, with dm_control's
    shapes reduced to indicators: ``stand = 1[upright]``,
    ``walk = stand * (5 * 1[moved] + 1) / 6``, ``prostrate = 1[lying]``.

    Stand and walk agree on an optimal action everywhere (raise, then walk), so TDR is 0.
    Walk and prostrate pull apart: with two heights TDR is exactly 0.5 when upright (the
    one-step regret of committing to either posture) and the gap is ``0.5 / (1 - gamma)``.

    :param tasks: names among ``"stand", "walk", "prostrate"``
    :param gamma: discount
    :param probs: task probabilities (uniform by default)
    :param n_heights: number of height levels, at least 2
    """
    tasks = tuple(tasks)
    unknown = [t for t in tasks if t not in _WALKER_TASKS]
    if unknown or not tasks:
        raise ValueError(f"tasks must be a non-empty subset of {_WALKER_TASKS}, got {tasks}")
    if not isinstance(n_heights, (int, np.integer)) or n_heights < 2:
        raise ValueError(f"n_heights must be an integer >= 2, got {n_heights!r}")
    top = n_heights - 1
    n_actions = 3
    P = np.zeros((n_heights, n_actions, n_heights))
    R = np.zeros((len(tasks), n_heights, n_actions))
    for h in range(n_heights):
        nxt = {0: max(h - 1, 0), 1: min(h + 1, top), 2: h}
        for a, h_next in nxt.items():
            P[h, a, h_next] = 1.0
            upright, lying = float(h_next == top), float(h_next == 0)
            moved = float(a == 2 and h == top)
            rewards = {"stand": upright, "walk": upright * (5.0 * moved + 1.0) / 6.0, "prostrate": lying}
            for m, task in enumerate(tasks):
                R[m, h, a] = rewards[task]
    probs_arr = np.full(len(tasks), 1.0 / len(tasks)) if probs is None else np.asarray(probs, dtype=np.float64)
    init = np.zeros(n_heights)
    init[top] = 1.0
    return TabularTaskDistribution(P, R, probs_arr, gamma, init)


def sparse_goal_distribution(
    n_tasks: int = 3, depth: int = 2, n_actions: int = 2, gamma: float = 0.9
) -> TabularTaskDistribution:
    """App. A.7's sparse example: each task pays only for its own action sequence.

    A complete decision tree of ``depth`` levels with ``n_actions`` branches: the agent starts at
    the root, every action moves one level down, and the leaves lead to an absorbing,
    reward-free state. Task ``k`` pays 1 for the last move into leaf ``k`` (leaves spread over
    the tree), so it is solved only by that leaf's action sequence. A policy that does not see
    the reward has one state distribution for all tasks; the leaves are disjoint events, so it
    solves one task in expectation at most: ``sum_k J_k(pi) / J*_k <= 1``.

    :param n_tasks: number of tasks, at most ``n_actions ** depth``
    :param depth: length of the action sequence that solves a task
    :param n_actions: branching factor
    :param gamma: discount
    """
    for name, val, low in (("n_tasks", n_tasks, 1), ("depth", depth, 1), ("n_actions", n_actions, 2)):
        if not isinstance(val, (int, np.integer)) or val < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {val!r}")
    n_leaves = n_actions**depth
    if n_tasks > n_leaves:
        raise ValueError(f"n_tasks={n_tasks} exceeds the {n_leaves} leaves of a depth-{depth} tree")
    # Internal nodes in breadth-first order, then one absorbing state.
    n_internal = (n_leaves - 1) // (n_actions - 1)
    absorbing = n_internal
    n_states = n_internal + 1
    P = np.zeros((n_states, n_actions, n_states))
    R = np.zeros((n_tasks, n_states, n_actions))
    goal_leaves = np.linspace(0, n_leaves - 1, n_tasks).round().astype(int)
    first_last_level = n_internal - n_actions ** (depth - 1)
    for node in range(n_internal):
        for a in range(n_actions):
            child = node * n_actions + a + 1
            if child < n_internal:
                P[node, a, child] = 1.0
            else:
                P[node, a, absorbing] = 1.0
                leaf = (node - first_last_level) * n_actions + a
                R[goal_leaves == leaf, node, a] = 1.0
    P[absorbing, :, absorbing] = 1.0
    init = np.zeros(n_states)
    init[0] = 1.0
    return TabularTaskDistribution(P, R, np.full(n_tasks, 1.0 / n_tasks), gamma, init)
