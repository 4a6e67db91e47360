"""Tests of the batched Riccati-Newton machinery (platoon_env.baselines.collision.newton): its
adjoint gradient and cost against the convolution form and finite differences, and its
block-Jacobi iteration against the exact 3-dim terminal reduction."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import paper_example
from platoon_env.baselines.collision import solve_collision_nash
from platoon_env.baselines.collision.convolution import convolution_problem
from platoon_env.baselines.collision.newton import (
    adjoint_gradient,
    batch_cost,
    batch_for,
    jacobi,
    rollout_errors,
    state_cost_derivatives,
)
from platoon_env.baselines.collision.problem import make_game
from platoon_env.core.scenarios import SCENARIOS
from tests.baselines.collision.helpers import full_inputs


def test_terminal_form_two_solvers_agree() -> None:
    """The K-dim Riccati-Newton (rho = e_K) converges to the 3-dim reduction's answer."""
    cfg = paper_example(dt=0.1, collision_avoidance="terminal")
    sol = solve_collision_nash(cfg)
    g = make_game(cfg, "terminal", "absolute", None, 0, None)
    warm = solve_collision_nash(cfg, mode="off").u
    u, res, _, _, _ = jacobi(g, warm, 1e-10, 100)
    assert np.max(res) < 1e-9
    np.testing.assert_allclose(u, sol.u, atol=1e-8)


def test_gradients_against_finite_differences() -> None:
    cfg = SCENARIOS["closing_in"](collision_avoidance="running", dt=0.2)
    sol = solve_collision_nash(cfg)
    full = full_inputs(sol)
    rng = np.random.default_rng(0)
    K = cfg.n_steps
    for i in (1, 3):
        prob = convolution_problem(cfg, i, sol.trajectory, full, "running", "absolute")
        u = full[:, i] + rng.normal(0, 1, K)
        J, grad = prob.cost_grad(u)
        fd = np.array([(prob.cost_grad(u + 1e-6 * e)[0] - prob.cost_grad(u - 1e-6 * e)[0])
                       / 2e-6 for e in np.eye(K)])
        np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-7 * (1 + np.max(np.abs(fd))))
        # the Riccati-Newton solver's adjoint gradient and cost agree with it
        X = sol.trajectory
        b = batch_for(make_game(cfg, "running", "absolute", None, 0, None),
                      np.array([i]), X[None, :, i - 1], X[None, 0, i], np.zeros((1, K)))
        y = rollout_errors(b, u[None])
        q, _ = state_cost_derivatives(b, y)
        np.testing.assert_allclose(adjoint_gradient(b, u[None], q)[0], grad, atol=1e-12)
        assert batch_cost(b, y, u[None])[0] == pytest.approx(J, rel=1e-13)
