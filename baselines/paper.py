"""The paper's controllers (Theorems 1 and 2), implemented exactly as published.

All three work in the error coordinates of the proof of Theorem 1,
y_i = x_{i-1} - x_i - d_hat_i, xi_i = u_{i-1} - u_i, y_i' = A y_i + B xi_i
(eq. dynamics-y), which needs one engine lag for every follower (and a leader with the
same lag, or one that stays unforced with a_0 = 0). Every controller sends
u_i = -sum_{j<=i} xi_j (eq. notion-u / eq. Nash-est): the paper's leader has u_0 = 0,
so ``config.leader_accel`` is ignored, as published.

Each class keeps the published trajectory formula under ``published_trajectory()`` and
predicts, with ``predicted_trajectory()``, what its controls actually produce. The two
differ, because integrating the closed-loop costate gives::

    int_0^t e^{(t-s)A} B B^T e^{(T-s)A^T} ds = Psi(t) e^{(T-t)A^T}      (not Psi(t))

so eq. (traj) and eq. (traj-col) lack the factor e^{(T-t)A^T}: they are right at t = 0
and t = T only. eq. (Nash-traj-est-t) is not the integral of eq. (Nash-est-t) at any
t > 0. ``docs/baselines.md`` gives the measured discrepancies.

Closed-loop variants (``resolve_every=k``) re-apply each formula every k steps with the
current y_i as y_i(0) and the remaining horizon T - t_k in place of T.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from platoon_env.baselines.base import PlanPolicy
from platoon_env.baselines.plan import ExpPlan
from platoon_env.core import dynamics, game
from platoon_env.core.config import PlatoonConfig

F64 = NDArray[np.float64]


def _check_homogeneous(config: PlatoonConfig, who: str) -> None:
    tau = config.tau
    assert isinstance(tau, tuple)
    if any(t != tau[0] for t in tau):
        raise ValueError(
            f"{who} (the paper's Theorems) needs one engine lag for all followers; "
            f"config.tau = {tau!r}. Use ExactNash for heterogeneous platoons."
        )
    steady_leader = config.leader_accel is None and config.x0[0, 2] == 0.0
    if config.leader_tau != tau[0] and not steady_leader:
        raise ValueError(
            f"{who} needs leader_tau == tau (got {config.leader_tau!r} != {tau[0]!r}) "
            "unless the leader is unforced with zero initial acceleration"
        )


def _risk(y: F64, dhat: F64, rhat: F64, mu: F64, eps: float) -> F64:
    """f(y_i) of eq. (func-f): 1/(mu_i |y_i + d_hat_i - r_hat_i|^2 + eps)^2, shape y[..., 0].

    The same function as :func:`platoon_env.core.game.collision_risk`, evaluated in the
    order the published controllers were validated with (an einsum norm, one division):
    the two differ in the last bits, so the paper's controllers keep this one."""
    w = y + dhat - rhat
    return np.asarray(1.0 / (mu * np.einsum("...j,...j->...", w, w) + eps) ** 2, dtype=float)


class _PaperBase(PlanPolicy):
    """Shared pieces: the followers' lag, y from x, e^{sA}, Psi(s)."""

    def __init__(
        self, config: PlatoonConfig, *, resolve_every: int | None = None, precise: bool = False
    ) -> None:
        _check_homogeneous(config, type(self).__name__)
        super().__init__(config, resolve_every=resolve_every, precise=precise)
        t = self.model
        self.tau_f = float(t.tau[1])
        self.g_f = int(t.gidx[1])
        self.A, self.B = dynamics.continuous_matrices(self.tau_f)
        #: Psi(s) at the grid offsets s = m dt, m = 0..K (eq. Psi), (K+1, 3, 3)
        self.psi_grid = t.psi_table(self.g_f, t.dt * np.arange(t.n_steps + 1, dtype=float))
        self._y0: F64 | None = None
        self._t0 = 0.0

    def errors(self, x: F64) -> F64:
        """y_i = x_{i-1} - x_i - d_hat_i, (N, 3)."""
        return game.errors(x, self.config.spacing)

    def expA(self, s: float | F64) -> F64:
        return dynamics.expA(self.tau_f, s)

    def _x_from_y(self, y: F64, k0: int) -> F64:
        """eq. (notion-x): x_i = x_0 - sum_{j<=i} (y_j + d_hat_j) with the leader's actual
        trajectory from step k0 on: (len, N+1, 3) from y (len, N, 3)."""
        lead = self.model.leader_traj[k0:k0 + y.shape[0]]
        out = np.empty((y.shape[0], y.shape[1] + 1, 3))
        out[:, 0] = lead
        out[:, 1:] = lead[:, None, :] - np.cumsum(y + self.model.spacing_hat[None], axis=1)
        return out

    def _plan_from_lambda(self, lam: F64, x: F64, k0: int) -> ExpPlan:
        """xi_i(s) = -B^T e^{(T-s)A^T} lam_i, u_i = -sum_{j<=i} xi_j."""
        t = self.model
        c = np.zeros((t.n_followers + 1, t.n_groups, 3))
        c[1:, self.g_f] = np.cumsum(lam, axis=0)
        return ExpPlan(model=t, k0=k0, time_model="continuous", lead=np.zeros(t.n_followers + 1),
                       c=c, x_start=np.array(x, dtype=float))

    def grid_offsets(self) -> F64:
        """Offsets s = t - t0 of the grid from the reset step on, (K - k_reset + 1,)."""
        return np.asarray(self.model.dt * np.arange(self.model.n_steps - self._k_reset + 1),
                          dtype=float)

    def _require_reset(self) -> F64:
        if self._y0 is None:
            raise RuntimeError(f"{self.name}: call reset() first")
        return self._y0

    @property
    def initial_error(self) -> F64:
        """y_i at the reset step, (N, 3), the y_i(0) of the published formulas."""
        return self._require_reset()

    def corrected_error_trajectory(self) -> F64:
        """y_i(t) (K+1, N, 3) that the published controls produce: e^{tA} y_i(0) -
        Psi(t) e^{(T-t)A^T} lam_i (the corrected eq. traj / eq. traj-col)."""
        raise NotImplementedError


class PaperNash(_PaperBase):
    """Theorem 1 as published: eq. (sol-xi), eq. (notion-u); trajectory eq. (traj).

    xi_i(t) = -omega_i B^T e^{(T-t)A^T} (I + omega_i Psi(T))^{-1} e^{TA} y_i(0)
    u_i(t)  = -sum_{j<=i} xi_j(t)
    published:  y_i(t) = (e^{tA} - omega_i Psi(t) (I + omega_i Psi(T))^{-1} e^{TA}) y_i(0)
    corrected:  y_i(t) = e^{tA} y_i(0) - omega_i Psi(t) e^{(T-t)A^T} y_i(T)

    It is the exact open-loop Nash equilibrium of the *relative-effort* continuous game
    (xi_i is each player's dominant strategy there), not of eq. (cost).
    """

    name = "paper_nash"

    def _make_plan(self, x: F64, k: int) -> ExpPlan:
        t = self.model
        S = (t.n_steps - k) * t.dt
        y0 = self.errors(x)
        psi_S = self.psi_grid[t.n_steps - k]
        om = t.omega
        M = np.eye(3)[None] + om[:, None, None] * psi_S[None]
        yT = np.linalg.solve(M, (y0 @ self.expA(S).T)[..., None])[..., 0]  # eq. sol-yTT
        if k == self._k_reset:
            self._y0, self._yT = y0, yT
        return self._plan_from_lambda(om[:, None] * yT, x, k)

    def predicted_terminal_error(self) -> F64:
        """eq. (sol-yTT): y_i(T) = (I + omega_i Psi(T))^{-1} e^{TA} y_i(0), (N, 3)."""
        self._require_reset()
        return np.asarray(self._yT, dtype=float)

    def published_error_trajectory(self) -> F64:
        """eq. (traj) on the grid: (K+1, N, 3)."""
        y0 = self._require_reset()
        t = self.model
        s = self.grid_offsets()
        S = (t.n_steps - self._k_reset) * t.dt
        om = t.omega
        M = np.eye(3)[None] + om[:, None, None] * self.psi_grid[t.n_steps - self._k_reset][None]
        v = np.linalg.solve(M, (y0 @ self.expA(S).T)[..., None])[..., 0]  # (N, 3)
        E = self.expA(s)  # (S, 3, 3)
        psi = self.psi_grid[: s.size]
        return np.asarray(
            np.einsum("sij,nj->sni", E, y0) - om[None, :, None] * np.einsum("sij,nj->sni", psi, v),
            dtype=float,
        )

    def corrected_error_trajectory(self) -> F64:
        y0 = self._require_reset()
        t = self.model
        s = self.grid_offsets()
        E = self.expA(s)
        ET = self.expA(t.horizon - (s + self._k_reset * t.dt))  # e^{(T-t)A}
        lam = t.omega[:, None] * self._yT
        return np.asarray(
            np.einsum("sij,nj->sni", E, y0)
            - np.einsum("sij,skj,nk->sni", self.psi_grid[: s.size], ET, lam),
            dtype=float,
        )

    def published_trajectory(self) -> F64:
        """eq. (notion-x) with eq. (traj): (K+1, N+1, 3)."""
        return self._x_from_y(self.published_error_trajectory(), self._k_reset)


class PaperEstimatedNash(_PaperBase):
    """Theorem 2 as published (terminal collision avoidance): eq. (func-f),
    eq. (terminal-state-est), eq. (sol-xi-col), eq. (Nash-est); trajectory eq. (traj-col),
    eq. (Nash-traj-est).

    f_hat_i  = f(e^{TA} y_i(0))                                          (eq. func-f)
    yhat_i(T) = z_i(T) = (I + (omega_i - mu_i f_hat_i) Psi(T))^{-1}
                         (e^{TA} y_i(0) - mu_i f_hat_i Psi(T) (r_hat_i - d_hat_i))
    lam_i    = (omega_i - mu_i f_hat_i) yhat_i(T) + mu_i f_hat_i (r_hat_i - d_hat_i)
    xi_i(t)  = -B^T e^{(T-t)A^T} lam_i,    u_i = -sum_{j<=i} xi_j
    published:  yhat_i(t) = e^{tA} y_i(0) - Psi(t) lam_i
    corrected:  y_i(t)    = e^{tA} y_i(0) - Psi(t) e^{(T-t)A^T} lam_i

    (The paper writes "mu f (r_hat - d_hat) Psi(T)" in eq. traj-col-simp; as a vector it
    must be Psi(T) (r_hat - d_hat), as in eq. terminal-state-est.) The controls reach
    yhat_i(T) exactly at T (Psi(T) e^{0} = Psi(T)); the estimate is that f is evaluated
    at the free response instead of at y_i(T) (compare eq. neccesary-lam-terminal).
    """

    name = "paper_estimated_nash"

    def _lambda(self, y0: F64, k: int) -> tuple[F64, F64, F64]:
        t = self.model
        S = (t.n_steps - k) * t.dt
        psi_S = self.psi_grid[t.n_steps - k]
        dhat, rhat = t.spacing_hat, t.safe_hat
        free_T = y0 @ self.expA(S).T
        mu_f = t.mu * _risk(free_T, dhat, rhat, t.mu, t.epsilon)  # mu_i f_hat_i
        w = (t.omega - mu_f)[:, None, None]
        M = np.eye(3)[None] + w * psi_S[None]
        rhs = free_T - mu_f[:, None] * ((rhat - dhat) @ psi_S.T)
        yT = np.linalg.solve(M, rhs[..., None])[..., 0]  # eq. terminal-state-est at T
        lam = (t.omega - mu_f)[:, None] * yT + mu_f[:, None] * (rhat - dhat)
        return lam, yT, mu_f

    def _make_plan(self, x: F64, k: int) -> ExpPlan:
        y0 = self.errors(x)
        lam, yT, mu_f = self._lambda(y0, k)
        if k == self._k_reset:
            self._y0, self._yT, self._lam, self.mu_f_hat = y0, yT, lam, mu_f
        return self._plan_from_lambda(lam, x, k)

    def predicted_terminal_error(self) -> F64:
        """yhat_i(T) = z_i(T) of eq. (terminal-state-est), (N, 3)."""
        self._require_reset()
        return np.asarray(self._yT, dtype=float)

    def published_error_trajectory(self) -> F64:
        """eq. (traj-col) on the grid: (K+1, N, 3)."""
        y0 = self._require_reset()
        s = self.grid_offsets()
        return np.asarray(
            np.einsum("sij,nj->sni", self.expA(s), y0)
            - np.einsum("sij,nj->sni", self.psi_grid[: s.size], self._lam),
            dtype=float,
        )

    def corrected_error_trajectory(self) -> F64:
        y0 = self._require_reset()
        t = self.model
        s = self.grid_offsets()
        ET = self.expA(t.horizon - (s + self._k_reset * t.dt))
        return np.asarray(
            np.einsum("sij,nj->sni", self.expA(s), y0)
            - np.einsum("sij,skj,nk->sni", self.psi_grid[: s.size], ET, self._lam),
            dtype=float,
        )

    def published_trajectory(self) -> F64:
        """eq. (Nash-traj-est) with eq. (traj-col): (K+1, N+1, 3)."""
        return self._x_from_y(self.published_error_trajectory(), self._k_reset)


class _TVPlan:
    """Inputs of eq. (Nash-est-t) from one (re-)solve, as exact-enough step averages."""

    def __init__(self, policy: PaperEstimatedNashTimeVarying, x: F64, k0: int,
                 n_steps: int) -> None:
        self.policy = policy
        self.k0 = k0
        self.x_start = np.array(x, dtype=float)
        self.y0 = policy.errors(x)
        t = policy.model
        K = t.n_steps
        self.k_end = min(K, k0 + n_steps)
        m = np.arange(self.k_end - k0)
        theta, w = policy.nodes
        s = t.dt * (m[:, None] + theta[None, :])  # (M, Q) offsets from t0
        xi = policy.xi_at(self.y0, k0, s, policy.psi_nodes[: m.size])  # (M, Q, N)
        u = -np.cumsum(xi, axis=-1)
        self.table = np.einsum("mqn,q->mn", u, w)  # (M, N) step averages

    def inputs(self, k: int) -> F64:
        return np.asarray(self.table[k - self.k0], dtype=float)

    def input_table(self) -> F64:
        t = self.policy.model
        out = np.zeros((self.table.shape[0], t.n_followers + 1))
        out[:, 0] = t.leader_u[self.k0:self.k_end]
        out[:, 1:] = self.table
        return out

    # predictions (used by predicted_pi); they need the full horizon
    def terminal_error(self) -> F64:
        return np.asarray(self.policy.corrected_error_trajectory()[-1], dtype=float)

    def trajectory(self) -> F64:
        return self.policy.predicted_trajectory()

    def effort(self, mode: str) -> F64:
        return self.policy.predicted_effort(mode)


class PaperEstimatedNashTimeVarying(_PaperBase):
    """The time-varying estimated Nash strategy as published: eq. (Nash-est-t) with
    z_i(t) of eq. (terminal-state-est); trajectory eq. (Nash-traj-est-t).

    f_t = f(e^{tA} y_i(0)),  f_T = f(e^{TA} y_i(0))                        (eq. func-f)
    z_i(t) = (I + (omega_i - mu_i f_t) Psi(t))^{-1}
             (e^{tA} y_i(0) - mu_i f_t Psi(t) (r_hat_i - d_hat_i))
    xi_i(t) = -B^T e^{(T-t)A^T} ((omega_i - mu_i f_t) z_i(t) + mu_i f_T (r_hat_i - d_hat_i))
    published: yhat_i(t) = e^{tA} y_i(0)
                           - Psi(t) ((omega_i - mu_i f_t) z_i(t) + mu_i f_t (r_hat_i - d_hat_i))

    Note the published asymmetry: eq. (Nash-est-t) uses f_T in its last term,
    eq. (Nash-traj-est-t) uses f_t. The inputs sent on each env step are the step
    averages of u_i(t) = -sum_{j<=i} xi_j(t) by ``n_quad``-point Gauss-Legendre
    quadrature (default 4); ``predicted_trajectory()`` integrates the continuous xi_i(t)
    (8-point Gauss-Legendre per step on the variation-of-constants integral; checked
    against ``scipy.integrate.solve_ivp`` in the tests). No closed form exists for it.
    """

    name = "paper_estimated_nash_tv"

    def __init__(
        self,
        config: PlatoonConfig,
        *,
        resolve_every: int | None = None,
        precise: bool = False,
        n_quad: int = 4,
    ) -> None:
        super().__init__(config, resolve_every=resolve_every, precise=precise)
        t = self.model
        theta, w = np.polynomial.legendre.leggauss(int(n_quad))
        self.nodes = (0.5 * (theta + 1.0), 0.5 * w)
        m = np.arange(t.n_steps)
        s = t.dt * (m[:, None] + self.nodes[0][None, :])
        self.psi_nodes = t.psi_table(self.g_f, s.ravel()).reshape(s.shape + (3, 3))
        self._fine: tuple[F64, F64, F64] | None = None
        self._integrated: F64 | None = None

    # ------------------------------------------------------------ the formulas
    def terms(
        self, y0: F64, k0: int, s: F64, psi: F64
    ) -> tuple[F64, F64, F64, F64]:
        """z_i(t), mu f_t, mu f_T at offsets s (...,), psi (..., 3, 3): shapes (..., N, 3),
        (..., N), (N,), and e^{sA} y_i(0) (..., N, 3)."""
        t = self.model
        dhat, rhat = t.spacing_hat, t.safe_hat
        free_t = np.einsum("...ij,nj->...ni", self.expA(s), y0)
        S = (t.n_steps - k0) * t.dt
        mu_fT = t.mu * _risk(y0 @ self.expA(S).T, dhat, rhat, t.mu, t.epsilon)
        mu_ft = t.mu * _risk(free_t, dhat, rhat, t.mu, t.epsilon)
        w = (t.omega - mu_ft)[..., None, None]
        M = np.eye(3) + w * psi[..., None, :, :]
        rhs = free_t - mu_ft[..., None] * np.einsum("...ij,nj->...ni", psi, rhat - dhat)
        z = np.linalg.solve(M, rhs[..., None])[..., 0]
        return z, mu_ft, mu_fT, free_t

    def xi_at(self, y0: F64, k0: int, s: F64, psi: F64) -> F64:
        """xi_i at offsets s (...,) from t_k0 (eq. Nash-est-t): (..., N)."""
        t = self.model
        z, mu_ft, mu_fT, _ = self.terms(y0, k0, s, psi)
        lam = (t.omega - mu_ft)[..., None] * z + mu_fT[:, None] * (t.safe_hat - t.spacing_hat)
        r = t.horizon - (k0 * t.dt + s)  # T - t
        g = self.expA(r)[..., :, 2] / self.tau_f  # e^{(T-t)A} B
        return np.asarray(-np.einsum("...j,...nj->...n", g, lam), dtype=float)

    # ------------------------------------------------------------ policy
    def _make_plan(self, x: F64, k: int) -> _TVPlan:
        if k == self._k_reset:  # the reset plan covers the horizon (for predicted_inputs)
            self._y0 = self.errors(x)
            self._integrated = None
            self._fine = None
            span = self.model.n_steps - k
        else:  # a re-solve only needs the steps until the next one
            span = self.resolve_every or self.model.n_steps - k
        return _TVPlan(self, x, k, span)

    # ------------------------------------------------------------ predictions
    def published_error_trajectory(self) -> F64:
        """eq. (Nash-traj-est-t) on the grid: (K+1, N, 3)."""
        y0 = self._require_reset()
        t = self.model
        s = self.grid_offsets()
        psi = self.psi_grid[: s.size]
        z, mu_ft, _, free_t = self.terms(y0, self._k_reset, s, psi)
        lam_t = (t.omega - mu_ft)[..., None] * z + mu_ft[..., None] * (t.safe_hat - t.spacing_hat)
        return np.asarray(free_t - np.einsum("sij,snj->sni", psi, lam_t), dtype=float)

    def published_trajectory(self) -> F64:
        """eq. (Nash-traj-est) with eq. (Nash-traj-est-t): (K+1, N+1, 3)."""
        return self._x_from_y(self.published_error_trajectory(), self._k_reset)

    def _fine_nodes(self) -> tuple[F64, F64, F64]:
        """8-point Gauss-Legendre nodes of every step from the reset on: s (M, 8),
        weights (8,) and Psi(s) (M, 8, 3, 3)."""
        if self._fine is None:
            t = self.model
            theta, w = np.polynomial.legendre.leggauss(8)
            theta, w = 0.5 * (theta + 1.0), 0.5 * w
            m = np.arange(t.n_steps - self._k_reset)
            s = t.dt * (m[:, None] + theta[None, :])
            psi = t.psi_table(self.g_f, s.ravel()).reshape(s.shape + (3, 3))
            self._fine = (s, w, psi)
        return self._fine

    def corrected_error_trajectory(self) -> F64:
        """y_i(t) (K+1, N, 3) produced by the continuous controls of eq. (Nash-est-t):
        y(t_{k+1}) = e^{dt A} y(t_k) + int_{t_k}^{t_{k+1}} e^{(t_{k+1}-s)A} B xi(s) ds."""
        y0 = self._require_reset()
        if self._integrated is None:
            t = self.model
            s, w, psi = self._fine_nodes()
            xi = self.xi_at(y0, self._k_reset, s, psi)  # (M, 8, N)
            theta = s[0] / t.dt
            g = self.expA((1.0 - theta) * t.dt)[..., :, 2] / self.tau_f  # (8, 3)
            q = t.dt * np.einsum("q,qi,mqn->mni", w, g, xi)  # (M, N, 3)
            Ad = self.expA(t.dt)
            y = np.empty((q.shape[0] + 1,) + y0.shape)
            y[0] = y0
            for k in range(q.shape[0]):
                y[k + 1] = y[k] @ Ad.T + q[k]
            self._integrated = y
        return self._integrated

    def predicted_trajectory(self) -> F64:
        """States (K+1, N+1, 3) the continuous controls produce (the corrected
        prediction; the env's step averages approach it as dt -> 0)."""
        return self._x_from_y(self.corrected_error_trajectory(), self._k_reset)

    def predicted_effort(self, mode: str) -> F64:
        """int u_i^2 or int xi_i^2 over [t_reset, T] (8-point Gauss-Legendre per step)."""
        y0 = self._require_reset()
        t = self.model
        s, w, psi = self._fine_nodes()
        xi = self.xi_at(y0, self._k_reset, s, psi)  # (M, 8, N)
        sig = xi if mode == "relative" else -np.cumsum(xi, axis=-1)
        return np.asarray(t.dt * np.einsum("q,mqn->n", w, sig**2), dtype=float)
