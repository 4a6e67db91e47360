r"""Numerical open-loop Nash equilibrium of the collision-avoidance platoon game.

The game is the one the env plays (``platoon_env.sim``): piecewise-constant inputs
u_{i,k} on the grid t_k = k dt, k = 0..K-1, exact zero-order-hold dynamics
``x_i(k+1) = Ad_i x_i(k) + Bd_i u_{i,k}`` (``platoon_env.dynamics.zoh``) and, for
follower i with y_i(k) = x_{i-1}(k) - x_i(k) - d_hat_i,

.. math::

    J_i(u) = dt \sum_k (u_{i,k} - a_{i,k})^2 + \omega_i |y_i(K)|^2
             + \sum_{k=0}^{K} \rho_k\, c_i(y_i(k)),
    \qquad c_i(y) = \frac{1}{\mu_i |y + \hat d_i - \hat r_i|^2 + \epsilon}

with a_i = 0 ("absolute" effort, eq. cost) or a_i = u_{i-1} ("relative" effort), and
rho = e_K (``"terminal"``, eq. cost-col), rho_k = dt w_k with trapezoid weights w_0 = w_K
= 1/2, w_k = 1 otherwise (``"running"``), or rho = 0 (``"off"``, eq. cost). The term
c_i is bounded by 1/epsilon and penalises the state y_i being near r_hat_i - d_hat_i,
i.e. (gap = r_i, relative speed 0, relative acceleration 0); f_i = c_i^2 is eq. func-f.

Structure used (predecessor following)
--------------------------------------
J_i depends only on the inputs of vehicles 0..i, so the open-loop Nash equilibrium is
obtained exactly by one forward sweep of best responses: vehicle 1 against the leader,
2 against 1's equilibrium inputs, ... Each best response is a smooth single-agent,
nonconvex problem. Writing y_i(k+1) = Ad_i y_i(k) - Bd_i u_{i,k} + delta_i(k) with
delta_i(k) = x_{i-1}(k+1) - Ad_i x_{i-1}(k) (Ad_i d_hat = d_hat) makes it a
discrete-time optimal control problem in y_i with affine dynamics.

Terminal form: an exact 3-dimensional reduction
-----------------------------------------------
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
brackets *all* its roots (plus the "hard case" z_j = 0), polishes each with Newton on
F (analytic Jacobian), checks the second-order condition on the reduced Hessian
``I + W^{1/2} nabla^2 phi W^{1/2} / 2`` and returns the stationary point of lowest cost
``J = lambda^T W lambda + omega |e|^2 + c(e)``: the certified global best response.

Running form: Newton by a Riccati recursion
-------------------------------------------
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
:func:`independent_nash_conv` measures it with an independent optimiser.

The first-order residual reported is ``max_k |dJ_i/du_{i,k}| / (2 dt)`` [m/s^2], the
violation of the stationarity equation u_i = a_i + (1/(2dt)) (...) in control units.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import scipy.optimize
import scipy.signal
from numpy.typing import NDArray

from baselines.base import PlanPolicy
from platoon_env import game
from platoon_env.config import PlatoonConfig
from platoon_env.dynamics import (
    StepCoefficients,
    integrate_zoh,
    matrix_power,
    reachability,
    zoh,
)

F64 = NDArray[np.float64]
Mode = Literal["off", "terminal", "running"]
Effort = Literal["absolute", "relative"]

__all__ = [
    "CollisionCertificate",
    "ConstrainedBestResponse",
    "CollisionNash",
    "CollisionNashError",
    "CollisionNashSolution",
    "TerminalBestResponse",
    "VehicleReport",
    "SafeNashSolution",
    "SolutionPlan",
    "best_response_lbfgs",
    "collision_free_bound",
    "first_order_residual",
    "IndependentNashConv",
    "independent_nash_conv",
    "pi_of_controls",
    "solve_collision_nash",
    "solve_safe_nash",
    "terminal_best_response",
]


class CollisionNashError(RuntimeError):
    """The numerical equilibrium could not be computed to the requested tolerance.

    ``report`` holds the per-vehicle :class:`VehicleReport` list when available.
    """

    def __init__(self, message: str, report: Sequence[VehicleReport] | None = None) -> None:
        super().__init__(message)
        self.report = tuple(report or ())


@dataclass(frozen=True)
class VehicleReport:
    """Convergence report of one follower's best response at the equilibrium.

    Attributes:
        vehicle: i (1..N).
        iterations: Newton iterations in which this vehicle's residual exceeded ``tol``
            (terminal/off: Newton iterations polishing the selected 3-dim root).
        residual: first-order residual ``max_k |dJ_i/du_{i,k}| / (2 dt)`` [m/s^2] at the
            returned equilibrium, computed from the integrated trajectory.
        gradient_inf: ``max_k |dJ_i/du_{i,k}|`` [PI units per m/s^2].
        min_curvature: second-order check, > 0 for a strict local minimum. Terminal/off:
            smallest eigenvalue of the reduced Hessian I + W^{1/2} nabla^2 phi W^{1/2}/2;
            running: min_k Q_uu,k / (2 dt) of the unregularised Riccati pivots.
        n_stationary: terminal: number of stationary points of the 3-dim problem (all
            of them, by the secular equation); running: number of distinct local minima
            reached from the starts of the global search (1 without it).
        candidate_costs: J_i at those points, ascending.
        cost_gap: second-lowest minus lowest candidate cost (inf if only one): how
            well separated the selected minimiser is.
        max_abs_u: max_k |u_{i,k}| [m/s^2].
    """

    vehicle: int
    iterations: int
    residual: float
    gradient_inf: float
    min_curvature: float
    n_stationary: int
    candidate_costs: tuple[float, ...]
    cost_gap: float
    max_abs_u: float


@dataclass(frozen=True)
class CollisionNashSolution:
    """An open-loop Nash equilibrium of the discretised game.

    Attributes:
        u: (K, N) followers' equilibrium inputs [m/s^2] on steps k0..K-1.
        u_leader: (K,) the leader's input assumed by the solver [m/s^2].
        trajectory: (K+1, N+1, 3) predicted states [m, m/s, m/s^2], leader first.
        pi: (N,) per-vehicle PI J_i on the solved horizon (``game.performance_index``).
        pi_parts: ``effort``, ``terminal``, ``collision``, ``total`` (each (N,)).
        reports: one :class:`VehicleReport` per follower.
        mode, effort: the game solved.
        iterations: outer iterations (running: block-Jacobi Newton iterations, all
            vehicles together; terminal/off: 1 sweep).
        wall_time: seconds.
    """

    u: F64
    u_leader: F64
    trajectory: F64
    pi: F64
    pi_parts: dict[str, F64]
    reports: tuple[VehicleReport, ...]
    mode: str
    effort: str
    iterations: int
    wall_time: float
    dt: float = field(default=0.0)

    @property
    def residual(self) -> float:
        """Largest first-order residual over the followers [m/s^2]."""
        return max(r.residual for r in self.reports)

    @property
    def min_gap(self) -> F64:
        """(N,) smallest predicted gap p_{i-1} - p_i over the grid [m]."""
        return np.asarray(game.gaps(self.trajectory).min(axis=0))


# ============================================================================ game data
@dataclass(frozen=True)
class _Game:
    """Everything the solver needs about one (sub-)horizon of the game (read-only)."""

    K: int  # steps in the solved horizon
    dt: float
    n: int  # followers
    Ad: F64  # (N+1, 3, 3) leader first
    Bd: F64  # (N+1, 3)
    G: F64  # (N+1, K, 3)  G[i, k] = Ad_i^{K-1-k} Bd_i
    AdK: F64  # (N+1, 3, 3)  Ad_i^K
    coeffs: Any  # StepCoefficients, (N+1,)
    x0: F64  # (N+1, 3)
    u_leader: F64  # (K,)
    spacing: F64  # (N,)
    shift: F64  # (N,)  d_i - r_i
    omega: F64  # (N,)
    mu: F64  # (N,)
    eps: float
    rho: F64  # (K+1,) weights of c(y_k) in J
    mode: str
    effort: str
    config: PlatoonConfig


def _rho(mode: str, K: int, dt: float) -> F64:
    rho = np.zeros(K + 1)
    if mode == "terminal":
        rho[K] = 1.0
    elif mode == "running":
        rho[:] = dt
        rho[0] = rho[K] = 0.5 * dt
    return rho


def _make_game(
    config: PlatoonConfig,
    mode: str,
    effort: str,
    x0: F64 | None,
    k0: int,
    leader_u: F64 | None,
) -> _Game:
    K_full = config.n_steps
    if not 0 <= k0 < K_full:
        raise ValueError(f"start step k0 must be in [0, {K_full}), got {k0}")
    K = K_full - k0
    Ad, Bd, G_full = _tables(config)
    if leader_u is None:
        lu = np.zeros(K_full) if config.leader_accel is None else np.array(config.leader_accel)
        lu = lu[k0:]
    else:
        lu = np.asarray(leader_u, dtype=float).reshape(-1)
        if lu.shape != (K,):
            raise ValueError(f"leader_u must have length K - k0 = {K}, got {lu.shape}")
    x = np.array(config.x0 if x0 is None else x0, dtype=float)
    if x.shape != (config.n_vehicles, 3):
        raise ValueError(f"x0 must have shape ({config.n_vehicles}, 3), got {x.shape}")
    if mode not in ("off", "terminal", "running"):
        raise ValueError(f"mode must be 'off', 'terminal' or 'running', got {mode!r}")
    if effort not in ("absolute", "relative"):
        raise ValueError(f"effort must be 'absolute' or 'relative', got {effort!r}")
    d = np.array(config.spacing)
    return _Game(
        K=K, dt=config.dt, n=config.n_followers, Ad=Ad, Bd=Bd,
        G=G_full[:, k0:], AdK=matrix_power(Ad, K),
        coeffs=StepCoefficients(config.dt, Ad[:, 0, 2], Ad[:, 1, 2], Ad[:, 2, 2], Bd[:, 0],
                                Bd[:, 1], Bd[:, 2]), x0=x, u_leader=lu, spacing=d,
        shift=d - np.array(config.safe_distance), omega=np.array(config.omega),
        mu=np.array(config.mu), eps=config.epsilon, rho=_rho(mode, K, config.dt),
        mode=mode, effort=effort, config=config,
    )


@functools.lru_cache(maxsize=16)
def _tables(config: PlatoonConfig) -> tuple[F64, F64, F64]:
    """Ad (N+1, 3, 3), Bd (N+1, 3) (``dynamics.zoh``, once per distinct lag) and the
    full-horizon G (N+1, K, 3) (``dynamics.reachability``); the horizon [k0, T] uses
    G[:, k0:] because G[k] = Ad^{K-1-k} Bd. Cached per config, read-only."""
    tau = np.concatenate([[config.leader_tau], np.asarray(config.tau, dtype=float)])
    uniq, inv = np.unique(tau, return_inverse=True)
    Adu, Bdu = zoh(uniq, config.dt)
    Gu = reachability(Adu, Bdu, config.n_steps)
    out = (Adu[inv], Bdu[inv], Gu[inv])
    for a in out:
        a.setflags(write=False)
    return out


def _integrate(g: _Game, u: F64) -> F64:
    """(K+1, N+1, 3) trajectory for followers' inputs u (K, N)."""
    full = np.concatenate([g.u_leader[:, None], u], axis=1)
    return integrate_zoh(g.x0, full, g.coeffs)


# ============================================================== terminal best response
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


def _c_derivs(z: F64, mu: float, eps: float) -> tuple[float, F64, F64]:
    """c, grad c, Hessian of c at y with z = y + s (3,)."""
    c = 1.0 / (mu * float(z @ z) + eps)
    grad = -2.0 * mu * c * c * z
    hess = -2.0 * mu * c * c * np.eye(3) + 8.0 * mu * mu * c**3 * np.outer(z, z)
    return c, grad, hess


def _terminal_parts(
    e: F64, W: F64, e_free: F64, omega: float, mu: float, eps: float, s: F64, ca: bool
) -> tuple[F64, F64, F64, float]:
    """F(e), its Jacobian, lambda(e) and the cost J at e (valid at stationary points)."""
    I3 = np.eye(3)
    if ca:
        c, gc, hc = _c_derivs(e + s, mu, eps)
    else:
        c, gc, hc = 0.0, np.zeros(3), np.zeros((3, 3))
    lam = omega * e + 0.5 * gc
    F = e - e_free + W @ lam
    JF = I3 + W @ (omega * I3 + 0.5 * hc)
    cost = float(lam @ W @ lam + omega * e @ e + c)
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
        # sign changes of g on the grid
        idx = np.flatnonzero(np.sign(gv[:-1]) * np.sign(gv[1:]) < 0)
        for j in idx:
            roots.append(scipy.optimize.brentq(lambda x: float(g(np.array(x))), b[j], b[j + 1],
                                               xtol=1e-15, rtol=1e-15, maxiter=200))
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

    Returns:
        :class:`TerminalBestResponse`; the stationary points are enumerated exactly by
        the secular equation (module docstring) and each polished by Newton on F.

    Raises:
        CollisionNashError: if Newton fails to reach ``tol`` on the selected root.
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
        hc = _c_derivs(e + s, mu, eps)[2] if collision else np.zeros((3, 3))
        curv = _reduced_curvature(W, 2.0 * omega * np.eye(3) + hc)
        found.append((e, cost, curv, it, res))
    if not found:
        raise CollisionNashError("terminal best response: no stationary point found")
    found.sort(key=lambda f: f[1])
    e, cost, curv, it, res = found[0]
    if res > tol * scale or curv < -1e-10:
        raise CollisionNashError(
            f"terminal best response: Newton residual {res:.3e} (tol {tol * scale:.1e}), "
            f"curvature {curv:.3e}"
        )
    _, _, lam, _ = _terminal_parts(e, W, e_free, omega, mu, eps, s, collision)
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


def _terminal_sweep(
    g: _Game, omega_scale: float = 1.0, collision: bool = True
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


# =========================================================== batched Newton (Riccati)
@dataclass(frozen=True)
class _Batch:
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


def _batch_for(
    g: _Game, idx: NDArray[np.int64], X_prev: F64, x0_own: F64, a: F64
) -> _Batch:
    """Problems of followers ``idx`` (1-based) against predecessor trajectories
    X_prev (B, K+1, 3), own initial states x0_own (B, 3) and effort offsets a (B, K)."""
    Ad, Bd = g.Ad[idx], g.Bd[idx]
    drift = X_prev[:, 1:] - np.einsum("bij,bkj->bki", Ad, X_prev[:, :-1])
    y0 = X_prev[:, 0] - x0_own
    y0[:, 0] -= g.spacing[idx - 1]
    j = idx - 1
    return _Batch(Ad, Bd, drift, y0, a, g.omega[j], g.mu[j], g.shift[j], g.rho, g.dt, g.eps)


def _rollout(b: _Batch, u: F64) -> F64:
    """y (B, K+1, 3) under inputs u (B, K): y(k+1) = Ad y(k) - Bd u_k + delta(k)."""
    K = u.shape[1]
    y = np.empty((K + 1, u.shape[0], 3, 1))  # time-major: contiguous slices in the loop
    y[0, :, :, 0] = b.y0
    off = np.ascontiguousarray(
        np.swapaxes(b.drift - b.Bd[:, None, :] * u[..., None], 0, 1)[..., None])
    for k in range(K):
        np.add(b.Ad @ y[k], off[k], out=y[k + 1])
    return np.swapaxes(y[..., 0], 0, 1)


def _cost(b: _Batch, y: F64, u: F64) -> F64:
    """J (..., B) for y (..., B, K+1, 3), u (..., B, K)."""
    z2 = (y[..., 0] + b.shift[:, None]) ** 2 + y[..., 1] ** 2 + y[..., 2] ** 2
    c = 1.0 / (b.mu[:, None] * z2 + b.eps)
    yK = y[..., -1, :]
    return np.asarray(
        b.dt * np.sum((u - b.a) ** 2, axis=-1) + b.omega * np.sum(yK * yK, axis=-1)
        + c @ b.rho
    )


def _derivs(b: _Batch, y: F64) -> tuple[F64, F64]:
    """q (B, K+1, 3) and Q (B, K+1, 3, 3): gradient and Hessian of the state costs
    rho_k c(y_k) (+ omega |y_K|^2 at k = K):
    grad c = -2 mu c^2 z,  Hess c = -2 mu c^2 I + 8 mu^2 c^3 z z^T,  z = y + s."""
    z = y.copy()
    z[..., 0] += b.shift[:, None]
    mu = b.mu[:, None]
    c = 1.0 / (mu * np.sum(z * z, axis=-1) + b.eps)  # (B, K+1)
    w1 = -2.0 * mu * c * c * b.rho  # coefficient of z in rho * grad c
    w2 = 8.0 * mu * mu * c**3 * b.rho
    q = w1[..., None] * z
    Q = w1[..., None, None] * np.eye(3) + w2[..., None, None] * z[..., :, None] * z[..., None, :]
    q[:, -1] += 2.0 * b.omega[:, None] * y[:, -1]
    Q[:, -1] += 2.0 * b.omega[:, None, None] * np.eye(3)
    return q, Q


def _gradient(b: _Batch, u: F64, q: F64) -> F64:
    """dJ/du (B, K) by the adjoint recursion lambda_K = q_K,
    lambda_k = q_k + Ad^T lambda_{k+1};  dJ/du_k = 2 dt (u_k - a_k) - Bd . lambda_{k+1}."""
    K = u.shape[1]
    lam = np.empty((K + 1, u.shape[0], 3, 1))  # time-major
    lam[K, :, :, 0] = q[:, K]
    AdT = np.ascontiguousarray(np.swapaxes(b.Ad, 1, 2))
    qq = np.ascontiguousarray(np.swapaxes(q, 0, 1)[..., None])
    for k in range(K - 1, 0, -1):
        np.add(AdT @ lam[k + 1], qq[k], out=lam[k])
    return np.asarray(
        2.0 * b.dt * (u - b.a) - np.einsum("bi,kbi->bk", b.Bd, lam[1:, :, :, 0])
    )


def _riccati(
    b: _Batch, u: F64, q: F64, Q: F64, reg: F64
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


def _forward(b: _Batch, kff: F64, Kfb: F64) -> tuple[F64, F64]:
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
    b: _Batch, u: F64, q: F64, Q: F64, reg: F64
) -> tuple[F64, F64, F64, F64]:
    """Levenberg-Marquardt Newton direction: raise reg per problem until every pivot
    is positive. Returns (du, dy, reg, min pivot / 2 dt)."""
    two_dt = 2.0 * b.dt
    reg = reg.copy()
    while True:
        kff, Kfb, Quu = _riccati(b, u, q, Q, reg)
        piv = np.min(Quu, axis=1)
        bad = piv <= 1e-10 * two_dt
        if not bad.any():
            break
        reg[bad] = np.maximum(1e-3 * two_dt, 10.0 * reg[bad])
        if np.max(reg) > 1e12:
            raise CollisionNashError("Newton: regularisation diverged (Hessian unbounded?)")
    du, dy = _forward(b, kff, Kfb)
    return du, dy, reg, piv / two_dt


def _line_search(
    b: _Batch, u: F64, y: F64, grad: F64, du: F64, dy: F64, reg: F64
) -> tuple[F64, F64]:
    """Armijo backtracking on the exact cost (y is affine in u, so y(u + a du) =
    y + a dy). Returns (new u, new reg)."""
    two_dt = 2.0 * b.dt
    J0 = _cost(b, y, u)
    slope = np.einsum("bk,bk->b", grad, du)
    J1 = _cost(b, y + dy, u + du)
    alpha = np.where(J1 <= J0 + 1e-4 * slope, 1.0, 0.0)
    tiny = np.abs(slope) <= 1e-13 * (1.0 + np.abs(J0))
    alpha[tiny] = 1.0  # round-off level: the full Newton step
    todo = np.flatnonzero(alpha == 0.0)
    if todo.size:
        A = _ALPHAS[1:, None]
        sub = _Batch(b.Ad[todo], b.Bd[todo], b.drift[todo], b.y0[todo], b.a[todo],
                     b.omega[todo], b.mu[todo], b.shift[todo], b.rho, b.dt, b.eps)
        Ja = _cost(sub, y[todo][None] + A[..., None, None] * dy[todo][None],
                   u[todo][None] + A[..., None] * du[todo][None])
        ok = Ja <= J0[todo] + 1e-4 * A * slope[todo]
        for jj, j in enumerate(todo):
            hits = np.flatnonzero(ok[:, jj])
            if hits.size:
                alpha[j] = _ALPHAS[1 + hits[0]]
    reg = np.where(alpha == 1.0, reg / 10.0, np.where(alpha == 0.0, reg * 10 + two_dt, reg))
    reg[reg < 1e-9 * two_dt] = 0.0
    return u + alpha[:, None] * du, reg


def _newton_br(
    b: _Batch, u0: F64, tol: float, max_iter: int
) -> tuple[F64, F64, F64, int]:
    """Newton on B fixed single-vehicle problems: (u, residual, curvature, iterations)."""
    u = u0.copy()
    reg = np.zeros(u.shape[0])
    two_dt = 2.0 * b.dt
    for it in range(max_iter + 1):
        y = _rollout(b, u)
        q, Q = _derivs(b, y)
        grad = _gradient(b, u, q)
        res = np.max(np.abs(grad), axis=1) / two_dt
        if np.all(res <= tol) or it == max_iter:
            _, _, Quu = _riccati(b, u, q, Q, np.zeros(u.shape[0]))
            return u, res, np.min(Quu, axis=1) / two_dt, it
        du, dy, reg, _ = _direction(b, u, q, Q, reg)
        u, reg = _line_search(b, u, y, grad, du, dy, reg)
    raise AssertionError("unreachable")


# ============================================================================= solver
def _predecessor_data(g: _Game, u: F64, X: F64) -> _Batch:
    idx = np.arange(1, g.n + 1)
    X_prev = np.swapaxes(X[:, :-1], 0, 1)  # (N, K+1, 3)
    full = np.concatenate([g.u_leader[:, None], u], axis=1)
    a = full[:, :-1].T.copy() if g.effort == "relative" else np.zeros((g.n, g.K))
    return _batch_for(g, idx, X_prev, X[0, 1:], a)


def _single(g: _Game, i: int, u: F64, X: F64, n_rep: int) -> _Batch:
    """Vehicle i's problem against the current predecessor, replicated n_rep times."""
    idx = np.full(n_rep, i)
    X_prev = np.broadcast_to(X[:, i - 1], (n_rep, g.K + 1, 3)).copy()
    full = np.concatenate([g.u_leader[:, None], u], axis=1)
    a_row = full[:, i - 1] if g.effort == "relative" else np.zeros(g.K)
    a = np.broadcast_to(a_row, (n_rep, g.K)).copy()
    return _batch_for(g, idx, X_prev, np.broadcast_to(X[0, i], (n_rep, 3)).copy(), a)


def _jacobi(
    g: _Game, u: F64, tol: float, max_iter: int, first: int = 1
) -> tuple[F64, F64, NDArray[np.int64], int]:
    """Block-Jacobi Newton on the triangular system of first-order conditions: every
    vehicle takes a Newton step against its predecessor's current inputs.

    Vehicles < ``first`` are held fixed. Returns (u, residual (N,), per-vehicle
    iteration counts, outer iterations).
    """
    u = u.copy()
    reg = np.zeros(g.n)
    iters = np.zeros(g.n, dtype=np.int64)
    two_dt = 2.0 * g.dt
    frozen = np.arange(1, g.n + 1) < first
    for it in range(max_iter + 1):
        X = _integrate(g, u)
        b = _predecessor_data(g, u, X)
        y = _errors(g, X)
        q, Q = _derivs(b, y)
        uT = u.T.copy()
        grad = _gradient(b, uT, q)
        res = np.max(np.abs(grad), axis=1) / two_dt
        active = (res > tol) & ~frozen
        if not active.any() or it == max_iter:
            return u, res, iters, it
        iters += active
        du, dy, reg, _ = _direction(b, uT, q, Q, reg)
        unew, reg = _line_search(b, uT, y, grad, du, dy, reg)
        unew[frozen] = uT[frozen]
        u = unew.T.copy()
    raise AssertionError("unreachable")


def _errors(g: _Game, X: F64) -> F64:
    """y (N, K+1, 3) of a trajectory X (K+1, N+1, 3)."""
    y = np.swapaxes(X[:, :-1] - X[:, 1:], 0, 1).copy()
    y[..., 0] -= g.spacing[:, None]
    return y


def _global_sweep(
    g: _Game, u: F64, tol: float, max_iter: int
) -> tuple[F64, list[tuple[int, tuple[float, ...]]]]:
    """Forward sweep: re-solve each best response from several starts; keep the best."""
    found: list[tuple[int, tuple[float, ...]]] = []
    for i in range(1, g.n + 1):
        X = _integrate(g, u)
        starts = [u[:, i - 1]]
        for collision, scale in ((False, 1.0), (True, 1.0), (False, 0.1), (False, 10.0)):
            ut, _ = _terminal_sweep_vehicle(g, i, u, X, scale, collision)
            starts.append(ut)
        full = np.concatenate([g.u_leader[:, None], u], axis=1)
        starts.append(full[:, i - 1] if g.effort == "relative" else np.zeros(g.K))
        # the other side of the bump: the best quadratic plan that never collides
        starts.append(_collision_free_start(g.config, i, X, full, g.mode, g.effort))
        b = _single(g, i, u, X, len(starts))
        U, res, curv, _ = _newton_br(b, np.array(starts), tol, max_iter)
        J = _cost(b, _rollout(b, U), U)
        ok = (res <= tol) & (curv > 0)
        if not ok[0]:
            ok[0] = True  # the current iterate always competes
        costs = np.where(ok, J, np.inf)
        distinct: list[float] = []
        for j in np.argsort(costs):
            if np.isfinite(costs[j]) and all(
                abs(costs[j] - c0) > 1e-9 * (1 + abs(c0)) for c0 in distinct
            ):
                distinct.append(float(costs[j]))
        found.append((i, tuple(distinct)))
        best = int(np.argmin(costs))
        if costs[best] < costs[0] - 1e-10 * (1.0 + abs(costs[0])):
            u = u.copy()
            u[:, i - 1] = U[best]
            if i < g.n:
                u, _, _, _ = _jacobi(g, u, tol, max_iter, first=i + 1)
    return u, found


def _terminal_sweep_vehicle(
    g: _Game, i: int, u: F64, X: F64, omega_scale: float, collision: bool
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


def _residuals(g: _Game, u: F64) -> tuple[F64, F64, F64]:
    """Residual (N,), gradient inf-norm (N,), min unregularised pivot / 2dt (N,)."""
    X = _integrate(g, u)
    b = _predecessor_data(g, u, X)
    q, Q = _derivs(b, _errors(g, X))
    uT = u.T.copy()
    gi = np.max(np.abs(_gradient(b, uT, q)), axis=1)
    _, _, Quu = _riccati(b, uT, q, Q, np.zeros(g.n))
    return gi / (2.0 * g.dt), gi, np.min(Quu, axis=1) / (2.0 * g.dt)


def solve_collision_nash(
    config: PlatoonConfig,
    *,
    mode: Mode | None = None,
    effort: Effort | None = None,
    x0: F64 | None = None,
    k0: int = 0,
    leader_u: F64 | None = None,
    warm_start: F64 | None = None,
    global_search: bool = True,
    tol: float = 1e-9,
    max_iter: int = 200,
) -> CollisionNashSolution:
    """The open-loop Nash equilibrium of the discretised collision-avoidance game.

    Args:
        config: the scenario. Its ``tau``, ``leader_tau``, weights, grid and (unless
            given) ``initial_state``, ``leader_accel``, ``effort`` and
            ``collision_avoidance`` define the game.
        mode: ``"terminal"`` (eq. cost-col), ``"running"`` (the term integrated with the
            env's trapezoidal rule) or ``"off"`` (eq. cost: the quadratic game, solved in
            closed form). Default ``config.collision_avoidance``.
        effort: ``"absolute"`` or ``"relative"``. Default ``config.effort``.
        x0: (N+1, 3) state at step k0 [m, m/s, m/s^2]; default ``config.x0``.
        k0: first step of the solved horizon (receding horizon: the game on
            [k0 dt, T] from x0).
        leader_u: (K - k0,) leader inputs assumed; default ``config.leader_accel[k0:]``
            (0 for the constant-velocity leader).
        warm_start: (K - k0, N) initial inputs of the running-form Newton; default the
            quadratic game's equilibrium.
        global_search: running form: multi-start forward sweep (module docstring).
        tol: first-order residual tolerance [m/s^2].
        max_iter: Newton iteration limit.

    Returns:
        :class:`CollisionNashSolution`.

    Raises:
        CollisionNashError: when the residual does not reach ``tol`` (the message and
            ``.report`` give the per-vehicle residuals), when a best response is not a
            strict local minimum, or when an input leaves the action box ``u_max``.
    """
    t_start = time.perf_counter()
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    g = _make_game(config, mode_, effort_, x0, k0, leader_u)
    counts = [0] * g.n
    candidates: list[tuple[float, ...]] = [()] * g.n
    if mode_ in ("off", "terminal"):
        u, brs = _terminal_sweep(g, collision=(mode_ == "terminal"))
        counts = [br.newton_iterations for br in brs]
        candidates = [tuple(c for _, c, _ in br.stationary) for br in brs]
        outer = 1
    else:
        u = _terminal_sweep(g, collision=False)[0] if warm_start is None else np.array(
            warm_start, dtype=float)
        if u.shape != (g.K, g.n):
            raise ValueError(f"warm_start must have shape ({g.K}, {g.n}), got {u.shape}")
        u, _, it_v, outer = _jacobi(g, u, tol, max_iter)
        counts = [int(c) for c in it_v]
        candidates = [()] * g.n
        if global_search:
            u, found = _global_sweep(g, u, tol, max_iter)
            for i, costs in found:
                candidates[i - 1] = costs
    res, gi, curv_run = _residuals(g, u)
    reports = []
    for i in range(g.n):
        if mode_ in ("off", "terminal"):
            curv = brs[i].min_curvature
        else:
            curv = float(curv_run[i])
        cands = candidates[i] if candidates[i] else (float("nan"),)
        gap = cands[1] - cands[0] if len(cands) > 1 else float("inf")
        reports.append(VehicleReport(
            vehicle=i + 1, iterations=counts[i], residual=float(res[i]),
            gradient_inf=float(gi[i]), min_curvature=float(curv),
            n_stationary=len(candidates[i]) if candidates[i] else 1,
            candidate_costs=cands, cost_gap=float(gap),
            max_abs_u=float(np.max(np.abs(u[:, i]))),
        ))
    bad = [r for r in reports if not r.residual <= tol or not r.min_curvature > 0]
    if bad:
        worst = max(bad, key=lambda r: r.residual)
        raise CollisionNashError(
            f"collision Nash ({mode_}, {effort_}) did not converge: vehicle "
            f"{worst.vehicle} residual {worst.residual:.3e} > tol {tol:.1e} or curvature "
            f"{worst.min_curvature:.3e} <= 0 after {outer} iterations", reports,
        )
    if np.max(np.abs(u)) > config.u_max:
        raise CollisionNashError(
            f"equilibrium input {np.max(np.abs(u)):.3g} m/s^2 leaves the action box "
            f"u_max = {config.u_max}", reports,
        )
    X = _integrate(g, u)
    parts = pi_of_controls(config, X, u, g.u_leader, mode_, effort_)
    return CollisionNashSolution(
        u=u, u_leader=g.u_leader.copy(), trajectory=X, pi=parts["total"], pi_parts=parts,
        reports=tuple(reports), mode=mode_, effort=effort_, iterations=outer,
        wall_time=time.perf_counter() - t_start, dt=g.dt,
    )


def first_order_residual(
    config: PlatoonConfig,
    x0: F64,
    u_full: F64,
    *,
    mode: str | None = None,
    effort: str | None = None,
) -> F64:
    """First-order residual (N,) ``max_k |dJ_i/du_{i,k}| / (2 dt)`` [m/s^2] of any
    realised joint input sequence u_full (K, N+1) (leader first) from x0 (N+1, 3): how
    far each vehicle is from stationarity of its PI given the others' inputs (0 at an
    equilibrium; the same measure the solver reports)."""
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    u_full = np.asarray(u_full, dtype=float)
    g = _make_game(config, mode_, effort_, np.asarray(x0, dtype=float), 0, u_full[:, 0])
    return _residuals(g, np.ascontiguousarray(u_full[:, 1:]))[0]


def pi_of_controls(
    config: PlatoonConfig, X: F64, u: F64, u_leader: F64, mode: str, effort: str
) -> dict[str, F64]:
    """PI components (N,) of a trajectory X (K+1, N+1, 3) under followers' inputs
    u (K, N), by the env's reference evaluator ``game.performance_index``."""
    full = np.concatenate([np.asarray(u_leader)[:, None], u], axis=1)
    return game.performance_index(
        X, full, dt=config.dt, spacing=config.spacing, safe=config.safe_distance,
        omega=config.omega, mu=config.mu, epsilon=config.epsilon, effort=effort,
        collision_avoidance=mode,
    )


# ============================================== independent best response and NashConv
def _impulse(Ad: F64, Bd: F64, K: int) -> F64:
    """h (K, 3), h[m] = Ad^m Bd (independent of ``reachability``)."""
    h = np.empty((K, 3))
    v = Bd.copy()
    for m in range(K):
        h[m] = v
        v = Ad @ v
    return h


_FFT_MIN = 128  # longer horizons convolve by FFT


@dataclass(frozen=True)
class _ConvProblem:
    """Vehicle i's PI as a function of its inputs alone, by convolution:
    y(k) = y_free(k) - sum_{j<k} h[k-1-j] u_j."""

    h: F64  # (K, 3)
    y_free: F64  # (K+1, 3)
    a: F64  # (K,)
    omega: float
    mu: float
    shift: float
    eps: float
    rho: F64  # (K+1,)
    dt: float

    def y(self, u: F64) -> F64:
        K = u.size
        if K > _FFT_MIN:
            conv = scipy.signal.fftconvolve(self.h, u[:, None], axes=0)[:K]
        else:
            conv = np.stack([np.convolve(self.h[:, c], u)[:K] for c in range(3)], axis=1)
        y = self.y_free.copy()
        y[1:] -= conv
        return y

    def cost_grad(self, u: F64) -> tuple[float, F64]:
        y = self.y(u)
        z = y.copy()
        z[:, 0] += self.shift
        c = 1.0 / (self.mu * np.sum(z * z, axis=1) + self.eps)
        J = self.dt * float(np.sum((u - self.a) ** 2)) + self.omega * float(y[-1] @ y[-1]) \
            + float(self.rho @ c)
        gy = (-2.0 * self.mu * c * c * self.rho)[:, None] * z  # dJ/dy (K+1, 3)
        gy[-1] += 2.0 * self.omega * y[-1]
        K = u.size
        # dJ/du_j = -sum_{k>j} h[k-1-j] . gy[k]  (a correlation)
        if K > _FFT_MIN:
            corr = scipy.signal.fftconvolve(gy[1:], self.h[::-1], axes=0)[K - 1:2 * K - 1].sum(1)
        else:
            corr = sum(np.correlate(gy[1:, c], self.h[:, c], mode="full")[K - 1:]
                       for c in range(3))
        grad = 2.0 * self.dt * (u - self.a) - np.asarray(corr)
        return J, grad


def _conv_problem(
    config: PlatoonConfig, i: int, X: F64, u_full: F64, mode: str, effort: str
) -> _ConvProblem:
    """Vehicle i's problem given the realised trajectory X (K+1, N+1, 3) and inputs
    u_full (K, N+1) of everybody (leader first)."""
    K = u_full.shape[0]
    tau = np.concatenate([[config.leader_tau], np.asarray(config.tau, dtype=float)])
    Ad, Bd = zoh(tau[i], config.dt)
    own_free = np.empty((K + 1, 3))
    v = X[0, i].copy()
    for k in range(K + 1):
        own_free[k] = v
        v = Ad @ v
    y_free = X[:, i - 1] - own_free
    y_free[:, 0] -= config.spacing[i - 1]  # type: ignore[index]
    a = u_full[:, i - 1] if effort == "relative" else np.zeros(K)
    return _ConvProblem(
        h=_impulse(Ad, Bd, K), y_free=y_free, a=a, omega=float(config.omega[i - 1]),  # type: ignore[index]
        mu=float(config.mu[i - 1]), eps=config.epsilon,  # type: ignore[index]
        shift=float(config.spacing[i - 1] - config.safe_distance[i - 1]),  # type: ignore[index]
        rho=_rho(mode, K, config.dt), dt=config.dt,
    )


def best_response_lbfgs(
    config: PlatoonConfig,
    i: int,
    X: F64,
    u_full: F64,
    *,
    mode: str | None = None,
    effort: str | None = None,
    starts: Sequence[F64] = (),
    n_random: int = 2,
    seed: int = 0,
) -> tuple[float, F64]:
    """Independent best response of follower i by L-BFGS-B on its K inputs.

    Uses a convolution form of the dynamics and an adjoint-by-correlation gradient (no
    code shared with the Riccati-Newton solver), within the action box [-u_max, u_max].
    Starts: the realised inputs, zero, a = u_{i-1}, the minimiser of the quadratic part
    over the collision-free inputs (the other side of the collision bump), ``starts``
    and ``n_random`` random draws. Returns the lowest (J_i, u_i) found.
    """
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    prob = _conv_problem(config, i, X, u_full, mode_, effort_)
    K = u_full.shape[0]
    rng = np.random.default_rng(seed)
    x_starts = [u_full[:, i], np.zeros(K), prob.a,
                _collision_free_start(config, i, X, u_full, mode_, effort_),
                *[np.asarray(s) for s in starts]]
    x_starts += [u_full[:, i] + rng.normal(0.0, 1.0, K) for _ in range(n_random)]
    bounds = [(-config.u_max, config.u_max)] * K
    best = (np.inf, x_starts[0])
    for x in x_starts:
        res = scipy.optimize.minimize(
            prob.cost_grad, np.clip(x, -config.u_max, config.u_max), jac=True,
            method="L-BFGS-B", bounds=bounds,
            options={"maxiter": 20000, "maxfun": 40000, "ftol": 1e-16, "gtol": 1e-13,
                     "maxcor": 30},
        )
        if res.fun < best[0]:
            best = (float(res.fun), np.asarray(res.x))
    return best


@dataclass(frozen=True)
class IndependentNashConv:
    """Per-vehicle exploitability of a joint input sequence (numerical, L-BFGS-B).

    gains[i] = J_i(realised) - J_i(best response); ``nash_conv`` sums them clipped
    at 0; ``relative`` = nash_conv / sum_i |J_i|.
    """

    pi: F64  # (N,)
    best_response_pi: F64  # (N,)
    gains: F64  # (N,) unclipped
    nash_conv: float
    relative: float


def independent_nash_conv(
    config: PlatoonConfig,
    X: F64,
    u_full: F64,
    *,
    mode: str | None = None,
    effort: str | None = None,
    starts: Sequence[Sequence[F64]] = (),
    n_random: int = 2,
    seed: int = 0,
) -> IndependentNashConv:
    """NashConv of a realised joint input sequence u_full (K, N+1) with trajectory X.

    For each follower i the others' inputs are held at their realised values and
    :func:`best_response_lbfgs` computes i's best response numerically; J_i depends on
    vehicles 0..i only (predecessor following), so this is exact up to the optimiser.
    ``starts[i-1]`` are extra starts for vehicle i.
    """
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    n = config.n_followers
    pi = np.empty(n)
    br = np.empty(n)
    for i in range(1, n + 1):
        prob = _conv_problem(config, i, X, u_full, mode_, effort_)
        pi[i - 1] = prob.cost_grad(u_full[:, i])[0]
        extra = list(starts[i - 1]) if len(starts) >= i else []
        br[i - 1] = best_response_lbfgs(
            config, i, X, u_full, mode=mode_, effort=effort_, starts=extra,
            n_random=n_random, seed=seed + i,
        )[0]
    gains = pi - br
    nc = float(np.sum(np.maximum(gains, 0.0)))
    return IndependentNashConv(pi, br, gains, nc, nc / float(np.sum(np.abs(pi))))


# ============================================================================ policies
@dataclass(frozen=True, eq=False)
class SolutionPlan:
    """A :class:`CollisionNashSolution` made at step k0, in the plan interface of
    :class:`baselines.base.PlanPolicy` (inputs, input_table, trajectory, effort,
    terminal_error)."""

    solution: CollisionNashSolution | SafeNashSolution
    k0: int
    spacing: F64  # (N,) [m]

    def inputs(self, k: int) -> F64:
        """Followers' inputs (N,) [m/s^2] on step k (k0 <= k < K)."""
        return np.asarray(self.solution.u[k - self.k0], dtype=float)

    def input_table(self) -> F64:
        """(K - k0, N+1) inputs, leader first."""
        return np.concatenate([self.solution.u_leader[:, None], self.solution.u], axis=1)

    def trajectory(self) -> F64:
        """(K - k0 + 1, N+1, 3) predicted states."""
        return self.solution.trajectory

    def terminal_error(self) -> F64:
        """(N, 3) predicted y_i(K)."""
        return np.asarray(game.errors(self.solution.trajectory[-1], self.spacing), dtype=float)

    def effort(self, mode: str) -> F64:
        """(N,) predicted effort term dt sum_k effort_i[k] under ``mode``."""
        rate = game.effort_rate(self.input_table(), mode)
        return np.asarray(self.solution.dt * rate.sum(axis=0), dtype=float)


class CollisionNash(PlanPolicy):
    """The numerical open-loop Nash equilibrium of the collision-avoidance game as a
    baseline policy (:class:`baselines.base.PlanPolicy` interface).

    Open loop (default): solved once at ``reset`` from the env's state.
    Receding horizon (``resolve_every=k``): re-solved every k steps from the current
    state on the shrinking horizon [t_k, T], warm-started from the previous plan. In the
    nominal game (no noise, leader as assumed) an open-loop Nash equilibrium is
    time-consistent along its own path, so the two coincide to solver tolerance; they
    differ when the state leaves the predicted path (noise, a leader the plan did not
    know: ``know_leader=False``).

    Args:
        config: the scenario.
        mode: ``"terminal"``, ``"running"`` or ``"off"``; default
            ``config.collision_avoidance`` (``"terminal"`` if that is ``"off"``).
        effort: ``"absolute"`` / ``"relative"``; default ``config.effort``.
        know_leader: plan with ``config.leader_accel`` (default) or with u_0 = 0 from
            the current leader state (the paper's constant-velocity assumption).
        global_search: multi-start sweep of the running form at reset (re-solves only
            continue the previous local equilibrium unless ``resolve_global``).
        safe: play the collision-free equilibrium of :func:`solve_safe_nash` (the same
            PI with each follower's hard constraint gap >= r_i) instead.
        tol: first-order residual tolerance [m/s^2].
        resolve_every, precise: see :class:`baselines.base.BaselinePolicy`.

    After ``reset``: ``solutions`` (every solve of the episode, with its convergence
    report and run time) and ``solution`` (the one made at reset).
    """

    def __init__(
        self,
        config: PlatoonConfig,
        *,
        mode: str | None = None,
        effort: str | None = None,
        know_leader: bool = True,
        global_search: bool = True,
        resolve_global: bool = False,
        safe: bool = False,
        tol: float = 1e-9,
        resolve_every: int | None = None,
        precise: bool = False,
    ) -> None:
        if mode is None:
            mode = "terminal" if config.collision_avoidance == "off" else config.collision_avoidance
        effort = config.effort if effort is None else effort
        if mode not in ("off", "terminal", "running"):
            raise ValueError(f"mode must be 'off', 'terminal' or 'running', got {mode!r}")
        if effort not in ("absolute", "relative"):
            raise ValueError(f"effort must be 'absolute' or 'relative', got {effort!r}")
        self.mode: str = mode
        self.effort: str = effort
        self.know_leader = bool(know_leader)
        self.global_search = bool(global_search)
        self.resolve_global = bool(resolve_global)
        self.safe = bool(safe)
        self.tol = float(tol)
        self.name = (f"collision_nash_{mode}_{effort}" + ("_safe" if safe else "")
                     + ("" if know_leader else "_cv"))
        super().__init__(config, resolve_every=resolve_every, precise=precise)
        self.solutions: list[CollisionNashSolution | SafeNashSolution] = []

    def _solve(self, x: F64, k: int, *, initial: bool) -> None:
        if initial:
            self.solutions = []
            self._plan = None
        super()._solve(x, k, initial=initial)

    def _make_plan(self, x: F64, k: int) -> SolutionPlan:
        K = self.config.n_steps
        leader_u = None if self.know_leader else np.zeros(K - k)
        warm = None
        prev = self._plan
        if self.mode == "running" and isinstance(prev, SolutionPlan) and k >= prev.k0:
            warm = prev.solution.u[k - prev.k0:]
        first = not self.solutions
        sol: CollisionNashSolution | SafeNashSolution
        if self.safe:
            sol = solve_safe_nash(self.config, mode=self.mode, effort=self.effort,  # type: ignore[arg-type]
                                  x0=x, k0=k, leader_u=leader_u, tol=self.tol)
        else:
            sol = solve_collision_nash(
                self.config, mode=self.mode, effort=self.effort, x0=x, k0=k,  # type: ignore[arg-type]
                leader_u=leader_u, warm_start=warm, tol=self.tol,
                global_search=self.global_search and (first or self.resolve_global),
            )
        self.solutions.append(sol)
        return SolutionPlan(sol, k, np.array(self.config.spacing, dtype=float))

    @property
    def solution(self) -> CollisionNashSolution | SafeNashSolution:
        """The equilibrium solved at reset."""
        if not self.solutions:
            raise RuntimeError(f"{self.name}: call reset() first")
        return self.solutions[0]

    @property
    def solve_time(self) -> float:
        """Total solver wall time of the episode so far [s]."""
        return float(sum(s.wall_time for s in self.solutions))

    @property
    def max_residual(self) -> float:
        """Largest first-order residual over every solve of the episode [m/s^2]."""
        return max(s.residual for s in self.solutions)


# ================================================= can any best response avoid the collision?
@dataclass(frozen=True)
class CollisionCertificate:
    """Whether follower i could avoid a collision, and at what cost, given the others'
    realised inputs (module docstring of :func:`collision_free_bound`).

    Attributes:
        vehicle: i.
        pi: J_i of the realised inputs (the equilibrium's, when certifying one).
        lower_bound: a rigorous lower bound on J_i over every input sequence inside the
            action box with every sampled gap p_{i-1}(k) - p_i(k) >= r_i (k = 1..K);
            +inf when that set is empty (the collision cannot be avoided at all).
        upper_bound: J_i of the best collision-free sequence found (a local minimum of
            the constrained problem; nan if none was found).
        certified: lower_bound > pi: every collision-free response costs more, so i's
            best response collides.
        collides: the realised gaps of i go below r_i.
    """

    vehicle: int
    pi: float
    lower_bound: float
    upper_bound: float
    certified: bool
    collides: bool


def collision_free_bound(
    config: PlatoonConfig,
    i: int,
    X: F64,
    u_full: F64,
    *,
    mode: str | None = None,
    effort: str | None = None,
) -> CollisionCertificate:
    r"""Lower-bound the cost of every collision-free response of follower i.

    With the others' inputs fixed (u_full (K, N+1), trajectory X (K+1, N+1, 3)), i's
    gaps are affine in u_i: gap_k = y_free,p(k) + d_i - (S_k u_i)_p, and so is y_i(K).
    Dropping the collision term (c >= 0) leaves the strictly convex quadratic
    J_q(u) = dt |u - a|^2 + omega |y_K|^2 = u^T H u / 2 + c^T u + const with
    H = 2 dt I + 2 omega G G^T. Over the polyhedron P = {A u <= b} (gaps >= r_i and
    |u_k| <= u_max), weak duality gives for every lambda >= 0

    .. math::

        \min_{u \in P} J_i(u) \ge \min_{u \in P} J_q(u) \ge
        g(\lambda) = const - \tfrac12 (c + A^T\lambda)^T H^{-1} (c + A^T\lambda)
                     - \lambda^T b,

    with H^{-1} by Woodbury (H is 2 dt I plus rank 3). g is maximised over lambda >= 0 by
    L-BFGS-B; its value at the returned lambda is the (rigorous) ``lower_bound``. If it
    exceeds J_i(realised), no collision-free response can match the realised one: a
    rational vehicle under this PI prefers the collision. ``upper_bound`` is a
    constrained local minimum of the full J_i (SLSQP from the dual's primal point).
    """
    cbr = _constrained_best_response(config, i, X, u_full, mode=mode, effort=effort)
    r = float(config.safe_distance[i - 1])  # type: ignore[index]
    collides = bool(np.any(X[:, i - 1, 0] - X[:, i, 0] < r))
    return CollisionCertificate(
        vehicle=i, pi=cbr.pi_realised, lower_bound=cbr.lower_bound, upper_bound=cbr.cost,
        certified=bool(cbr.lower_bound > cbr.pi_realised), collides=collides,
    )


@dataclass(frozen=True)
class ConstrainedBestResponse:
    """Follower i's best collision-free response (every sampled gap >= r_i, inputs in
    the box) to the others' inputs: see :func:`collision_free_bound`.

    Attributes:
        u: (K,) the best collision-free inputs found (nan if none).
        cost: J_i(u) (nan if none found).
        lower_bound: rigorous lower bound on J_i over the collision-free set (+inf: the
            set is empty).
        kkt_residual: max_k |grad J_i + A_act^T lambda|_k / (2 dt) with lambda >= 0 the
            best multipliers of the active constraints (non-negative least squares).
        n_active: number of active gap / box constraints.
        pi_realised: J_i of the realised inputs.
    """

    u: F64
    cost: float
    lower_bound: float
    kkt_residual: float
    n_active: int
    pi_realised: float


class _CollisionFreeQP:
    """The convex part of vehicle i's problem over its collision-free inputs:
    min J_q(u) = u^T H u / 2 + c^T u + const s.t. A u <= b, with H = 2 dt I + 2 omega G G^T
    (H^{-1} by Woodbury), gaps gap_k = y_free,p(k) + d - (S_k u)_p >= r_min and, with
    ``box``, |u_k| <= u_max. Solved through its dual (L-BFGS-B over lambda >= 0)."""

    def __init__(self, prob: _ConvProblem, d: float, r_min: float, u_max: float,
                 box: bool) -> None:
        K = prob.a.size
        dt, om = prob.dt, prob.omega
        h = prob.h
        idx = np.arange(K)[:, None] - np.arange(K)[None, :]
        self.Sp = np.where(idx >= 0, h[np.clip(idx, 0, None), 0], 0.0)  # S[k-1, j]
        self.Gm = h[::-1]  # (K, 3): G[j] = h[K-1-j]
        self.yKf = prob.y_free[-1]
        gap_b = prob.y_free[1:, 0] + d - r_min
        if box:
            self.A = np.vstack([self.Sp, np.eye(K), -np.eye(K)])
            self.b = np.concatenate([gap_b, np.full(2 * K, u_max)])
        else:
            self.A, self.b = self.Sp, gap_b
        self.c = -2.0 * dt * prob.a - 2.0 * om * (self.Gm @ self.yKf)
        self.const = dt * float(prob.a @ prob.a) + om * float(self.yKf @ self.yKf)
        self.M = np.linalg.inv(dt / om * np.eye(3) + self.Gm.T @ self.Gm)
        self.dt = dt

    def Hinv(self, v: F64) -> F64:
        return np.asarray((v - self.Gm @ (self.M @ (self.Gm.T @ v))) / (2.0 * self.dt))

    # matrix-vector products by einsum: numpy's own loop, not a multithreaded BLAS gemv,
    # which on a busy machine can be ~100x slower for these sizes
    def primal(self, lam: F64) -> F64:
        """argmin_u of the Lagrangian at lam."""
        return -self.Hinv(self.c + np.einsum("mk,m->k", self.A, lam))

    def neg_dual(self, lam: F64) -> tuple[float, F64]:
        w = self.c + np.einsum("mk,m->k", self.A, lam)
        Hw = self.Hinv(w)
        val = self.const - 0.5 * float(w @ Hw) - float(lam @ self.b)
        return -val, np.einsum("mk,k->m", self.A, Hw) + self.b

    def solve(self, maxiter: int = 20000, gtol: float = 1e-12) -> tuple[F64, float]:
        """(lambda >= 0, dual value): a rigorous lower bound on min J_q over the set
        (+inf when the dual is unbounded, i.e. the set is empty), for any maxiter."""
        m = self.A.shape[0]
        res = scipy.optimize.minimize(
            self.neg_dual, np.zeros(m), jac=True, method="L-BFGS-B",
            bounds=[(0.0, None)] * m,
            options={"maxiter": maxiter, "maxfun": 2 * maxiter, "ftol": 1e-15, "gtol": gtol},
        )
        lam = np.maximum(res.x, 0.0)
        lb = -float(self.neg_dual(lam)[0])
        if not np.isfinite(lb) or lb > 1e12:
            lb = float("inf")
        return lam, lb


def _collision_free_start(
    config: PlatoonConfig, i: int, X: F64, u_full: F64, mode: str, effort: str
) -> F64:
    """A start on the collision-free side of the bump: the minimiser of the quadratic
    part of J_i over the inputs that keep every gap >= r_i (no box)."""
    prob = _conv_problem(config, i, X, u_full, mode, effort)
    qp = _CollisionFreeQP(prob, float(config.spacing[i - 1]),  # type: ignore[index]
                          float(config.safe_distance[i - 1]), config.u_max,  # type: ignore[index]
                          box=False)
    lam, lb = qp.solve(maxiter=200, gtol=1e-7)  # a start: the basin matters, not digits
    return qp.primal(lam) if np.isfinite(lb) else np.asarray(u_full[:, i], dtype=float)


def _constrained_best_response(
    config: PlatoonConfig,
    i: int,
    X: F64,
    u_full: F64,
    *,
    mode: str | None = None,
    effort: str | None = None,
    starts: Sequence[F64] = (),
    margin: float = 0.0,
) -> ConstrainedBestResponse:
    """Best collision-free response of follower i and the bound of
    :func:`collision_free_bound` (``starts``: extra SLSQP starts; constraint
    gap >= r_i + ``margin``)."""
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    prob = _conv_problem(config, i, X, u_full, mode_, effort_)
    K = u_full.shape[0]
    dt, om = config.dt, prob.omega
    d = float(config.spacing[i - 1])  # type: ignore[index]
    r = float(config.safe_distance[i - 1])  # type: ignore[index]
    pi = prob.cost_grad(u_full[:, i])[0]
    qp = _CollisionFreeQP(prob, d, r + margin, config.u_max, box=True)
    Sp, Gm, yKf, A, b = qp.Sp, qp.Gm, qp.yKf, qp.A, qp.b
    lam_qp, lb = qp.solve()
    starts = [np.clip(qp.primal(lam_qp), -config.u_max, config.u_max),
              *[np.clip(np.asarray(s0, dtype=float), -config.u_max, config.u_max)
                for s0 in starts]]
    if mode_ == "terminal" and np.isfinite(lb):
        # Lagrangian relaxation of the full (nonconvex) J: its inner minimum is a
        # terminal-form best response with a shifted effort offset, solved globally.
        W = Gm.T @ Gm / dt

        def neg_lagr(lam: F64) -> tuple[float, F64]:
            w = A.T @ lam
            a2 = prob.a - w / (2.0 * dt)
            br = terminal_best_response(W, yKf - Gm.T @ a2, om, prob.mu, prob.eps, prob.shift)
            u = a2 + Gm @ br.lam / dt
            val = br.cost + dt * float(prob.a @ prob.a - a2 @ a2) - float(lam @ b)
            return -val, -(A @ u - b)

        best_val, best_lam = [lb], [lam_qp]

        def tracked(lam: F64) -> tuple[float, F64]:
            v, gr = neg_lagr(np.maximum(lam, 0.0))
            if -v > best_val[0]:
                best_val[0], best_lam[0] = -v, np.maximum(lam, 0.0)
            return v, gr

        scipy.optimize.minimize(
            tracked, lam_qp, jac=True, method="L-BFGS-B", bounds=[(0.0, None)] * A.shape[0],
            options={"maxiter": 300, "ftol": 1e-14, "gtol": 1e-12},
        )
        lb = float(best_val[0])
        w = A.T @ best_lam[0]
        a2 = prob.a - w / (2.0 * dt)
        br = terminal_best_response(W, yKf - Gm.T @ a2, om, prob.mu, prob.eps, prob.shift)
        starts.append(np.clip(a2 + Gm @ br.lam / dt, -config.u_max, config.u_max))
    ub = float("nan")
    best_u = np.full(K, np.nan)
    if np.isfinite(lb):
        cons = {"type": "ineq", "fun": lambda u: b[:K] - Sp @ u, "jac": lambda u: -Sp}
        for u0 in starts:
            sol = scipy.optimize.minimize(
                lambda u: prob.cost_grad(u), u0, jac=True, method="SLSQP",
                bounds=[(-config.u_max, config.u_max)] * K, constraints=[cons],
                options={"maxiter": 1000, "ftol": 1e-15},
            )
            if np.all(b[:K] - Sp @ sol.x >= -1e-9) and not float(sol.fun) >= ub:
                ub = float(sol.fun)
                best_u = np.asarray(sol.x, dtype=float)
    u_best = np.full(K, np.nan)
    kkt, n_act = float("nan"), 0
    if np.isfinite(ub):
        u_best = best_u
        gr = prob.cost_grad(u_best)[1]
        slack = b - A @ u_best
        act = slack <= 1e-7 * (1.0 + np.abs(b))
        n_act = int(act.sum())
        if n_act:
            lam_act, _ = scipy.optimize.nnls(A[act].T, -gr)
            kkt = float(np.max(np.abs(gr + A[act].T @ lam_act))) / (2.0 * dt)
        else:
            kkt = float(np.max(np.abs(gr))) / (2.0 * dt)
    return ConstrainedBestResponse(u_best, ub, lb, kkt, n_act, float(pi))


# ================================================ the collision-free (constrained) equilibrium
@dataclass(frozen=True)
class SafeNashSolution:
    """An open-loop equilibrium of the game with each follower's own hard constraint
    gap_i(k) >= r_i, k = 1..K (and the action box): see :func:`solve_safe_nash`.

    Attributes:
        u, u_leader, trajectory, pi, pi_parts, mode, effort, dt, wall_time: as in
            :class:`CollisionNashSolution`.
        constrained: (N,) True where vehicle i's unconstrained best response collided
            and it plays its best collision-free response instead.
        lower_bound: (N,) lower bound on J_i over i's collision-free responses: for a
            constrained vehicle the rigorous dual bound (terminal form: Lagrangian dual;
            running form: QP dual, looser); for an unconstrained one J_i itself (the
            global unconstrained minimum for the terminal form; the best local one found
            for the running form). J_i - lower_bound bounds what i could gain by
            deviating within the constrained game.
        kkt_residual: (N,) first-order (KKT) residual [m/s^2]: the gradient residual for
            unconstrained vehicles, the NNLS multiplier residual for constrained ones.
        unconstrained: the equilibrium of the PI without the constraint.
    """

    u: F64
    u_leader: F64
    trajectory: F64
    pi: F64
    pi_parts: dict[str, F64]
    constrained: NDArray[np.bool_]
    lower_bound: F64
    kkt_residual: F64
    unconstrained: CollisionNashSolution
    mode: str
    effort: str
    dt: float
    wall_time: float

    @property
    def residual(self) -> float:
        """Largest KKT residual over the followers [m/s^2]."""
        return float(np.max(self.kkt_residual))

    @property
    def min_gap(self) -> F64:
        """(N,) smallest predicted gap over the grid [m]."""
        return np.asarray(game.gaps(self.trajectory).min(axis=0))


def solve_safe_nash(
    config: PlatoonConfig,
    *,
    mode: Mode | None = None,
    effort: Effort | None = None,
    x0: F64 | None = None,
    k0: int = 0,
    leader_u: F64 | None = None,
    tol: float = 1e-9,
    margin: float = 1e-6,
) -> SafeNashSolution:
    """Collision-free open-loop equilibrium: every follower minimises the same PI as in
    :func:`solve_collision_nash`, subject to its own constraint that every sampled gap
    to its predecessor stays >= r_i (the env's collision test) and |u| <= u_max.

    Vehicle i's constraint involves only x_{i-1} and x_i, so the generalised Nash
    equilibrium is again one forward sweep: vehicle i plays its unconstrained best
    response when that is collision-free (then it is also the constrained one), else
    its best collision-free response (SLSQP on the K inputs from several starts, with
    the Lagrangian / QP dual lower bound of :func:`collision_free_bound`; for the
    terminal form the bound has closed the gap in every case measured, which certifies
    global optimality). Arguments as :func:`solve_collision_nash`; ``margin`` [m] is
    added to r_i in the constraint so that the optimiser's feasibility tolerance cannot
    turn an active constraint into a (1e-10 m) collision in the env.

    Raises:
        CollisionNashError: when some vehicle has no collision-free response at all
            (its predecessor's plan makes the collision unavoidable within u_max).
    """
    t_start = time.perf_counter()
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    free = solve_collision_nash(config, mode=mode_, effort=effort_, x0=x0, k0=k0,
                                leader_u=leader_u, tol=tol)
    g = _make_game(config, mode_, effort_, x0, k0, leader_u)
    u = free.u.copy()
    n = g.n
    constrained = np.zeros(n, dtype=bool)
    lower = np.array(free.pi, dtype=float)
    kkt = np.array([r.residual for r in free.reports])
    changed = False  # has some predecessor left the unconstrained equilibrium?
    for i in range(1, n + 1):
        X = _integrate(g, u)
        full = np.concatenate([g.u_leader[:, None], u], axis=1)
        if changed:  # re-solve the unconstrained best response to the new predecessor
            ut, _ = _terminal_sweep_vehicle(g, i, u, X, 1.0, mode_ != "off")
            if mode_ == "running":
                b = _single(g, i, u, X, 2)
                U, res, _, _ = _newton_br(b, np.array([u[:, i - 1], ut]), tol, 200)
                J = _cost(b, _rollout(b, U), U)
                j = int(np.argmin(np.where(res <= tol, J, np.inf)))
                ut = U[j]
            u[:, i - 1] = ut
            full[:, i] = ut
        prob = _conv_problem(config, i, X, full, mode_, effort_)
        r_i = float(config.safe_distance[i - 1])  # type: ignore[index]
        d_i = float(config.spacing[i - 1])  # type: ignore[index]
        gap = prob.y(u[:, i - 1])[1:, 0] + d_i
        lower[i - 1] = prob.cost_grad(u[:, i - 1])[0]
        if np.all(gap >= r_i + margin):
            continue
        cbr = _constrained_best_response(config, i, X, full, mode=mode_, effort=effort_,
                                         starts=[u[:, i - 1]], margin=margin)
        if not np.isfinite(cbr.cost):
            raise CollisionNashError(
                f"safe Nash ({mode_}, {effort_}): vehicle {i} has no collision-free "
                f"response (lower bound {cbr.lower_bound}); the collision is unavoidable "
                f"within u_max = {config.u_max}"
            )
        u[:, i - 1] = cbr.u
        constrained[i - 1] = True
        lower[i - 1] = cbr.lower_bound
        kkt[i - 1] = cbr.kkt_residual
        changed = True
    X = _integrate(g, u)
    parts = pi_of_controls(config, X, u, g.u_leader, mode_, effort_)
    if changed:  # residuals of the re-solved unconstrained vehicles, from the trajectory
        res_all = _residuals(g, u)[0]
        kkt = np.where(constrained, kkt, res_all)
    return SafeNashSolution(
        u=u, u_leader=g.u_leader.copy(), trajectory=X, pi=parts["total"], pi_parts=parts,
        constrained=constrained, lower_bound=lower, kkt_residual=kkt, unconstrained=free,
        mode=mode_, effort=effort_, dt=g.dt, wall_time=time.perf_counter() - t_start,
    )
