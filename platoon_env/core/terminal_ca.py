"""One vehicle's optimal-control problem with a terminal cost, reduced to 3 dimensions.

With the predecessor's inputs fixed, vehicle i's terminal error is affine in its own
decision v (v = u_i for the absolute effort, v = xi_i = u_{i-1} - u_i for the relative
one) and its effort is |v|^2 (dt sum v_k^2, or int v^2 dt)::

    y(T) = b + Gamma lam,   effort = lam^T Gamma lam,   v = B^T e^{(T-s)A^T} lam (or G^T lam/dt)

because any v orthogonal to the span of the costate signals only adds effort. So every
terminal-cost best response is ``argmin_lam phi(b + Gamma lam) + lam^T Gamma lam`` with
the 3x3 gramian Gamma of the remaining horizon. For phi(y) = omega |y|^2 (eq. cost) the
minimiser is closed form (the first-order condition is the paper's costate terminal
condition lambda(T) = omega y(T), eq. neccesary-lam, with the factor 2 of
d|y|^2/dy cancelling the 2 of dxi^2/dxi)::

    lam = -omega y,   y = (I + omega Gamma)^{-1} b,   J* = omega b^T y

With the terminal collision term of eq. (cost-col), phi(y) = omega |y|^2 + c(y),
c(y) = 1/(mu |y + d_hat - r_hat|^2 + eps), the condition becomes eq.
(neccesary-lam-terminal): lam = -((omega - mu f(y)) y + mu f(y)(r_hat - d_hat)) with
f = c^2 (eq. func-f); it has no closed form, and :func:`minimize_terminal_ca` solves the
3-D problem numerically (damped Newton with the analytic gradient and Hessian of
:func:`platoon_env.core.game.collision_derivatives`, multi-start). Used by
``platoon_env.baselines.nash`` and :mod:`platoon_env.analysis.best_response`; the collision
solver's certified counterpart is
:func:`platoon_env.baselines.collision.terminal.terminal_best_response`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import game

F64 = NDArray[np.float64]


__all__ = [
    "TerminalSolution",
    "lq_terminal_error",
    "lq_value_matrix",
    "minimize_terminal_ca",
    "quadratic_lambda",
]


def lq_terminal_error(b: F64, gamma: F64, omega: F64 | float) -> F64:
    """The LQ closed form (module docstring): y = (I + omega Gamma)^{-1} b, the terminal
    error of the best response, for b (..., 3), Gamma (..., 3, 3), omega (...)."""
    om = np.asarray(omega, dtype=float)
    M = np.eye(3) + om[..., None, None] * gamma
    if np.ndim(b) == 1:
        return np.asarray(np.linalg.solve(M, b), dtype=float)
    return np.asarray(np.linalg.solve(M, b[..., None])[..., 0], dtype=float)


def lq_value_matrix(W: F64, omega: F64, dt: float) -> F64:
    """omega (I + (omega/dt) W)^{-1}, (..., 3, 3): J* = b^T M b, the optimal cost of the LQ
    closed form with Gamma = W/dt, as a matrix (for quadratic forms over many b)."""
    om = np.asarray(omega, dtype=float)
    inv = np.linalg.inv(np.eye(3) + (om / dt)[..., None, None] * W)
    return np.asarray(om[..., None, None] * inv, dtype=float)


def quadratic_lambda(b: F64, gamma: F64, omega: float) -> F64:
    """Closed-form lam = -omega (I + omega Gamma)^{-1} b, (3,)."""
    return np.asarray(-omega * lq_terminal_error(b, gamma, omega), dtype=float)


class TerminalSolution(NamedTuple):
    lam: F64  # (3,)
    y: F64  # (3,) terminal error b + Gamma lam
    cost: float  # phi(y) + lam^T Gamma lam
    success: bool  # a second-order local minimum to tolerance


def _converged(f: float, g: F64, H: F64) -> bool:
    """Second-order local minimum to rounding: H positive definite and the Newton
    decrement g^T H^{-1} g / 2 (the predicted further decrease) below 1e-13 (1 + |f|)."""
    ev = np.linalg.eigvalsh(H)
    if ev[0] <= 0:
        return False
    return bool(0.5 * float(g @ np.linalg.solve(H, g)) <= 1e-13 * (1.0 + abs(f)))


def _newton(
    fun: Callable[[F64], tuple[float, F64, F64]], x0: F64, *, maxiter: int
) -> tuple[F64, float, bool]:
    """Damped Newton with the exact Hessian (Levenberg shift if it is not positive
    definite) and Armijo backtracking; pure numpy, for the tiny whitened problem."""
    x = np.array(x0, dtype=float)
    f, g, H = fun(x)
    n = x.size
    for _ in range(maxiter):
        if _converged(f, g, H):
            return x, f, True
        ev0 = float(np.linalg.eigvalsh(H)[0])
        shift = max(0.0, 1e-10 - ev0) * 1.5
        p = np.linalg.solve(H + shift * np.eye(n), -g)
        step, slope = 1.0, float(g @ p)
        if slope >= 0:  # not a descent direction (numerically): fall back to -g
            p, slope = -g, -float(g @ g)
        while step > 1e-16:
            x_new = x + step * p
            f_new, g_new, H_new = fun(x_new)
            if f_new <= f + 1e-4 * step * slope:
                break
            step *= 0.5
        else:  # no decrease representable: stop here
            break
        x, f, g, H = x_new, f_new, g_new, H_new
    return x, f, _converged(f, g, H)


def minimize_terminal_ca(
    b: F64,
    gamma: F64,
    omega: float,
    mu: float,
    eps: float,
    dhat: F64,
    rhat: F64,
    *,
    y_starts: tuple[F64, ...] = (),
    multi_start: bool = True,
    maxiter: int = 200,
) -> TerminalSolution:
    """argmin_lam omega|y|^2 + c(y) + lam^T Gamma lam with y = b + Gamma lam (numerical).

    Whitened: Gamma = V diag(s) V^T, y = b + R eta with R = V diag(sqrt s), so the
    effort is |eta|^2 and J(eta) = omega |y|^2 + c(y) + |eta|^2 has gradient
    R^T (2 omega y + grad c) + 2 eta and Hessian R^T (2 omega I + hess c) R + 2 I, both
    analytic. Each start runs damped Newton (exact Hessian, Armijo line search; numpy
    only: in this 3-D problem it converges quadratically where L-BFGS needs tens of
    iterations). Starts: the quadratic optimum, the free response (eta = 0), six points
    around the collision bump's centre r_hat - d_hat (unless ``multi_start=False``), and
    ``y_starts``; the best local minimum is returned. This is a local method: the result
    is an upper bound on the true minimum (so a best-response gain computed with it is a
    lower bound). ``success``: Hessian positive definite and Newton decrement at
    rounding level there (among starts whose costs tie to 1e-12, a converged one wins).
    """
    s, V = np.linalg.eigh(0.5 * (gamma + gamma.T))
    keep = s > max(float(s.max()), 0.0) * 1e-14
    shift = dhat - rhat
    if not np.any(keep):
        y = b.copy()
        c = game.collision_derivatives(y + shift, mu, eps)[0]
        return TerminalSolution(np.zeros(3), y, omega * float(y @ y) + c, True)
    R = V[:, keep] * np.sqrt(s[keep])  # (3, r)

    def fun(eta: F64) -> tuple[float, F64, F64]:
        y = b + R @ eta
        c, gc, hc = game.collision_derivatives(y + shift, mu, eps)
        val = omega * float(y @ y) + c + float(eta @ eta)
        grad = R.T @ (2.0 * omega * y + gc) + 2.0 * eta
        hess = R.T @ (2.0 * omega * np.eye(3) + hc) @ R
        return val, grad, hess + 2.0 * np.eye(R.shape[1])

    def eta_for(y_target: F64) -> F64:
        sol, *_ = np.linalg.lstsq(R, y_target - b, rcond=None)
        return np.asarray(sol, dtype=float)

    y_q = lq_terminal_error(b, gamma, omega)
    centre = rhat - dhat
    width = 3.0 * np.sqrt(eps / mu) + 0.5
    starts = [eta_for(y_q)]
    if multi_start:
        starts.append(np.zeros(R.shape[1]))
        for j in range(3):
            for sign in (1.0, -1.0):
                starts.append(eta_for(centre + sign * width * np.eye(3)[j]))
    starts.extend(eta_for(np.asarray(y0, dtype=float)) for y0 in y_starts)
    results = [_newton(fun, eta0, maxiter=maxiter) for eta0 in starts]
    fmin = min(r[1] for r in results)
    tied = [r for r in results if r[1] <= fmin + 1e-12 * (1.0 + abs(fmin))]
    eta, f_best, ok = min(tied, key=lambda r: (not r[2], r[1]))
    best = (f_best, eta, ok)
    lam = V[:, keep] @ (eta / np.sqrt(s[keep]))
    y = b + R @ eta
    return TerminalSolution(lam, y, best[0], best[2])
