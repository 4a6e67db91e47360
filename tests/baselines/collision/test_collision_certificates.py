"""Tests of the collision certificates (platoon_env.baselines.collision.certificates): the dual
bound on every collision-free response."""

from __future__ import annotations

from platoon_env.baselines.collision import collision_free_bound, solve_collision_nash
from platoon_env.core.scenarios import SCENARIOS
from tests.baselines.collision.helpers import env_rollout, full_inputs


def test_collision_certificate_closing_in() -> None:
    """closing_in: the quadratic Nash and the terminal-form equilibrium both drive
    vehicle 1 through the leader, and the Lagrangian-dual bound proves that no
    collision-free response of vehicle 1 is cheaper under this PI."""
    for mode in ("off", "terminal"):
        cfg = SCENARIOS["closing_in"](collision_avoidance=mode)
        sol = solve_collision_nash(cfg)
        _, _, _, gap = env_rollout(cfg, sol.u)
        assert gap[0] < cfg.safe_distance[0]
        cert = collision_free_bound(cfg, 1, sol.trajectory, full_inputs(sol))
        assert cert.collides and cert.certified
        assert cert.pi < cert.lower_bound <= cert.upper_bound * (1 + 1e-9)
