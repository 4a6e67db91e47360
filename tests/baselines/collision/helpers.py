"""Helpers shared by the collision-solver tests (``tests/test_collision_*.py``).

References are independent of the solver: the env's own integration and PI (through
the one rollout loop, :func:`platoon_env.analysis.rollout.rollout`, replaying float64 inputs)
and an L-BFGS-B best response on the full K-dim input sequence (convolution dynamics,
correlation gradient) for NashConv.
"""

from __future__ import annotations

import numpy as np

from platoon_env import PlatoonConfig
from platoon_env.analysis.rollout import rollout
from platoon_env.baselines import ReplayInputs
from platoon_env.baselines.collision import CollisionNashSolution, independent_nash_conv

RESIDUAL = 1e-8  # first-order residual bound required [m/s^2]
NASHCONV_REL = 1e-6  # NashConv bound required, relative to sum_i J_i


def full_inputs(sol: CollisionNashSolution) -> np.ndarray:
    """(K, N+1) inputs of a solution, leader first."""
    return np.concatenate([sol.u_leader[:, None], sol.u], axis=1)


def env_rollout(
    cfg: PlatoonConfig, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step the env (seed 0) with float64 inputs u (K, N); return (x, u_full, pi, min_gap)."""
    r = rollout(cfg, ReplayInputs(cfg, u, precise=True), seed=0)
    return r.x, r.u, r.pi, r.min_gap


def check_equilibrium(cfg: PlatoonConfig, sol: CollisionNashSolution, n_random: int = 1) -> float:
    """Env agrees with the prediction; independent NashConv is ~0. Returns rel. NashConv."""
    assert sol.residual < RESIDUAL
    assert all(r.min_curvature > 0 for r in sol.reports)
    x, u_full, pi, _ = env_rollout(cfg, sol.u)
    np.testing.assert_allclose(x, sol.trajectory, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pi, sol.pi, rtol=1e-10, atol=1e-10)
    nc = independent_nash_conv(cfg, x, u_full, mode=sol.mode, effort=sol.effort,
                               n_random=n_random)
    np.testing.assert_allclose(nc.pi, pi, rtol=1e-10, atol=1e-10)
    assert np.all(nc.gains >= -1e-9 * np.abs(pi))  # no start of L-BFGS does better ...
    assert nc.relative < NASHCONV_REL  # ... to 1e-6 relative
    return nc.relative
