r"""The terminal-form best response: an exact 3-dimensional reduction, all its
stationary points from a scalar secular equation.

With G_i[k] = Ad_i^{K-1-k} Bd_i (``dynamics.reachability``), y_i(K) = e_free - G_i^T (u_i
- a_i) where e_free = x_{i-1}(K) - Ad_i^K x_i(0) - d_hat_i - G_i^T a_i. Stationarity in
u_i, ``2 dt (u_i - a_i) = G_i grad phi(e)`` with phi(e) = omega |e|^2 + c(e) and
e = y_i(K), gives

.. math::

    u_i = a_i + \frac{1}{dt} G_i \lambda,\qquad
    \lambda = \tfrac12 \nabla\phi(e) = \omega e - \mu f(e) (e + s),\quad s = \hat d - \hat r

(the discrete twin of eq. neccesary-lam-terminal / eq. xi-col), and e solves the 3-dim
equation (the analogue of eq. traj-col-simp, with W = G_i^T G_i / dt -> Psi(T))

.. math::

    F(e) = (I + \omega W) e - e_{free} - \mu f(e)\, W (e + s) = 0.

Every stationary point has beta = mu f(e) in (0, mu / epsilon^2], and for fixed beta
the equation is linear: e(beta) + s = (I + (omega - beta) W)^{-1} (e_free + s + omega W s).
So the stationary points are exactly the roots of the scalar *secular equation*

.. math::

    g(\beta) = \beta - \frac{\mu}{\left(\mu |e(\beta) + s|^2 + \epsilon\right)^2} = 0,
    \qquad |e(\beta)+s|^2 = \sum_j \frac{z_j^2}{(1 + (\omega-\beta)\lambda_j)^2}

(W = V diag(lambda_j) V^T, z = V^T (e_free + s + omega W s)), which has poles at
beta = omega + 1/lambda_j and lies in a bounded interval: :func:`terminal_best_response`
brackets *all* its roots (plus the "hard case" z_j = 0) on a grid of each interval
between poles, closed by the regular ends 0 and beta_max where g(0) < 0 <= g(beta_max)
(far from the bump, or with a large mu, the only root beta* ~ mu / (mu |e+s|^2)^2 lies
below the grid's first point: 2e-13 for vehicles 1000 m apart), polishes each with Newton on
F (analytic Jacobian), checks the second-order condition on the reduced Hessian
``I + W^{1/2} nabla^2 phi W^{1/2} / 2`` and returns the stationary point of lowest cost
``J = lambda^T W lambda + omega |e|^2 + c(e)``: the certified global best response.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize

from platoon_env.baselines.collision.problem import (
    F64,
    CollisionGame,
    CollisionNashError,
    within_tolerance,
)
from platoon_env.core import game

__all__ = [
    "TerminalBestResponse",
    "terminal_best_response",
    "terminal_sweep",
    "vehicle_terminal_response",
]


@dataclass(frozen=True)
class TerminalBestResponse:
    """Global best response of the terminal-form problem (3-dim reduction).

    Attributes:
        e: (3,) y_i(K) at the best response.
        lam: (3,) lambda with u_i = a_i + G_i lambda / dt.
        cost: J_i at the best response.
        residual: |F(e)|_inf of the 3-dim stationarity equation.
        min_curvature: smallest eigenvalue of the reduced Hessian at e.
        stationary: all stationary points found, as (e, cost, min_curvature), ascending
            cost.
        newton_iterations: Newton iterations polishing the selected root.
    """

    e: F64
    lam: F64
    cost: float
    residual: float
    min_curvature: float
    stationary: tuple[tuple[F64, float, float], ...]
    newton_iterations: int


def _terminal_parts(
    e: F64, W: F64, e_free: F64, omega: float, mu: float, eps: float, s: F64, ca: bool
) -> tuple[F64, F64, F64, float]:
    """F(e), its Jacobian, lambda(e) and the cost J at e (valid at stationary points)."""
    I3 = np.eye(3)
    if ca:
        c, gc, hc = game.collision_derivatives(e + s, mu, eps)
    else:
        c, gc, hc = 0.0, np.zeros(3), np.zeros((3, 3))
    lam = omega * e + 0.5 * gc
    F = e - e_free + W @ lam
    JF = I3 + W @ (omega * I3 + 0.5 * hc)
    cost = game.pi_total(float(lam @ W @ lam), float(omega * e @ e), float(c))
    return F, JF, lam, cost


def _secular_roots(
    W: F64, e_free: F64, omega: float, mu: float, eps: float, s: F64, n_grid: int = 400
) -> list[F64]:
    """All stationary points e of the terminal problem, from the secular equation."""
    lam_w, V = np.linalg.eigh(0.5 * (W + W.T))
    lam_w = np.clip(lam_w, 0.0, None)
    z = V.T @ (e_free + s + omega * (W @ s))
    beta_max = mu / eps**2
    scale = max(float(np.max(lam_w)), 1e-300)
    live = lam_w > 1e-14 * scale
    poles = np.sort(omega + 1.0 / lam_w[live])
    poles = poles[(poles > 0.0) & (poles < beta_max)]
    zn = float(np.linalg.norm(z)) + 1e-300

    def R(beta: F64) -> F64:
        den = 1.0 + (omega - beta[..., None]) * lam_w
        return np.asarray(np.sum((z / den) ** 2, axis=-1))

    def g(beta: F64) -> F64:
        return np.asarray(beta - mu / (mu * R(beta) + eps) ** 2)

    def e_of(beta: float) -> F64:
        den = 1.0 + (omega - beta) * lam_w
        return np.asarray(V @ (z / den) - s)

    roots: list[float] = []
    edges = np.concatenate([[0.0], poles, [beta_max]])
    t = 0.5 * (1.0 - np.cos(np.pi * np.linspace(0.0, 1.0, n_grid)))
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        if hi <= lo:
            continue
        b = lo + (hi - lo) * t[1:-1]
        gv = g(b)
        # sign changes of g on the grid, closed by the ends 0 and beta_max where those
        # bound the interval: g is regular there (poles are not grid ends), with
        # g(0) < 0 <= g(beta_max), so a root between an end and its nearest grid point
        # (beta* ~ mu / (mu |e+s|^2)^2, far below the grid's first point when the
        # vehicles are far apart or mu is large) is bracketed too
        bb, gb = b, gv
        if lo == edges[0]:
            bb, gb = np.concatenate([[lo], bb]), np.concatenate([g(np.array([lo])), gb])
        if hi == edges[-1]:
            bb, gb = np.concatenate([bb, [hi]]), np.concatenate([gb, g(np.array([hi]))])
            if gb[-1] == 0.0:
                roots.append(float(hi))
        idx = np.flatnonzero(np.sign(gb[:-1]) * np.sign(gb[1:]) < 0)
        for j in idx:
            roots.append(scipy.optimize.brentq(lambda x: float(g(np.array(x))), bb[j],
                                               bb[j + 1], xtol=1e-15 if bb[j] > 0.0 else 1e-300,
                                               rtol=1e-15, maxiter=200))
        # near-tangent pairs the grid may have stepped over: refine local minima of g
        interior = np.flatnonzero((gv[1:-1] <= gv[:-2]) & (gv[1:-1] <= gv[2:]) & (gv[1:-1] > 0))
        for j in interior + 1:
            res = scipy.optimize.minimize_scalar(
                lambda x: float(g(np.array(x))), bounds=(b[j - 1], b[j + 1]),
                method="bounded", options={"xatol": 1e-14 * max(1.0, hi)},
            )
            if res.fun < 0:
                for a_, b_ in ((b[j - 1], res.x), (res.x, b[j + 1])):
                    roots.append(scipy.optimize.brentq(
                        lambda x: float(g(np.array(x))), a_, b_, xtol=1e-15))
        if gv[-1] == 0.0:
            roots.append(float(b[-1]))
    points = [e_of(r) for r in roots]
    # hard case: a pole whose numerator vanishes; e + s may then move along v_j
    for j in np.flatnonzero(live):
        if abs(z[j]) > 1e-12 * zn:
            continue
        beta_j = omega + 1.0 / lam_w[j]
        if not 0.0 < beta_j <= beta_max:
            continue
        r_needed = (np.sqrt(mu / beta_j) - eps) / mu
        mask = np.ones(3, dtype=bool)
        mask[j] = False
        den = 1.0 + (omega - beta_j) * lam_w[mask]
        base = V[:, mask] @ (z[mask] / den)
        rest = r_needed - float(base @ base)
        if rest >= 0.0:
            for sign in (1.0, -1.0):
                points.append(base + sign * np.sqrt(rest) * V[:, j] - s)
    return points


def terminal_best_response(
    W: F64,
    e_free: F64,
    omega: float,
    mu: float,
    eps: float,
    shift: float,
    collision: bool = True,
    tol: float = 1e-10,
    max_newton: int = 50,
) -> TerminalBestResponse:
    """Global minimiser of ``h(e) = min_u {dt|u-a|^2 : y(K) = e} + omega|e|^2 + c(e)``.

    Args:
        W: (3, 3) G^T G / dt, positive semidefinite (the discrete Psi(T)).
        e_free: (3,) y_i(K) under u_i = a_i.
        omega, mu, eps: weights of the PI; ``shift`` = d_i - r_i [m].
        collision: False solves the quadratic game (e = (I + omega W)^{-1} e_free).
        tol: relative tolerance of |F(e)|_inf at the selected root: |F| <= tol (1 + S),
            S = max(|e|_inf, |e_free|_inf, |W lambda|_inf) [m], the size of the terms of
            F(e) = e - e_free + W lambda
            (:func:`~platoon_env.baselines.collision.problem.within_tolerance`).

    Returns:
        :class:`TerminalBestResponse`; the stationary points are enumerated exactly by
        the secular equation (module docstring) and each polished by Newton on F.

    Raises:
        CollisionNashError: if no stationary point is found, or Newton fails to reach
            the tolerance on the selected root.
    """
    s = np.array([shift, 0.0, 0.0])
    if collision:
        starts = _secular_roots(W, e_free, omega, mu, eps, s)
    else:
        starts = [np.asarray(np.linalg.solve(np.eye(3) + omega * W, e_free), dtype=float)]
    scale = 1.0 + float(np.max(np.abs(e_free)))
    found: list[tuple[F64, float, float, int, float]] = []
    for e0 in starts:
        e, res, it = _polish(e0, W, e_free, omega, mu, eps, s, collision, max_newton)
        if any(np.max(np.abs(e - f[0])) <= 1e-9 * scale for f in found):
            continue
        _, _, lam, cost = _terminal_parts(e, W, e_free, omega, mu, eps, s, collision)
        hc = game.collision_derivatives(e + s, mu, eps)[2] if collision else np.zeros((3, 3))
        curv = _reduced_curvature(W, 2.0 * omega * np.eye(3) + hc)
        found.append((e, cost, curv, it, res))
    if not found:
        raise CollisionNashError("terminal best response: no stationary point found")
    found.sort(key=lambda f: f[1])
    e, cost, curv, it, res = found[0]
    _, _, lam, _ = _terminal_parts(e, W, e_free, omega, mu, eps, s, collision)
    # F = e - e_free + W lam: relative to the size of its terms
    f_scale = float(max(np.max(np.abs(e)), np.max(np.abs(e_free)), np.max(np.abs(W @ lam))))
    if not within_tolerance(res, f_scale, tol) or curv < -1e-10:
        raise CollisionNashError(
            f"terminal best response: Newton residual {res:.3e} (tol (1 + S) = "
            f"{tol:.1e} (1 + {f_scale:.3g})), curvature {curv:.3e}"
        )
    return TerminalBestResponse(
        e, lam, cost, res, curv, tuple((f[0], f[1], f[2]) for f in found), it
    )


def _polish(
    e0: F64, W: F64, e_free: F64, omega: float, mu: float, eps: float, s: F64,
    collision: bool, max_newton: int,
) -> tuple[F64, float, int]:
    """Newton on F(e) = 0 down to round-off: returns (e, |F(e)|_inf, iterations)."""
    e = e0.copy()
    F, JF, _, _ = _terminal_parts(e, W, e_free, omega, mu, eps, s, collision)
    best = (e, float(np.max(np.abs(F))), 0)
    stall = 0
    for it in range(1, max_newton + 1):
        e = e - np.linalg.solve(JF, F)
        F, JF, _, _ = _terminal_parts(e, W, e_free, omega, mu, eps, s, collision)
        r = float(np.max(np.abs(F)))
        if r < best[1]:
            best, stall = (e, r, it), 0
        else:
            stall += 1
        if best[1] == 0.0 or stall >= 2:
            break
    return best


def _reduced_curvature(W: F64, M: F64) -> float:
    """Smallest eigenvalue of I + W^{1/2} M W^{1/2} / 2 (the u-Hessian over 2 dt,
    restricted to range(G); it is 1 on the complement)."""
    lw, V = np.linalg.eigh(0.5 * (W + W.T))
    Wh = V @ np.diag(np.sqrt(np.clip(lw, 0.0, None))) @ V.T
    H = np.eye(3) + 0.5 * Wh @ M @ Wh
    return float(min(1.0, np.linalg.eigvalsh(0.5 * (H + H.T))[0]))


def terminal_sweep(
    g: CollisionGame, omega_scale: float = 1.0, collision: bool = True
) -> tuple[F64, list[TerminalBestResponse]]:
    """Forward sweep of exact terminal-form best responses: u (K, N)."""
    K, n = g.K, g.n
    u = np.zeros((K, n))
    xK_prev = g.AdK[0] @ g.x0[0] + g.G[0].T @ g.u_leader
    u_prev = g.u_leader
    brs = []
    dhat = np.zeros(3)
    for i in range(1, n + 1):
        dhat[0] = g.spacing[i - 1]
        Gi = g.G[i]
        a = u_prev if g.effort == "relative" else np.zeros(K)
        e_free = xK_prev - g.AdK[i] @ g.x0[i] - dhat - Gi.T @ a
        W = Gi.T @ Gi / g.dt
        br = terminal_best_response(
            W, e_free, omega_scale * g.omega[i - 1], g.mu[i - 1], g.eps, g.shift[i - 1],
            collision=collision,
        )
        ui = a + Gi @ br.lam / g.dt
        u[:, i - 1] = ui
        xK_prev = g.AdK[i] @ g.x0[i] + Gi.T @ ui
        u_prev = ui
        brs.append(br)
    return u, brs


def vehicle_terminal_response(
    g: CollisionGame, i: int, u: F64, X: F64, omega_scale: float, collision: bool
) -> tuple[F64, TerminalBestResponse]:
    """Terminal-form (or quadratic) best response of vehicle i to the current inputs."""
    Gi = g.G[i]
    full = np.concatenate([g.u_leader[:, None], u], axis=1)
    a = full[:, i - 1] if g.effort == "relative" else np.zeros(g.K)
    dhat = np.array([g.spacing[i - 1], 0.0, 0.0])
    e_free = X[-1, i - 1] - g.AdK[i] @ g.x0[i] - dhat - Gi.T @ a
    br = terminal_best_response(
        Gi.T @ Gi / g.dt, e_free, omega_scale * g.omega[i - 1], g.mu[i - 1], g.eps,
        g.shift[i - 1], collision=collision,
    )
    return a + Gi @ br.lam / g.dt, br
