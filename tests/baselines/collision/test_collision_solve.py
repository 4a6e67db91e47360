"""Tests of solve_collision_nash (platoon_env.baselines.collision.solve): equilibria checked in the
env and by an independent NashConv, the global search, the quadratic game against the
closed form of platoon_env.baselines.nash, and the errors raised."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import PlatoonConfig, PlatoonParallelEnv, paper_example
from platoon_env.analysis.rollout import rollout
from platoon_env.baselines import ReplayInputs
from platoon_env.baselines.collision import (
    CollisionNashError,
    constrained_best_response,
    first_order_residual,
    solve_collision_nash,
)
from platoon_env.baselines.registry import make_baseline
from platoon_env.core.initial_states import sample_initial_states
from platoon_env.core.scenarios import SCENARIOS
from tests.baselines.collision.helpers import check_equilibrium, env_rollout, full_inputs

#: vehicles 1000 m apart (issue 13: "terminal best response: no stationary point found")
FAR = {"initial_state": [[4e3, 2, 0], [3e3, 2, 0], [2e3, 2, 0], [1e3, 2, 0], [0, 2, 0]]}
#: stiff weights and lags (issue 13: "no stationary point found", "residual > tol")
STIFF = {"tau": 100.0, "mu": 1e12, "omega": 5000.0}


@pytest.mark.parametrize("effort", ["absolute", "relative"])
@pytest.mark.parametrize("mode", ["terminal", "running"])
def test_paper_example_equilibrium(mode: str, effort: str) -> None:
    cfg = paper_example(dt=0.1, collision_avoidance=mode, effort=effort)
    sol = solve_collision_nash(cfg)
    check_equilibrium(cfg, sol)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("mode", ["terminal", "running"])
def test_random_scenarios_equilibrium(mode: str, seed: int) -> None:
    cfg = SCENARIOS["paper_random"](collision_avoidance=mode)
    x0 = sample_initial_states(cfg, np.random.default_rng(seed), 1)[0]
    cfg = cfg.replace(initial_state=x0, init_noise=(0.0, 0.0, 0.0))
    sol = solve_collision_nash(cfg)
    check_equilibrium(cfg, sol)


@pytest.mark.parametrize("name,mode,effort", [("heterogeneous_lags", "running", "absolute"),
                                              ("leader_braking", "terminal", "absolute"),
                                              ("closing_in", "running", "absolute")])
def test_heterogeneous_and_leader_profiles(name: str, mode: str, effort: str) -> None:
    cfg = SCENARIOS[name](collision_avoidance=mode, effort=effort)
    sol = solve_collision_nash(cfg)
    check_equilibrium(cfg, sol)


@pytest.mark.slow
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
    cbr = constrained_best_response(cfg, 4, sol.trajectory, full_inputs(sol))
    assert cbr.cost >= sol.pi[3] - 1e-9
    check_equilibrium(cfg, sol, n_random=0)


def test_first_order_residual_is_the_solvers() -> None:
    """first_order_residual of the equilibrium's own inputs is the residual the solver
    reports (the same measure, from the integrated trajectory)."""
    cfg = paper_example(dt=0.1, collision_avoidance="running")
    sol = solve_collision_nash(cfg)
    res = first_order_residual(cfg, sol.trajectory[0], full_inputs(sol))
    np.testing.assert_array_equal(res, [r.residual for r in sol.reports])


def test_quadratic_equilibrium_matches_baselines_discrete_nash() -> None:
    """mode="off" is the exact Nash of the discretised quadratic game: it matches the
    baselines package's independent closed form (when that package is present)."""
    nash = pytest.importorskip("platoon_env.baselines.nash")
    for effort in ("absolute", "relative"):
        cfg = SCENARIOS["leader_braking"](effort=effort)
        sol = solve_collision_nash(cfg, mode="off")
        pol = nash.DiscreteNash(cfg)
        env = PlatoonParallelEnv(cfg)
        env.reset(seed=0)
        pol.reset(env)
        np.testing.assert_allclose(pol.predicted_inputs()[:, 1:], sol.u, atol=1e-9)


def test_not_converging_raises() -> None:
    cfg = SCENARIOS["closing_in"](collision_avoidance="running")
    with pytest.raises(CollisionNashError, match="did not converge") as info:
        solve_collision_nash(cfg, max_iter=2, global_search=False)
    assert len(info.value.report) == cfg.n_followers
    # the tolerance is relative, and the message says so
    with pytest.raises(CollisionNashError, match=r"tol \(1 \+ S\)"):
        solve_collision_nash(cfg, mode="terminal", tol=1e-20)


def test_bad_arguments() -> None:
    cfg = paper_example(dt=0.1)
    with pytest.raises(ValueError, match="mode"):
        solve_collision_nash(cfg, mode="sometimes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="k0"):
        solve_collision_nash(cfg, k0=cfg.n_steps)
    with pytest.raises(ValueError, match="warm_start"):
        solve_collision_nash(cfg, mode="running", warm_start=np.zeros((3, 3)))


@pytest.mark.parametrize("mode", ["terminal", "running"])
@pytest.mark.parametrize("kw", [FAR, STIFF], ids=["far_apart", "stiff"])
def test_edge_scenarios_equilibrium(kw: dict, mode: str) -> None:
    """The starts of issue 13 where nash_discrete_terminal_ca succeeded and this solver
    raised: the equilibrium is checked in the env and by the independent NashConv, and
    the terminal form is nash_discrete_terminal_ca's (the same equilibrium, solved by
    another 3-D method in platoon_env.baselines.nash)."""
    cfg = PlatoonConfig(collision_avoidance=mode, **kw)
    sol = solve_collision_nash(cfg)
    check_equilibrium(cfg, sol, n_random=0)
    if mode == "terminal":
        pol = make_baseline("nash_discrete_terminal_ca", cfg, precise=True)
        env = PlatoonParallelEnv(cfg)
        env.reset(seed=0)
        pol.reset(env)
        u_ref = pol.predicted_inputs()[:, 1:]
        np.testing.assert_allclose(sol.u, u_ref, rtol=0, atol=1e-8 * np.max(np.abs(u_ref)))


def test_stiff_leader_braking_selects_the_minimum() -> None:
    """leader_braking with the stiff weights: the grid missed the minimiser's root and
    the solver raised on the remaining stationary point (curvature -5e7); now the
    minimiser is found and checked in the env and by the independent NashConv."""
    cfg = SCENARIOS["leader_braking"](collision_avoidance="terminal").replace(**STIFF)
    sol = solve_collision_nash(cfg)
    assert all(r.min_curvature > 0 for r in sol.reports)
    check_equilibrium(cfg, sol, n_random=0)


def test_residual_scale_is_the_size_of_the_stationarity_terms() -> None:
    """residual_scale S_i = max_k max(|u_ik - a_ik|, |Bd . lambda|/(2dt)); at an
    equilibrium the two terms are equal, so S_i = max_k |u_ik| (absolute effort) and
    max_k |u_ik - u_{i-1,k}| (relative effort), from the returned inputs."""
    for kw, effort in ((FAR, "absolute"), (FAR, "relative"), ({}, "relative")):
        cfg = PlatoonConfig(collision_avoidance="terminal", effort=effort, **kw)
        sol = solve_collision_nash(cfg)
        full = full_inputs(sol)
        a = full[:, :-1] if effort == "relative" else np.zeros_like(sol.u)
        S = np.max(np.abs(sol.u - a), axis=0)
        np.testing.assert_allclose([r.residual_scale for r in sol.reports], S, rtol=1e-6)
        assert all(r.residual <= 1e-9 * (1.0 + r.residual_scale) for r in sol.reports)


def test_highway_positions_carry_no_round_off() -> None:
    """A platoon at 1000 km: the solver works in positions relative to the leader (the
    game is invariant under a common shift), so the absolute positions' round-off
    (1e-10 m) does not enter the errors y_i: the inputs are the same as at the origin,
    and the env (which integrates absolute positions) agrees to its own round-off."""
    home = [[0.0, 30.0, 0.0], [-3.0, 30.0, 0.0], [-6.0, 30.0, 0.0], [-9.0, 30.0, 0.0],
            [-12.0, 30.0, 0.0]]
    far = [[p + 1e6, v, a] for p, v, a in home]
    for mode in ("terminal", "running"):
        sol0 = solve_collision_nash(PlatoonConfig(initial_state=home, collision_avoidance=mode))
        cfg = PlatoonConfig(initial_state=far, collision_avoidance=mode)
        sol = solve_collision_nash(cfg)
        np.testing.assert_allclose(sol.u, sol0.u, rtol=0, atol=1e-12)
        assert sol.residual < 1e-9
        x, u_full, pi, _ = env_rollout(cfg, sol.u)
        np.testing.assert_allclose(x, sol.trajectory, rtol=1e-14, atol=0)
        np.testing.assert_allclose(pi, sol.pi, rtol=1e-8)
        np.testing.assert_allclose(first_order_residual(cfg, x[0], u_full),
                                   [r.residual for r in sol0.reports], rtol=0, atol=1e-9)


@pytest.mark.parametrize("mode", ["terminal", "running"])
def test_action_box_is_left_to_the_env(mode: str) -> None:
    """u_max = 1e-3 (issue 13: "leaves the action box"): the box is not part of the game
    solved, so the equilibrium is the one without it; steps_outside_box counts its
    inputs beyond u_max, and the env clips exactly those and flags them, as for every
    other baseline."""
    cfg = PlatoonConfig(collision_avoidance=mode, u_max=1e-3)
    sol = solve_collision_nash(cfg)
    free = solve_collision_nash(cfg.replace(u_max=1e6))
    np.testing.assert_array_equal(sol.u, free.u)
    np.testing.assert_array_equal(sol.steps_outside_box, np.sum(np.abs(sol.u) > 1e-3, axis=0))
    assert np.all(sol.steps_outside_box > 0)
    r = rollout(cfg, ReplayInputs(cfg, sol.u, precise=True), seed=0)
    np.testing.assert_array_equal(r.clipped.sum(axis=0), sol.steps_outside_box)
    np.testing.assert_array_equal(r.u[:, 1:], np.clip(sol.u, -1e-3, 1e-3))
