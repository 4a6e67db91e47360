"""Best responses of every follower to the others' realised inputs, in the discretised
game the env plays (a property of the game: NashConv, the reports and the RL
best-response checks all use it).

For vehicle i, hold every other vehicle's *realised* inputs fixed and minimise J_i over
i's whole input sequence u_i[0..K-1]. J_i depends only on the inputs of vehicles 0..i
(predecessor following), so this is exact for any joint policy, closed-loop and learned
ones included.

**Quadratic PI** (``collision_avoidance="off"``): closed form, vectorised over vehicles
and time (no Python loop over steps). With G_i[k] = Ad_i^{K-1-k} Bd_i,
W_i = sum_k G_i[k] G_i[k]^T and v the decision (v = u_i, absolute effort; v = xi_i =
u_{i-1} - u_i, relative effort)::

    y_i(K) = b_i -/+ sum_k G_i[k] v_k,  J_i = omega_i |y_i(K)|^2 + dt sum_k v_k^2
    b_i = x_{i-1}(K) - Ad_i^K x_i(0) - d_hat_i        (- sum_k G_i[k] u_{i-1}[k], relative)
    e_i = (I + (omega_i/dt) W_i)^{-1} b_i,  v_k = -/+ (omega_i/dt) G_i[k]^T e_i,
    J_i(BR) = omega_i b_i^T e_i

**Terminal collision term** (eq. cost-col): the BR is reduced exactly to a 3-D problem
(:func:`platoon_env.core.terminal_ca.minimize_terminal_ca`) and solved by multi-start damped
Newton with the analytic gradient and Hessian (numerical).
**Running collision term**: L-BFGS over all K inputs with the analytic (adjoint)
gradient, the dynamics applied by FFT convolution, started from the quadratic BR and
from the realised inputs (numerical). Numerical BRs are local: their gains are lower
bounds on the exact ones, and results say ``numerical=True``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from platoon_env.core import dynamics, game
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.model import Model, model_of
from platoon_env.core.terminal_ca import lq_terminal_error, minimize_terminal_ca

__all__ = ["BestResponse", "RunningObjective", "best_response", "best_run"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class BestResponse:
    """Every vehicle's best response to the others' realised inputs."""

    pi: F64  # (N,) J_i at the best response
    u: F64  # (K, N) the best-response input sequence of each vehicle [m/s^2]
    y_terminal: F64  # (N, 3) y_i(K) under the best response
    numerical: bool
    method: str
    converged: NDArray[np.bool_]  # (N,)


def _vehicle_arrays(t: Model) -> tuple[F64, F64, F64]:
    """Per follower: G (N, K, 3), W (N, 3, 3), Ad^K (N, 3, 3)."""
    g = t.gidx[1:]
    G = t.G[g]
    W = t.W_suffix[g, 0]
    AdK = dynamics.expA(t.tau[1:], t.horizon)
    return G, W, AdK


def _terminal_states(t: Model, x0: F64, u: F64) -> F64:
    """x_j(K) = Ad_j^K x_j(0) + sum_k G_j[k] u_j[k] for all vehicles, (N+1, 3)."""
    AdK = dynamics.expA(t.tau, t.horizon)
    return np.asarray(
        np.einsum("nij,nj->ni", AdK, x0) + np.einsum("nkj,kn->nj", t.G[t.gidx], u),
        dtype=float,
    )


def _affine_terms(
    t: Model, x0: F64, u: F64, effort: str
) -> tuple[F64, F64, F64, F64]:
    """b (N, 3), sign (+1: y = b + G v, -1: y = b - G v), G (N, K, 3), W (N, 3, 3)."""
    G, W, AdK = _vehicle_arrays(t)
    xK = _terminal_states(t, x0, u)
    b = xK[:-1] - np.einsum("nij,nj->ni", AdK, x0[1:]) - t.spacing_hat
    if effort == "relative":
        b = b - np.einsum("nkj,kn->nj", G, u[:, :-1])
        sign = 1.0
    else:
        sign = -1.0
    return b, np.full(t.n_followers, sign), G, W


def best_response(
    config: PlatoonConfig,
    x0: F64,
    u: F64,
    *,
    x: F64 | None = None,
    effort: str | None = None,
    collision_avoidance: str | None = None,
    maxiter: int = 3000,
) -> BestResponse:
    """Best responses of all followers to realised inputs (module docstring).

    Args:
        config: the game (its effort and collision terms unless overridden).
        x0: (N+1, 3) initial state; u: (K, N+1) realised inputs, leader first.
        x: (K+1, N+1, 3) realised trajectory (only the running collision term uses it;
            computed from x0, u if omitted).
        maxiter: L-BFGS iterations (numerical cases).
    """
    t = model_of(config)
    effort = config.effort if effort is None else effort
    ca = config.collision_avoidance if collision_avoidance is None else collision_avoidance
    x0 = np.asarray(x0, dtype=float)
    u = np.asarray(u, dtype=float)
    K, n = t.n_steps, t.n_followers
    if x0.shape != (n + 1, 3) or u.shape != (K, n + 1):
        raise ValueError(f"x0 must be ({n + 1}, 3) and u ({K}, {n + 1}); got {x0.shape}, {u.shape}")
    dt = t.dt
    b, sign, G, W = _affine_terms(t, x0, u, effort)
    gam = W / dt
    om = t.omega
    # closed-form quadratic BR (also the start of the numerical ones)
    e = lq_terminal_error(b, gam, om)
    lam = -om[:, None] * e  # y = b + Gamma lam
    pi = om * np.einsum("nj,nj->n", b, e)

    def inputs_from_v(v: F64) -> F64:
        return np.asarray(v if effort == "absolute" else u[:, :-1] - v, dtype=float)

    # v = sign * G^T lam / dt gives y = b + Gamma lam
    v_q = sign[None, :] * np.einsum("nkj,nj->kn", G, lam) / dt
    if ca == "off":
        return BestResponse(pi=pi, u=inputs_from_v(v_q), y_terminal=e, numerical=False,
                            method="closed-form LQ", converged=np.ones(n, dtype=bool))
    converged = np.zeros(n, dtype=bool)
    v = v_q.copy()
    yT = e.copy()
    v_real = u[:, 1:] if effort == "absolute" else u[:, :-1] - u[:, 1:]
    if ca == "terminal":
        y_real = b + sign[:, None] * np.einsum("nkj,kn->nj", G, v_real)
        for i in range(n):
            sol = minimize_terminal_ca(
                b[i], gam[i], float(om[i]), float(t.mu[i]), t.epsilon,
                t.spacing_hat[i], t.safe_hat[i], y_starts=(y_real[i],),
            )
            pi[i] = sol.cost
            yT[i] = sol.y
            v[:, i] = sign[i] * (G[i] @ sol.lam) / dt
            converged[i] = sol.success
        return BestResponse(pi=pi, u=inputs_from_v(v), y_terminal=yT, numerical=True,
                            method="Newton (exact 3-D reduction)", converged=converged)
    # running collision term: K-dimensional L-BFGS
    if x is None:
        x = dynamics.integrate_zoh(x0, u, t.coeffs)
    obj = RunningObjective(t, x, u, effort)
    for i in range(n):
        runs: list[tuple[float, F64, bool]] = []
        for v0 in (v_q[:, i], v_real[:, i]):
            res = scipy.optimize.minimize(
                obj.value_grad, v0, args=(i,), jac=True, method="L-BFGS-B",
                options={"maxiter": maxiter, "gtol": 1e-10, "ftol": 1e-15, "maxcor": 30},
            )
            ok = bool(res.success) or float(np.max(np.abs(res.jac))) < 1e-7
            runs.append((float(res.fun), np.asarray(res.x, dtype=float), ok))
        pi[i], v[:, i], converged[i] = best_run(runs)
        yT[i] = obj.errors(v[:, i], i)[-1]
    return BestResponse(pi=pi, u=inputs_from_v(v), y_terminal=yT, numerical=True,
                        method="L-BFGS (K-dim, adjoint gradient)", converged=converged)


def best_run(runs: Sequence[tuple[float, F64, bool]]) -> tuple[float, F64, bool]:
    """The best of a vehicle's local searches from several starts, each run given as
    (cost J_i, decision v, converged): the run of the lowest cost (the first of equal
    costs), converged if it converged, or if a converged run reached its cost to 1e-12
    relative::

        converged = ok_best  or  any(ok_r and J_r - J_best <= 1e-12 |J_best|)

    The second case is a run that stopped at round-off (L-BFGS-B's line search fails
    once the decrease it predicts is below the cost's rounding, with a gradient a little
    above the 1e-7 that counts as converged) at the minimum another start converged to.
    """
    if not runs:
        raise ValueError("runs must hold at least one run, got none")
    f, v, ok = min(runs, key=lambda run: run[0])
    return f, v, ok or any(ok_r and f_r - f <= 1e-12 * abs(f) for f_r, _, ok_r in runs)


class RunningObjective:
    """J_i(v) with the running collision term (trapezoidal on the grid, as the env) and
    its gradient, for the decision v (K,) of vehicle i (v = u_i or xi_i)."""

    def __init__(self, t: Model, x: F64, u: F64, effort: str) -> None:
        self.t = t
        self.effort = effort
        K, n = t.n_steps, t.n_followers
        self.nfft = int(2 ** np.ceil(np.log2(2 * K)))
        Phi = t.G[:, ::-1]  # (n_g, K, 3): Phi[m] = Ad^m Bd
        self.F_phi = np.fft.rfft(Phi, n=self.nfft, axis=1)  # (n_g, F, 3)
        kk = np.arange(K + 1)
        free = np.einsum("knij,nj->kni", dynamics.expA(t.tau[None, 1:], (kk * t.dt)[:, None]),
                         x[0, 1:])  # (K+1, N, 3) Ad^k x_i(0)
        base = x[:, :-1] - free - t.spacing_hat[None]  # x_{i-1}[k] - Ad^k x_i(0) - d_hat
        if effort == "relative":
            for i in range(n):
                base[1:, i] -= self._conv(u[:, i], i)
            self.sign = 1.0
        else:
            self.sign = -1.0
        self.base = base  # (K+1, N, 3)
        self.w = game.trapezoid_weights(K, t.dt)  # (K+1,), the env's trapezoidal rule

    def _conv(self, v: F64, i: int) -> F64:
        """sum_{j<k} Phi[k-1-j] v_j for k = 1..K: (K, 3)."""
        g = int(self.t.gidx[i + 1])
        Fv = np.fft.rfft(v, n=self.nfft)
        return np.fft.irfft(self.F_phi[g] * Fv[:, None], n=self.nfft, axis=0)[: self.t.n_steps]

    def _corr(self, h: F64, i: int) -> F64:
        """sum_{m} Phi[m]^T h[j+m] for j = 0..K-1, h (K, 3)."""
        g = int(self.t.gidx[i + 1])
        Fh = np.fft.rfft(h, n=self.nfft, axis=0)
        r = np.fft.irfft(np.conj(self.F_phi[g]) * Fh, n=self.nfft, axis=0)
        return np.asarray(r[: self.t.n_steps].sum(axis=1), dtype=float)

    def errors(self, v: F64, i: int) -> F64:
        y = self.base[:, i].copy()
        y[1:] += self.sign * self._conv(v, i)
        return y

    def value_grad(self, v: F64, i: int) -> tuple[float, F64]:
        t = self.t
        y = self.errors(v, i)
        om, mu = float(t.omega[i]), float(t.mu[i])
        z = game.collision_offset(y, float(t.spacing[i] - t.safe[i]))
        # game.collision_value and, in gy, w_k grad c of game.collision_coefficients,
        # written out: |z|^2 by einsum and the weights w folded in before the factor
        # -2 mu (another order of the same sums, which the L-BFGS path depends on)
        c = 1.0 / (mu * np.einsum("kj,kj->k", z, z) + t.epsilon)
        val = game.pi_total(t.dt * float(v @ v), om * float(y[-1] @ y[-1]), float(self.w @ c))
        gy = (-2.0 * mu * (self.w * c * c))[:, None] * z  # dJ/dy_k of the running term
        gy[-1] += 2.0 * om * y[-1]
        grad = self.sign * self._corr(gy[1:], i) + 2.0 * t.dt * v
        return val, grad
