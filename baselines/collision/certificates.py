"""Can any best response avoid the collision, and at what cost?

With the others' inputs fixed, follower i's gaps are affine in its own inputs, so the
inputs that keep every sampled gap >= r_i (and |u| <= u_max) form a polyhedron.
:class:`_CollisionFreeQP` is the convex (quadratic) part of J_i over it, solved through
its dual; weak duality makes its dual value a rigorous lower bound on J_i over every
collision-free response (:func:`collision_free_bound`), and
:func:`constrained_best_response` adds the best collision-free response found (SLSQP
from several starts; for the terminal form the Lagrangian dual of the full J_i, whose
inner problem is a terminal-form best response solved globally).
:func:`collision_free_start` is the QP's primal point: a start on the collision-free
side of the bump for the solvers' multi-start searches.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from platoon_env.baselines.collision.convolution import ConvolutionProblem, convolution_problem
from platoon_env.baselines.collision.problem import F64
from platoon_env.baselines.collision.terminal import terminal_best_response
from platoon_env.core.config import PlatoonConfig

__all__ = [
    "CollisionCertificate",
    "ConstrainedBestResponse",
    "collision_free_bound",
    "collision_free_start",
    "constrained_best_response",
]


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
    cbr = constrained_best_response(config, i, X, u_full, mode=mode, effort=effort)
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

    def __init__(self, prob: ConvolutionProblem, d: float, r_min: float, u_max: float,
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
    # whose threads cost more than these small products when the cores are shared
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


def collision_free_start(
    config: PlatoonConfig, i: int, X: F64, u_full: F64, mode: str, effort: str
) -> F64:
    """A start on the collision-free side of the bump: the minimiser of the quadratic
    part of J_i over the inputs that keep every gap >= r_i (no box)."""
    prob = convolution_problem(config, i, X, u_full, mode, effort)
    qp = _CollisionFreeQP(prob, float(config.spacing[i - 1]),  # type: ignore[index]
                          float(config.safe_distance[i - 1]), config.u_max,  # type: ignore[index]
                          box=False)
    lam, lb = qp.solve(maxiter=200, gtol=1e-7)  # a start: the basin matters, not digits
    return qp.primal(lam) if np.isfinite(lb) else np.asarray(u_full[:, i], dtype=float)


def constrained_best_response(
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
    """Best collision-free response of follower i to the others' realised inputs, and
    the lower bound of :func:`collision_free_bound`.

    Args:
        config: the scenario; i: the follower (1..N).
        X: (K+1, N+1, 3) realised trajectory; u_full: (K, N+1) inputs, leader first.
        mode, effort: the PI (default the config's).
        starts: extra SLSQP starts (K,) each.
        margin: [m] added to r_i in the constraint gap >= r_i.

    Returns:
        :class:`ConstrainedBestResponse` (``u`` and ``cost`` nan if none was found).
    """
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    prob = convolution_problem(config, i, X, u_full, mode_, effort_)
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
