"""Tests of the independent L-BFGS-B best response and NashConv
(platoon_env.baselines.collision.independent)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import paper_example
from platoon_env.baselines.collision import (
    best_response_lbfgs,
    independent_nash_conv,
    solve_collision_nash,
)
from tests.baselines.collision.helpers import env_rollout


def test_best_response_lbfgs_beats_a_perturbed_equilibrium() -> None:
    """NashConv is sensitive: perturbing vehicle 2's inputs gives a positive gain for it
    (and only it)."""
    cfg = paper_example(dt=0.2, collision_avoidance="running")
    sol = solve_collision_nash(cfg)
    u = sol.u.copy()
    u[:, 1] += 0.3 * np.sin(np.arange(cfg.n_steps))
    x, u_full, pi, _ = env_rollout(cfg, u)
    nc = independent_nash_conv(cfg, x, u_full, n_random=0)
    assert nc.gains[1] > 1e-3
    Jbr, ubr = best_response_lbfgs(cfg, 2, x, u_full, n_random=0)
    assert Jbr == pytest.approx(sol.pi[1], rel=1e-7)  # back to the equilibrium input
    np.testing.assert_allclose(ubr, sol.u[:, 1], atol=1e-3)
