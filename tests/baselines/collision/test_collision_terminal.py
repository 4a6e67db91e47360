"""Tests of the terminal-form best response (platoon_env.baselines.collision.terminal) against
brute-force multi-start minimisation of the 3-dim reduced problem and of the K-dim
input sequence."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from platoon_env.baselines.collision import terminal_best_response
from platoon_env.core.dynamics import reachability, zoh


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


@pytest.mark.parametrize("e_free0,omega,mu,tau", [
    (998.0, 5.0, 5.0, 0.5),  # vehicles 1000 m apart (issue 13): beta* = 2e-13
    (1.0, 5000.0, 1e12, 100.0),  # stiff weights (issue 13): beta* = 1e-12, beta_max = 1e14
    (1e5, 5.0, 5.0, 0.5),  # 100 km: beta* ~ 1e-21
])
def test_terminal_root_below_the_first_grid_point(
    e_free0: float, omega: float, mu: float, tau: float
) -> None:
    """Far from the bump (or with a huge mu) the secular equation's only root beta* =
    mu f(e) lies far below the first point of the grid on [0, first pole]; it was missed
    ("no stationary point found"). It is the global minimum of the reduced h(e), found
    here independently by BFGS from the quadratic game's answer."""
    Ad, Bd = zoh(tau, 0.1)
    G = reachability(Ad, Bd, 100)
    W = G.T @ G / 0.1
    e_free = np.array([e_free0, 0.0, 0.0])
    eps, sh = 0.1, 1.0
    br = terminal_best_response(W, e_free, omega, mu, eps, sh)
    e_lq = np.linalg.solve(np.eye(3) + omega * W, e_free)
    ref = scipy.optimize.minimize(_h, e_lq, args=(W, e_free, omega, mu, eps, sh),
                                  method="BFGS", options={"gtol": 1e-12 * (1 + e_free0)})
    assert br.cost == pytest.approx(ref.fun, rel=1e-10)
    # The minimum is flat: a cost known to a relative 1e-10 fixes the point only to
    # about sqrt(1e-10) = 1e-5 of its scale, and where in that valley BFGS stops depends
    # on the CPU's floating point (AVX-512 vs AVX2 differ there by 1.6e-6). The point is
    # pinned by what is well conditioned: the cost (above) and stationarity (below).
    np.testing.assert_allclose(br.e, ref.x, rtol=1e-4, atol=1e-9 * (1 + e_free0))
    assert br.min_curvature > 0
    # the answer is stationary: grad h = 0, written out independently, to round-off
    # relative to its terms
    z = br.e + np.array([sh, 0.0, 0.0])
    grad_c = -2.0 * mu * z / (mu * z @ z + eps) ** 2
    effort = 2.0 * np.linalg.solve(W, br.e - e_free)
    grad_h = effort + 2.0 * omega * br.e + grad_c
    assert np.max(np.abs(grad_h)) <= 1e-9 * (1.0 + np.max(np.abs(effort)))
    assert br.cost == pytest.approx(_h(br.e, W, e_free, omega, mu, eps, sh), rel=1e-10)
