"""Tests of the collision-free (constrained) equilibrium (platoon_env.baselines.collision.safe)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import PlatoonConfig, paper_example
from platoon_env.analysis.rollout import rollout
from platoon_env.baselines import ReplayInputs
from platoon_env.baselines.collision import CollisionNash, independent_nash_conv, solve_safe_nash
from platoon_env.core.scenarios import SCENARIOS
from tests.baselines.collision.helpers import env_rollout


def test_safe_nash_avoids_collisions_at_a_certified_cost() -> None:
    """closing_in, terminal form: every vehicle's unconstrained best response collides;
    the constrained equilibrium does not collide in the env, and the Lagrangian-dual
    bound certifies each constrained best response as globally optimal (bound = cost)."""
    cfg = SCENARIOS["closing_in"](collision_avoidance="terminal")
    sol = solve_safe_nash(cfg)
    assert sol.constrained.all()
    x, _, pi, gap = env_rollout(cfg, sol.u)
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


@pytest.mark.slow
def test_safe_nash_keeps_the_action_box() -> None:
    """u_max = 1e-3: the unconstrained equilibrium leaves the box (the env clips it, and
    the clipped plan is exploitable within the box: the independent L-BFGS-B best
    response, which searches only the box, gains); the safe variant makes the box a
    constraint of every best response: it stays inside, nothing is clipped, and the
    independent best response within the box gains nothing."""
    cfg = PlatoonConfig(collision_avoidance="terminal", u_max=1e-3)
    sol = solve_safe_nash(cfg)
    assert sol.constrained.all()
    assert np.max(np.abs(sol.u)) <= cfg.u_max
    np.testing.assert_allclose(sol.lower_bound, sol.pi, rtol=1e-6)  # certified (dual)
    r = rollout(cfg, ReplayInputs(cfg, sol.u, precise=True), seed=0)
    assert not r.clipped.any()
    np.testing.assert_allclose(r.pi, sol.pi, rtol=1e-10)
    nc = independent_nash_conv(cfg, r.x, r.u, n_random=0)
    assert nc.relative < 1e-9
    clipped = rollout(cfg, ReplayInputs(cfg, sol.unconstrained.u, precise=True), seed=0)
    assert clipped.clipped.any()
    nc_clipped = independent_nash_conv(cfg, clipped.x, clipped.u, n_random=0)
    assert np.all(nc_clipped.gains > 1e-2)
