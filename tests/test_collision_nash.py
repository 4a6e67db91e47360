"""Tests of the numerical collision-avoidance Nash solver (baselines.collision_nash).

References are independent of the solver: brute-force multi-start minimisation of the
3-dim reduced problem, finite differences, the env's own integration and PI, and an
L-BFGS-B best response on the full K-dim input sequence (convolution dynamics,
correlation gradient) for NashConv.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from baselines import collision_nash as cn
from baselines.collision_nash import (
    CollisionNash,
    CollisionNashError,
    best_response_lbfgs,
    collision_free_bound,
    independent_nash_conv,
    solve_collision_nash,
    solve_safe_nash,
    terminal_best_response,
)
from platoon_env import PlatoonParallelEnv, paper_example
from platoon_env.dynamics import reachability, zoh
from platoon_env.scenarios import SCENARIOS
from platoon_env.sim import sample_initial_states

RESIDUAL = 1e-8  # first-order residual bound required [m/s^2]
NASHCONV_REL = 1e-6  # NashConv bound required, relative to sum_i J_i


def _full(sol: cn.CollisionNashSolution) -> np.ndarray:
    return np.concatenate([sol.u_leader[:, None], sol.u], axis=1)


def _env_rollout(cfg, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step the env with float64 inputs u (K, N); return (x, u_full, pi, min_gap)."""
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    xs = [env.sim_state.x[0].copy()]
    us = []
    for k in range(cfg.n_steps):
        _, _, _, _, infos = env.step({a: np.array([u[k, i]]) for i, a in
                                      enumerate(env.possible_agents)})
        xs.append(env.sim_state.x[0].copy())
        us.append(env.sim_state.u_prev[0].copy())
    pi = np.array([infos[a]["pi"] for a in env.possible_agents])
    gap = np.array([infos[a]["min_gap"] for a in env.possible_agents])
    return np.array(xs), np.array(us), pi, gap


def _check_equilibrium(cfg, sol: cn.CollisionNashSolution, n_random: int = 1) -> float:
    """Env agrees with the prediction; independent NashConv is ~0. Returns rel. NashConv."""
    assert sol.residual < RESIDUAL
    assert all(r.min_curvature > 0 for r in sol.reports)
    x, u_full, pi, _ = _env_rollout(cfg, sol.u)
    np.testing.assert_allclose(x, sol.trajectory, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pi, sol.pi, rtol=1e-10, atol=1e-10)
    nc = independent_nash_conv(cfg, x, u_full, mode=sol.mode, effort=sol.effort,
                               n_random=n_random)
    np.testing.assert_allclose(nc.pi, pi, rtol=1e-10, atol=1e-10)
    assert np.all(nc.gains >= -1e-9 * np.abs(pi))  # no start of L-BFGS does better ...
    assert nc.relative < NASHCONV_REL  # ... to 1e-6 relative
    return nc.relative


# ----------------------------------------------------------------- terminal 3-dim problem
def _reduced_problem(rng: np.random.Generator, K: int, dt: float = 0.1, tau: float = 0.5):
    Ad, Bd = zoh(tau, dt)
    G = reachability(Ad, Bd, K)
    W = G.T @ G / dt
    omega, mu, eps, shift = rng.uniform(0.5, 8), rng.uniform(1, 12), rng.uniform(0.05, 0.5), 1.0
    # e_free near the bump centre -s, where the problem is most nonconvex
    e_free = np.array([-shift, 0.0, 0.0]) + rng.normal(0.0, [1.5, 0.8, 0.5])
    return G, W, e_free, omega, mu, eps, shift


def _h(e, W, e_free, omega, mu, eps, shift):
    z = e + np.array([shift, 0.0, 0.0])
    d = e - e_free
    return d @ np.linalg.solve(W, d) + omega * e @ e + 1.0 / (mu * z @ z + eps)


@pytest.mark.parametrize("seed", range(6))
def test_terminal_stationary_points_are_all_found(seed: int) -> None:
    """Every local minimum a dense multi-start search finds of the reduced
    h(e) = (e - e_free)^T W^{-1} (e - e_free) + omega |e|^2 + c(e) is among the
    secular-equation stationary points, and the selected one is the global minimum."""
    rng = np.random.default_rng(seed)
    _, W, e_free, om, mu, eps, sh = _reduced_problem(rng, K=30)
    br = terminal_best_response(W, e_free, om, mu, eps, sh)
    assert br.residual < 1e-10
    stat = np.array([s[0] for s in br.stationary])
    best = np.inf
    for _ in range(40):
        e0 = np.array([-sh, 0, 0]) + rng.normal(0, 2.0, 3)
        res = scipy.optimize.minimize(_h, e0, args=(W, e_free, om, mu, eps, sh),
                                      method="BFGS", options={"gtol": 1e-11})
        best = min(best, res.fun)
        dist = np.min(np.max(np.abs(stat - res.x), axis=1))
        assert dist < 1e-4 * (1 + np.max(np.abs(res.x))), (res.x, stat)
    assert br.cost <= best + 1e-10 * (1 + abs(best))
    # the cost reported at each stationary point is h there
    for e, cost, _ in br.stationary:
        assert cost == pytest.approx(_h(e, W, e_free, om, mu, eps, sh), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("K", [1, 2, 3])
def test_terminal_short_horizon_singular_gramian(K: int) -> None:
    """K < 3 makes W singular (no inverse): the secular equation still gives the global
    best response, checked against brute force on the K-dim input."""
    rng = np.random.default_rng(K)
    G, W, e_free, om, mu, eps, sh = _reduced_problem(rng, K=K)
    dt = 0.1
    br = terminal_best_response(W, e_free, om, mu, eps, sh)

    def J(u):
        e = e_free - G.T @ u
        z = e + np.array([sh, 0, 0])
        return dt * u @ u + om * e @ e + 1.0 / (mu * z @ z + eps)

    best = min(scipy.optimize.minimize(J, rng.normal(0, 5, K), method="BFGS",
                                       options={"gtol": 1e-12}).fun for _ in range(30))
    assert br.cost == pytest.approx(best, rel=1e-9, abs=1e-12)
    u = G @ br.lam / dt
    assert J(u) == pytest.approx(br.cost, rel=1e-12)


# ------------------------------------------------------------------ equilibria in the env
@pytest.mark.parametrize("effort", ["absolute", "relative"])
@pytest.mark.parametrize("mode", ["terminal", "running"])
def test_paper_example_equilibrium(mode: str, effort: str) -> None:
    cfg = paper_example(dt=0.1, collision_avoidance=mode, effort=effort)
    sol = solve_collision_nash(cfg)
    _check_equilibrium(cfg, sol)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("mode", ["terminal", "running"])
def test_random_scenarios_equilibrium(mode: str, seed: int) -> None:
    cfg = SCENARIOS["paper_random"](collision_avoidance=mode)
    x0 = sample_initial_states(cfg, np.random.default_rng(seed), 1)[0]
    cfg = cfg.replace(initial_state=x0, init_noise=(0.0, 0.0, 0.0))
    sol = solve_collision_nash(cfg)
    _check_equilibrium(cfg, sol)


@pytest.mark.parametrize("name,mode,effort", [("heterogeneous_lags", "running", "absolute"),
                                              ("leader_braking", "terminal", "absolute"),
                                              ("closing_in", "running", "absolute")])
def test_heterogeneous_and_leader_profiles(name: str, mode: str, effort: str) -> None:
    cfg = SCENARIOS[name](collision_avoidance=mode, effort=effort)
    sol = solve_collision_nash(cfg)
    _check_equilibrium(cfg, sol)


def test_running_global_search_finds_the_collision_free_basin() -> None:
    """closing_in, running form, relative effort: vehicle 4 has two local minima, one
    passing through its predecessor (J = 2.8245) and a collision-free one (J = 2.7347).
    The collision-free start of the global search finds the lower one, and the
    constrained best response (SLSQP, an independent optimiser) finds nothing lower."""
    cfg = SCENARIOS["closing_in"](collision_avoidance="running", effort="relative")
    sol = solve_collision_nash(cfg)
    rep = sol.reports[3]
    assert rep.n_stationary == 2
    assert rep.candidate_costs[0] == pytest.approx(2.7347, abs=1e-4)
    assert rep.candidate_costs[1] == pytest.approx(2.8245, abs=1e-4)
    assert sol.pi[3] == pytest.approx(rep.candidate_costs[0], rel=1e-12)
    assert sol.min_gap[3] > cfg.safe_distance[3]
    cbr = cn._constrained_best_response(cfg, 4, sol.trajectory, _full(sol))
    assert cbr.cost >= sol.pi[3] - 1e-9
    _check_equilibrium(cfg, sol, n_random=0)


def test_terminal_form_two_solvers_agree() -> None:
    """The K-dim Riccati-Newton (rho = e_K) converges to the 3-dim reduction's answer."""
    cfg = paper_example(dt=0.1, collision_avoidance="terminal")
    sol = solve_collision_nash(cfg)
    g = cn._make_game(cfg, "terminal", "absolute", None, 0, None)
    warm = solve_collision_nash(cfg, mode="off").u
    u, res, _, _ = cn._jacobi(g, warm, 1e-10, 100)
    assert np.max(res) < 1e-9
    np.testing.assert_allclose(u, sol.u, atol=1e-8)


def test_quadratic_equilibrium_matches_baselines_discrete_nash() -> None:
    """mode="off" is the exact Nash of the discretised quadratic game: it matches the
    baselines package's independent closed form (when that package is present)."""
    nash = pytest.importorskip("baselines.nash")
    for effort in ("absolute", "relative"):
        cfg = SCENARIOS["leader_braking"](effort=effort)
        sol = solve_collision_nash(cfg, mode="off")
        pol = nash.DiscreteNash(cfg)
        env = PlatoonParallelEnv(cfg)
        env.reset(seed=0)
        pol.reset(env)
        np.testing.assert_allclose(pol.predicted_inputs()[:, 1:], sol.u, atol=1e-9)


# ----------------------------------------------------------------------- gradients
def test_gradients_against_finite_differences() -> None:
    cfg = SCENARIOS["closing_in"](collision_avoidance="running", dt=0.2)
    sol = solve_collision_nash(cfg)
    full = _full(sol)
    rng = np.random.default_rng(0)
    K = cfg.n_steps
    for i in (1, 3):
        prob = cn._conv_problem(cfg, i, sol.trajectory, full, "running", "absolute")
        u = full[:, i] + rng.normal(0, 1, K)
        J, grad = prob.cost_grad(u)
        fd = np.array([(prob.cost_grad(u + 1e-6 * e)[0] - prob.cost_grad(u - 1e-6 * e)[0])
                       / 2e-6 for e in np.eye(K)])
        np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-7 * (1 + np.max(np.abs(fd))))
        # the Riccati-Newton solver's adjoint gradient and cost agree with it
        X = sol.trajectory
        b = cn._batch_for(cn._make_game(cfg, "running", "absolute", None, 0, None),
                          np.array([i]), X[None, :, i - 1], X[None, 0, i], np.zeros((1, K)))
        y = cn._rollout(b, u[None])
        q, _ = cn._derivs(b, y)
        np.testing.assert_allclose(cn._gradient(b, u[None], q)[0], grad, atol=1e-12)
        assert cn._cost(b, y, u[None])[0] == pytest.approx(J, rel=1e-13)


def test_best_response_lbfgs_beats_a_perturbed_equilibrium() -> None:
    """NashConv is sensitive: perturbing vehicle 2's inputs gives a positive gain for it
    (and only it)."""
    cfg = paper_example(dt=0.2, collision_avoidance="running")
    sol = solve_collision_nash(cfg)
    u = sol.u.copy()
    u[:, 1] += 0.3 * np.sin(np.arange(cfg.n_steps))
    x, u_full, pi, _ = _env_rollout(cfg, u)
    nc = independent_nash_conv(cfg, x, u_full, n_random=0)
    assert nc.gains[1] > 1e-3
    Jbr, ubr = best_response_lbfgs(cfg, 2, x, u_full, n_random=0)
    assert Jbr == pytest.approx(sol.pi[1], rel=1e-7)  # back to the equilibrium input
    np.testing.assert_allclose(ubr, sol.u[:, 1], atol=1e-3)


# ----------------------------------------------------------------------- policies
@pytest.mark.parametrize("mode", ["terminal", "running"])
def test_policy_open_loop_and_receding_horizon(mode: str) -> None:
    """In the nominal game the receding-horizon re-solves stay on the open-loop
    equilibrium path (time consistency); PIs agree with the prediction."""
    cfg = SCENARIOS["closing_in"](collision_avoidance=mode, dt=0.2)
    out = []
    for kw in ({}, {"resolve_every": 2}):
        pol = CollisionNash(cfg, precise=True, **kw)
        env = PlatoonParallelEnv(cfg)
        obs, infos = env.reset(seed=0)
        pol.reset(env)
        while env.agents:
            obs, _, _, _, infos = env.step(pol.act(obs))
        pi = np.array([infos[a]["pi"] for a in env.possible_agents])
        np.testing.assert_allclose(pi, pol.predicted_pi()["total"], rtol=1e-9)
        assert pol.max_residual < RESIDUAL
        out.append(pi)
    assert len(pol.solutions) == cfg.n_steps // 2
    np.testing.assert_allclose(out[0], out[1], rtol=1e-7)


def test_policy_reacts_to_unknown_leader() -> None:
    """know_leader=False plans with u_0 = 0; the receding-horizon variant then re-plans
    from the observed leader and ends closer to the desired spacing than the open loop."""
    cfg = SCENARIOS["leader_braking"](collision_avoidance="terminal", dt=0.2)
    term = []
    for kw in ({}, {"resolve_every": 1}):
        pol = CollisionNash(cfg, know_leader=False, **kw)
        env = PlatoonParallelEnv(cfg)
        obs, infos = env.reset(seed=0)
        pol.reset(env)
        while env.agents:
            obs, _, _, _, infos = env.step(pol.act(obs))
        term.append(sum(infos[a]["terminal"] for a in env.possible_agents))
    assert term[1] < 1e-2 * term[0]


# ------------------------------------------------------------- collisions and errors
def test_collision_certificate_closing_in() -> None:
    """closing_in: the quadratic Nash and the terminal-form equilibrium both drive
    vehicle 1 through the leader, and the Lagrangian-dual bound proves that no
    collision-free response of vehicle 1 is cheaper under this PI."""
    for mode in ("off", "terminal"):
        cfg = SCENARIOS["closing_in"](collision_avoidance=mode)
        sol = solve_collision_nash(cfg)
        _, _, _, gap = _env_rollout(cfg, sol.u)
        assert gap[0] < cfg.safe_distance[0]
        cert = collision_free_bound(cfg, 1, sol.trajectory, _full(sol))
        assert cert.collides and cert.certified
        assert cert.pi < cert.lower_bound <= cert.upper_bound * (1 + 1e-9)


def test_not_converging_raises() -> None:
    cfg = SCENARIOS["closing_in"](collision_avoidance="running")
    with pytest.raises(CollisionNashError, match="did not converge") as info:
        solve_collision_nash(cfg, max_iter=2, global_search=False)
    assert len(info.value.report) == cfg.n_followers
    with pytest.raises(CollisionNashError, match="action box"):
        solve_collision_nash(cfg.replace(u_max=0.5), mode="terminal")


def test_bad_arguments() -> None:
    cfg = paper_example(dt=0.1)
    with pytest.raises(ValueError, match="mode"):
        solve_collision_nash(cfg, mode="sometimes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="k0"):
        solve_collision_nash(cfg, k0=cfg.n_steps)
    with pytest.raises(ValueError, match="warm_start"):
        solve_collision_nash(cfg, mode="running", warm_start=np.zeros((3, 3)))


# ------------------------------------------------------------ the collision-free equilibrium
def test_safe_nash_avoids_collisions_at_a_certified_cost() -> None:
    """closing_in, terminal form: every vehicle's unconstrained best response collides;
    the constrained equilibrium does not collide in the env, and the Lagrangian-dual
    bound certifies each constrained best response as globally optimal (bound = cost)."""
    cfg = SCENARIOS["closing_in"](collision_avoidance="terminal")
    sol = solve_safe_nash(cfg)
    assert sol.constrained.all()
    x, _, pi, gap = _env_rollout(cfg, sol.u)
    assert np.all(gap >= np.array(cfg.safe_distance))
    np.testing.assert_allclose(pi, sol.pi, rtol=1e-10)
    np.testing.assert_allclose(sol.lower_bound, sol.pi, rtol=1e-6)
    assert sol.residual < 1e-5  # KKT residual of SLSQP's solutions [m/s^2]
    assert np.all(sol.pi > sol.unconstrained.pi)  # safety costs every vehicle something


def test_safe_nash_is_the_equilibrium_when_nobody_collides() -> None:
    cfg = paper_example(dt=0.1, collision_avoidance="running")
    sol = solve_safe_nash(cfg)
    assert not sol.constrained.any()
    np.testing.assert_array_equal(sol.u, sol.unconstrained.u)
    pol = CollisionNash(cfg, safe=True)
    assert pol.name == "collision_nash_running_absolute_safe"
