"""Open-loop input plans of the exponential family every analytic baseline produces.

Pontryagin's principle gives every open-loop solution of these games (paper,
eq. neccesary-u / eq. sol-lam) the form of a costate propagated backwards from T. A
plan made at step k0 (t0 = k0 dt) stores, for every vehicle i (row 0 = the leader)::

    u_i(s) = lead_i u_0(s) + sum_g B_g^T e^{(T-s) A_g^T} c[i, g],    s in [t0, T]

with ``lead_i`` in {0, 1} (1 when the plan adds the leader's input, as the relative-effort
equilibria do) and ``c`` (N+1, n_g, 3) one costate-like vector per engine-lag group g.
The env applies piecewise-constant inputs; the input a plan sends on step k is the
exact step average (module :mod:`platoon_env.core.model`)::

    u_i[k] = lead_i u_0[k] + (1/dt) sum_g G_g[k]^T c[i, g]

which is also *exactly* the form of the discretised game's equilibria (there G_g[k]/dt
is not an average but the discrete costate map). ``time_model`` says which of the two
the plan's predictions describe: ``"continuous"`` (the continuous-time signal u_i(s);
the env integrates its step averages, so predictions hold to O(dt^2)) or
``"discrete"`` (the env's grid; predictions are exact).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import dynamics, game
from platoon_env.core.dynamics import gramian_batch, input_response, zoh_batch
from platoon_env.core.model import Model

F64 = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ExpPlan:
    """A plan of the form of the module docstring.

    Attributes:
        model: the config's :class:`~baselines._tables.Model`.
        k0: step at which the plan starts (the (re-)solve step).
        time_model: ``"continuous"`` or ``"discrete"`` (what the predictions describe).
        lead: (N+1,) multiplier of the leader's input u_0 (row 0, the leader, is 1).
        c: (N+1, n_g, 3) coefficient vectors (row 0 is zero).
        x_start: (N+1, 3) state at k0 [m, m/s, m/s^2].
    """

    model: Model
    k0: int
    time_model: str
    lead: F64
    c: F64
    x_start: F64

    # ---------------------------------------------------------------- inputs
    def inputs(self, k: int) -> F64:
        """Followers' inputs (N,) [m/s^2] on step k (k0 <= k < K): the exact step average."""
        t = self.model
        g = np.einsum("gj,igj->i", t.G[:, k], self.c[1:]) / t.dt
        return self.lead[1:] * t.leader_u[k] + g

    def input_table(self) -> F64:
        """Inputs of every vehicle (K - k0, N+1) on steps k0..K-1, leader first."""
        t = self.model
        u = np.einsum("gkj,igj->ki", t.G[:, self.k0:], self.c) / t.dt
        u += self.lead[None, :] * t.leader_u[self.k0:, None]
        return u

    def signal(self, s: F64) -> F64:
        """The continuous-time inputs u_i(s) (len(s), N+1) at times s in [t0, T).

        The leader part uses the piecewise-constant u_0 of the step containing s.
        """
        t = self.model
        s = np.asarray(s, dtype=float).reshape(-1)
        out = np.zeros((s.size, t.n_followers + 1))
        for g in range(t.n_groups):
            resp = input_response(t.group_tau[g], t.horizon - s)  # (S, 3) = e^{(T-s)A}B
            out += resp @ self.c[:, g].T
        k = np.clip(np.floor(s / t.dt + 1e-9).astype(int), 0, t.n_steps - 1)
        out += self.lead[None, :] * t.leader_u[k][:, None]
        return out

    # ---------------------------------------------------------------- predictions
    def terminal_state(self) -> F64:
        """Predicted x_i(T) (N+1, 3) under the plan's time model."""
        t = self.model
        out = np.empty_like(self.x_start)
        for i in range(t.n_followers + 1):
            gi = int(t.gidx[i])
            xi = t.free(gi, self.k0) @ self.x_start[i] + self.lead[i] * t.L_suffix[gi, self.k0]
            for g in range(t.n_groups):
                if np.any(self.c[i, g]):
                    xi = xi + t.gamma(gi, g, self.k0, self.time_model) @ self.c[i, g]
            out[i] = xi
        return out

    def terminal_error(self) -> F64:
        """Predicted y_i(T) (N, 3)."""
        return game.errors(self.terminal_state(), self.model.config.spacing)

    def _quadratic(self, lead: F64, c: F64) -> F64:
        """int_{t0}^T (lead_r u_0 + sum_g B_g^T e^{(T-s)A_g^T} c[r, g])^2 ds per row r."""
        t = self.model
        out = lead**2 * t.u0sq_suffix[self.k0]
        for a in range(t.n_groups):
            if not np.any(c[:, a]):
                continue
            out = out + 2.0 * lead * (c[:, a] @ t.L_suffix[a, self.k0])
            for b in range(t.n_groups):
                if np.any(c[:, b]):
                    gam = t.gamma(a, b, self.k0, self.time_model)
                    out = out + np.einsum("rj,jl,rl->r", c[:, a], gam, c[:, b])
        return np.asarray(out, dtype=float)

    def effort(self, mode: str) -> F64:
        """Predicted effort integral per follower (N,) over [t0, T]: of u_i^2
        (``"absolute"``) or (u_{i-1} - u_i)^2 (``"relative"``), exact under the time model."""
        if mode == "absolute":
            return self._quadratic(self.lead[1:], self.c[1:])
        return self._quadratic(self.lead[:-1] - self.lead[1:], self.c[:-1] - self.c[1:])

    def trajectory(self) -> F64:
        """Predicted states (K - k0 + 1, N+1, 3) on the env grid t_k0..t_K."""
        t = self.model
        if self.time_model == "discrete":
            return dynamics.integrate_zoh(self.x_start, self.input_table(), t.coeffs)
        times: F64 = t.dt * np.arange(self.k0, t.n_steps + 1, dtype=float)
        times[-1] = t.horizon
        return self.state_at(times)

    def state_at(self, times: F64) -> F64:
        """Continuous-time prediction x(t) (len(times), N+1, 3), t0 <= t <= T.

        x_i(t) = e^{(t-t0)A_i} x_i(t0) + lead_i (ZOH response to u_0)
                 + sum_g C_{g_i g}(t - t0) e^{(T-t) A_g^T} c[i, g]
        with C the cross-gramian (eq. Psi for equal lags): the corrected form of
        eq. (traj) (which omits the factor e^{(T-t)A^T}).
        """
        t = self.model
        times = np.asarray(times, dtype=float).reshape(-1)
        t0 = self.k0 * t.dt
        s = times - t0
        n1 = t.n_followers + 1
        out = np.zeros((times.size, n1, 3))
        lead_resp = self._leader_response(times) if np.any(self.lead) else None
        for i in range(n1):
            gi = int(t.gidx[i])
            out[:, i] = dynamics.expA(t.group_tau[gi], s) @ self.x_start[i]
            if lead_resp is not None and self.lead[i]:
                out[:, i] += self.lead[i] * lead_resp[gi]
        for a in range(t.n_groups):
            rows_a = np.flatnonzero(t.gidx == a)
            for b in range(t.n_groups):
                cb = self.c[rows_a, b]  # (R, 3)
                if not np.any(cb):
                    continue
                C = gramian_batch(t.group_tau[a], t.group_tau[b], s)  # (S, 3, 3)
                Eb = dynamics.expA(t.group_tau[b], t.horizon - times)  # (S, 3, 3)
                lam = np.einsum("slj,rl->srj", Eb, cb)  # e^{(T-t)A_b^T} c: (S, R, 3)
                out[:, rows_a] += np.einsum("sij,srj->sri", C, lam)
        return out

    def _leader_response(self, times: F64) -> F64:
        """Response (n_g, len(times), 3) of each lag group, from rest at t0, to u_0."""
        t = self.model
        K = t.n_steps
        out = np.zeros((t.n_groups, times.size, 3))
        for g in range(t.n_groups):
            Ad, Bd = zoh_batch(t.group_tau[g], np.array([t.dt]))
            grid = np.zeros((K + 1, 3))
            for k in range(self.k0, K):
                grid[k + 1] = Ad[0] @ grid[k] + Bd[0] * t.leader_u[k]
            j = np.clip(np.floor(times / t.dt + 1e-9).astype(int), self.k0, K)
            frac = times - j * t.dt
            jj = np.minimum(j, K - 1)
            Ap, Bp = zoh_batch(t.group_tau[g], frac)
            out[g] = np.einsum("sij,sj->si", Ap, grid[j]) + Bp * t.leader_u[jj][:, None]
        return out
