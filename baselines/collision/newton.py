r"""Batched Newton on the running-form best responses, by a Riccati recursion.

The K-dim Hessian is ``2 dt I + sum_k S_k^T nabla^2(...) S_k`` with S_k the (3, K) map
u -> (y_i(k) without drift); it is dense in u but block-tridiagonal in (y, u), so the
exact Newton step is the solution of an LQ problem and is computed in O(K) by a backward
Riccati recursion (the DDP/iLQR recursion is exact Newton here because the dynamics are
linear). Levenberg-Marquardt regularisation (a multiple of I added to the Hessian, i.e.
to every pivot Q_uu,k) and an Armijo line search globalise it; the pivots Q_uu,k > 0 at
the solution, with no regularisation, certify a strict local minimum (they are the
pivots of a block LDL^T of the Hessian). Vehicles are iterated together (block-Jacobi
over the triangular coupling, batched over vehicles), warm-started from the exact
equilibrium of the quadratic game (mode "off"); with ``global_search`` a forward sweep
then re-solves each vehicle's best response from several starts (the quadratic and
terminal-form best responses, a = u_{i-1}, softer/stiffer omega) and keeps the lowest
local minimum. Global optimality of the K-dim nonconvex problem is *not* certified;
:func:`platoon_env.baselines.collision.independent.independent_nash_conv` measures it with an
independent optimiser. The multi-start sweep itself is
:func:`platoon_env.baselines.collision.solve.solve_collision_nash`'s; this module holds the Newton
machinery it runs.

Vehicle i's problem in error coordinates (:class:`VehicleBatch`, B of them at once):
y_i(k+1) = Ad_i y_i(k) - Bd_i u_{i,k} + delta_i(k) with delta_i(k) = x_{i-1}(k+1)
- Ad_i x_{i-1}(k) (Ad_i d_hat = d_hat), and
J_i = dt sum_k (u_{i,k} - a_{i,k})^2 + omega_i |y_i(K)|^2 + sum_k rho_k c_i(y_i(k)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from platoon_env.baselines.collision.problem import (
    F64,
    CollisionGame,
    CollisionNashError,
    error_trajectory,
    integrate,
    within_tolerance,
)
from platoon_env.core import game

__all__ = [
    "VehicleBatch",
    "adjoint_gradient",
    "adjoint_terms",
    "batch_cost",
    "batch_for",
    "jacobi",
    "newton_best_response",
    "predecessor_batch",
    "residual_and_scale",
    "riccati",
    "rollout_errors",
    "state_cost_derivatives",
    "vehicle_batch",
]


@dataclass(frozen=True)
class VehicleBatch:
    """B independent single-vehicle problems in error coordinates y (module docstring)."""

    Ad: F64  # (B, 3, 3)
    Bd: F64  # (B, 3)
    drift: F64  # (B, K, 3)
    y0: F64  # (B, 3)
    a: F64  # (B, K)
    omega: F64  # (B,)
    mu: F64  # (B,)
    shift: F64  # (B,)
    rho: F64  # (K+1,)
    dt: float
    eps: float


def batch_for(
    g: CollisionGame, idx: NDArray[np.int64], X_prev: F64, x0_own: F64, a: F64
) -> VehicleBatch:
    """Problems of followers ``idx`` (1-based) against predecessor trajectories
    X_prev (B, K+1, 3), own initial states x0_own (B, 3) and effort offsets a (B, K)."""
    Ad, Bd = g.Ad[idx], g.Bd[idx]
    drift = X_prev[:, 1:] - np.einsum("bij,bkj->bki", Ad, X_prev[:, :-1])
    y0 = X_prev[:, 0] - x0_own
    y0[:, 0] -= g.spacing[idx - 1]
    j = idx - 1
    return VehicleBatch(Ad, Bd, drift, y0, a, g.omega[j], g.mu[j], g.shift[j], g.rho, g.dt, g.eps)


def rollout_errors(b: VehicleBatch, u: F64) -> F64:
    """y (B, K+1, 3) under inputs u (B, K): y(k+1) = Ad y(k) - Bd u_k + delta(k)."""
    K = u.shape[1]
    y = np.empty((K + 1, u.shape[0], 3, 1))  # time-major: contiguous slices in the loop
    y[0, :, :, 0] = b.y0
    off = np.ascontiguousarray(
        np.swapaxes(b.drift - b.Bd[:, None, :] * u[..., None], 0, 1)[..., None])
    for k in range(K):
        np.add(b.Ad @ y[k], off[k], out=y[k + 1])
    return np.swapaxes(y[..., 0], 0, 1)


def batch_cost(b: VehicleBatch, y: F64, u: F64) -> F64:
    """J (..., B) for y (..., B, K+1, 3), u (..., B, K)."""
    c = game.collision_value(game.collision_offset(y, b.shift[:, None]), b.mu[:, None], b.eps)
    yK = y[..., -1, :]
    return np.asarray(game.pi_total(
        b.dt * np.sum((u - b.a) ** 2, axis=-1), b.omega * np.sum(yK * yK, axis=-1), c @ b.rho
    ))


def state_cost_derivatives(b: VehicleBatch, y: F64) -> tuple[F64, F64]:
    """q (B, K+1, 3) and Q (B, K+1, 3, 3): gradient and Hessian of the state costs
    rho_k c(y_k) (+ omega |y_K|^2 at k = K), with grad c = g z and
    Hess c = g I + h z z^T, z = y + s (:func:`platoon_env.core.game.collision_coefficients`)."""
    z = game.collision_offset(y, b.shift[:, None])
    mu = b.mu[:, None]
    c = game.collision_value(z, mu, b.eps)  # (B, K+1)
    g, h = game.collision_coefficients(c, mu)
    w1 = g * b.rho  # coefficient of z in rho * grad c
    w2 = h * b.rho
    q = w1[..., None] * z
    Q = w1[..., None, None] * np.eye(3) + w2[..., None, None] * z[..., :, None] * z[..., None, :]
    q[:, -1] += 2.0 * b.omega[:, None] * y[:, -1]
    Q[:, -1] += 2.0 * b.omega[:, None, None] * np.eye(3)
    return q, Q


def adjoint_terms(b: VehicleBatch, u: F64, q: F64) -> tuple[F64, F64]:
    """The two terms of dJ/du_k = 2 dt (u_k - a_k) - Bd . lambda_{k+1}, each (B, K): the
    effort term 2 dt (u_k - a_k) and the costate term Bd . lambda_{k+1}, by the adjoint
    recursion lambda_K = q_K, lambda_k = q_k + Ad^T lambda_{k+1}."""
    K = u.shape[1]
    lam = np.empty((K + 1, u.shape[0], 3, 1))  # time-major
    lam[K, :, :, 0] = q[:, K]
    AdT = np.ascontiguousarray(np.swapaxes(b.Ad, 1, 2))
    qq = np.ascontiguousarray(np.swapaxes(q, 0, 1)[..., None])
    for k in range(K - 1, 0, -1):
        np.add(AdT @ lam[k + 1], qq[k], out=lam[k])
    return 2.0 * b.dt * (u - b.a), np.einsum("bi,kbi->bk", b.Bd, lam[1:, :, :, 0])


def adjoint_gradient(b: VehicleBatch, u: F64, q: F64) -> F64:
    """dJ/du (B, K) = 2 dt (u_k - a_k) - Bd . lambda_{k+1} (:func:`adjoint_terms`)."""
    effort, costate = adjoint_terms(b, u, q)
    return np.asarray(effort - costate)


def residual_and_scale(b: VehicleBatch, u: F64, q: F64) -> tuple[F64, F64, F64]:
    """First-order residual, its scale and the gradient, each problem (B,) and (B, K):

    residual = max_k |dJ/du_k| / (2 dt),
    scale S = max_k max(|2 dt (u_k - a_k)|, |Bd . lambda_{k+1}|) / (2 dt)   [m/s^2],

    S being the size of the two terms whose difference is the gradient (the costate
    carries omega |y_K| and the mu-terms of rho_k grad c): converged when residual
    <= tol (1 + S) (:func:`platoon_env.baselines.collision.problem.within_tolerance`)."""
    effort, costate = adjoint_terms(b, u, q)
    grad = np.asarray(effort - costate)
    two_dt = 2.0 * b.dt
    res = np.max(np.abs(grad), axis=1) / two_dt
    scale = np.maximum(np.max(np.abs(effort), axis=1), np.max(np.abs(costate), axis=1)) / two_dt
    return res, scale, grad


def riccati(
    b: VehicleBatch, u: F64, q: F64, Q: F64, reg: F64
) -> tuple[F64, F64, F64]:
    """Regularised Newton step of B problems by the backward Riccati recursion.

    In homogeneous coordinates ybar = (dy, 1), dynamics ybar' = Abar ybar + Bbar du with
    Abar = diag(Ad, 1), Bbar = (-Bd, 0), stage cost ybar^T Qbar_k ybar / 2 + r_k du
    + (2 dt + reg) du^2 / 2, Qbar_k = [[Q_k, q_k], [q_k^T, 0]], r_k = 2 dt (u_k - a_k):
    V_K = Qbar_K;  Q_uu = 2 dt + reg + Bbar^T V Bbar,  Q_ux = Bbar^T V Abar + r_k e_4,
    V <- Qbar_k + Abar^T V Abar - Q_ux^T Q_ux / Q_uu,  du_k = -(Q_ux ybar_k) / Q_uu.
    Returns feedforward kff (B, K), feedback Kfb (B, K, 3) and pivots Q_uu (B, K).
    """
    B, K = u.shape
    Qbar = np.zeros((K + 1, B, 4, 4))  # time-major
    Qbar[..., :3, :3] = np.swapaxes(Q, 0, 1)
    Qbar[..., :3, 3] = np.swapaxes(q, 0, 1)
    Qbar[..., 3, :3] = np.swapaxes(q, 0, 1)
    C = np.zeros((B, 4, 5))  # [Abar | Bbar]: one product gives every block of Q
    C[:, :3, :3] = b.Ad
    C[:, 3, 3] = 1.0
    C[:, :3, 4] = -b.Bd
    CT = np.ascontiguousarray(np.swapaxes(C, 1, 2))
    R = 2.0 * b.dt + reg
    r = 2.0 * b.dt * (u - b.a)
    gains = np.empty((K, B, 4))
    Quu_all = np.empty((K, B))
    V = Qbar[K].copy()
    for k in range(K - 1, -1, -1):
        H = CT @ V @ C  # [[Abar^T V Abar, Abar^T V Bbar], [., Bbar^T V Bbar]]
        Quu = R + H[:, 4, 4]
        Qux = H[:, 4, :4].copy()
        Qux[:, 3] += r[:, k]
        g = Qux / Quu[:, None]
        gains[k] = g
        Quu_all[k] = Quu
        V = Qbar[k] + H[:, :4, :4] - Qux[:, :, None] * g[:, None, :]
    gains = np.swapaxes(gains, 0, 1)
    return -gains[..., 3], -gains[..., :3], Quu_all.T


def _forward(b: VehicleBatch, kff: F64, Kfb: F64) -> tuple[F64, F64]:
    """Newton step du (B, K) and the induced dy (B, K+1, 3) (dy_0 = 0):
    dy(k+1) = (Ad - Bd Kfb_k) dy(k) - Bd kff_k."""
    B, K = kff.shape
    Kt = np.swapaxes(Kfb, 0, 1)  # (K, B, 3), time-major
    Acl = b.Ad[None] - b.Bd[None, :, :, None] * Kt[:, :, None, :]  # (K, B, 3, 3)
    off = (-b.Bd[None] * kff.T[..., None])[..., None]
    dy = np.zeros((K + 1, B, 3, 1))
    for k in range(K):
        np.add(Acl[k] @ dy[k], off[k], out=dy[k + 1])
    dy3 = np.swapaxes(dy[..., 0], 0, 1)
    du = kff + np.sum(Kfb * dy3[:, :-1], axis=-1)
    return du, dy3


_ALPHAS = 0.5 ** np.arange(31)


def _direction(
    b: VehicleBatch, u: F64, q: F64, Q: F64, reg: F64
) -> tuple[F64, F64, F64, F64]:
    """Levenberg-Marquardt Newton direction: raise reg per problem until every pivot
    is positive (pivot > 1e-10 * 2 dt). Returns (du, dy, reg, min pivot / 2 dt).

    Raises:
        CollisionNashError: when reg exceeds 1e12 times the Hessian's scale
            2 dt + max_k |Bd^T V_k Bd| (relative, so stiff weights mu, omega do not
            trip it)."""
    two_dt = 2.0 * b.dt
    reg = reg.copy()
    while True:
        kff, Kfb, Quu = riccati(b, u, q, Q, reg)
        piv = np.min(Quu, axis=1)
        bad = piv <= 1e-10 * two_dt
        if not bad.any():
            break
        # the Hessian's scale: 2 dt plus the largest state-cost pivot Bd^T V_k Bd
        hess = two_dt + np.max(np.abs(Quu - (two_dt + reg)[:, None]), axis=1)
        reg[bad] = np.maximum(1e-3 * two_dt, 10.0 * reg[bad])
        if np.any(reg > 1e12 * hess):
            raise CollisionNashError("Newton: regularisation diverged (Hessian unbounded?)")
    du, dy = _forward(b, kff, Kfb)
    return du, dy, reg, piv / two_dt


def _line_search(
    b: VehicleBatch, u: F64, y: F64, grad: F64, du: F64, dy: F64, reg: F64
) -> tuple[F64, F64]:
    """Armijo backtracking on the exact cost (y is affine in u, so y(u + a du) =
    y + a dy). Returns (new u, new reg)."""
    two_dt = 2.0 * b.dt
    J0 = batch_cost(b, y, u)
    slope = np.einsum("bk,bk->b", grad, du)
    J1 = batch_cost(b, y + dy, u + du)
    alpha = np.where(J1 <= J0 + 1e-4 * slope, 1.0, 0.0)
    tiny = np.abs(slope) <= 1e-13 * (1.0 + np.abs(J0))
    alpha[tiny] = 1.0  # round-off level: the full Newton step
    todo = np.flatnonzero(alpha == 0.0)
    if todo.size:
        A = _ALPHAS[1:, None]
        sub = VehicleBatch(b.Ad[todo], b.Bd[todo], b.drift[todo], b.y0[todo], b.a[todo],
                     b.omega[todo], b.mu[todo], b.shift[todo], b.rho, b.dt, b.eps)
        Ja = batch_cost(sub, y[todo][None] + A[..., None, None] * dy[todo][None],
                   u[todo][None] + A[..., None] * du[todo][None])
        ok = Ja <= J0[todo] + 1e-4 * A * slope[todo]
        for jj, j in enumerate(todo):
            hits = np.flatnonzero(ok[:, jj])
            if hits.size:
                alpha[j] = _ALPHAS[1 + hits[0]]
    reg = np.where(alpha == 1.0, reg / 10.0, np.where(alpha == 0.0, reg * 10 + two_dt, reg))
    reg[reg < 1e-9 * two_dt] = 0.0
    return u + alpha[:, None] * du, reg


def newton_best_response(
    b: VehicleBatch, u0: F64, tol: float, max_iter: int
) -> tuple[F64, F64, F64, F64, int]:
    """Newton on B fixed single-vehicle problems until every residual <= tol (1 + S)
    (:func:`residual_and_scale`): (u, residual, scale S, curvature, iterations)."""
    u = u0.copy()
    reg = np.zeros(u.shape[0])
    two_dt = 2.0 * b.dt
    for it in range(max_iter + 1):
        y = rollout_errors(b, u)
        q, Q = state_cost_derivatives(b, y)
        res, scale, grad = residual_and_scale(b, u, q)
        if np.all(within_tolerance(res, scale, tol)) or it == max_iter:
            _, _, Quu = riccati(b, u, q, Q, np.zeros(u.shape[0]))
            return u, res, scale, np.min(Quu, axis=1) / two_dt, it
        du, dy, reg, _ = _direction(b, u, q, Q, reg)
        u, reg = _line_search(b, u, y, grad, du, dy, reg)
    raise AssertionError("unreachable")


def predecessor_batch(g: CollisionGame, u: F64, X: F64) -> VehicleBatch:
    """Every follower's problem (B = N) against its predecessor's trajectory in X
    (K+1, N+1, 3), with the effort offsets of the inputs u (K, N)."""
    idx = np.arange(1, g.n + 1)
    X_prev = np.swapaxes(X[:, :-1], 0, 1)  # (N, K+1, 3)
    full = np.concatenate([g.u_leader[:, None], u], axis=1)
    a = full[:, :-1].T.copy() if g.effort == "relative" else np.zeros((g.n, g.K))
    return batch_for(g, idx, X_prev, X[0, 1:], a)


def vehicle_batch(g: CollisionGame, i: int, u: F64, X: F64, n_rep: int) -> VehicleBatch:
    """Vehicle i's problem against the current predecessor, replicated n_rep times."""
    idx = np.full(n_rep, i)
    X_prev = np.broadcast_to(X[:, i - 1], (n_rep, g.K + 1, 3)).copy()
    full = np.concatenate([g.u_leader[:, None], u], axis=1)
    a_row = full[:, i - 1] if g.effort == "relative" else np.zeros(g.K)
    a = np.broadcast_to(a_row, (n_rep, g.K)).copy()
    return batch_for(g, idx, X_prev, np.broadcast_to(X[0, i], (n_rep, 3)).copy(), a)


def jacobi(
    g: CollisionGame, u: F64, tol: float, max_iter: int, first: int = 1
) -> tuple[F64, F64, F64, NDArray[np.int64], int]:
    """Block-Jacobi Newton on the triangular system of first-order conditions: every
    vehicle takes a Newton step against its predecessor's current inputs, until every
    residual <= tol (1 + S) (:func:`residual_and_scale`).

    Vehicles < ``first`` are held fixed. Returns (u, residual (N,), scale S (N,),
    per-vehicle iteration counts, outer iterations).
    """
    u = u.copy()
    reg = np.zeros(g.n)
    iters = np.zeros(g.n, dtype=np.int64)
    frozen = np.arange(1, g.n + 1) < first
    for it in range(max_iter + 1):
        X = integrate(g, u)
        b = predecessor_batch(g, u, X)
        y = error_trajectory(g, X)
        q, Q = state_cost_derivatives(b, y)
        uT = u.T.copy()
        res, scale, grad = residual_and_scale(b, uT, q)
        active = ~within_tolerance(res, scale, tol) & ~frozen
        if not active.any() or it == max_iter:
            return u, res, scale, iters, it
        iters += active
        du, dy, reg, _ = _direction(b, uT, q, Q, reg)
        unew, reg = _line_search(b, uT, y, grad, du, dy, reg)
        unew[frozen] = uT[frozen]
        u = unew.T.copy()
    raise AssertionError("unreachable")
