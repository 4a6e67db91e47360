"""Matrices every analytic baseline needs, computed once per :class:`PlatoonConfig`.

Vehicles are grouped by engine lag: ``group_tau`` holds the distinct lags (leader
included) and ``gidx[i]`` the group of vehicle i (0 = leader). With K = T/dt steps,
t_k = k dt and the exact zero-order-hold map x_{k+1} = Ad x_k + Bd u_k
(:func:`platoon_env.dynamics.zoh`)::

    G_g[k]   = Ad_g^{K-1-k} Bd_g = int_{t_k}^{t_{k+1}} e^{(T-s)A_g} B_g ds     (3,)
    x_i(K)   = Ad_i^{K-k0} x_i(k0) + sum_{k>=k0} G_i[k] u_i[k]

so the *step average* of the continuous signal B^T e^{(T-s)A^T} c over step k is
exactly G[k]^T c / dt. The "gramians" of the remaining horizon [t_k0, T] are::

    discrete:    Gamma_ab(k0) = (1/dt) sum_{k>=k0} G_a[k] G_b[k]^T
    continuous:  Gamma_ab(k0) = int_{t_k0}^T e^{(T-s)A_a} B_a B_b^T e^{(T-s)A_b^T} ds
                              = cross_gramian(tau_a, tau_b, T - t_k0)   (Psi(T - t_k0), eq. Psi)

and the leader's forced response L_g(k0) = sum_{k>=k0} G_g[k] u_0[k] (exact for both,
since u_0 is piecewise constant on the grid). Both Gamma's enter every solver in the
same places, which is why the continuous and the discretised games share one solver.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from platoon_env import dynamics
from platoon_env.config import PlatoonConfig
from platoon_env.dynamics import StepCoefficients

F64 = NDArray[np.float64]


def gramian_batch(tau_a: float, tau_b: float, s: F64) -> F64:
    """int_0^s e^{(s-r)A_a} B_a B_b^T e^{(s-r)A_b^T} dr for an array of s: (len(s), 3, 3).

    Van Loan's method, batched over s (as :func:`platoon_env.dynamics.cross_gramian`):
    expm([[A_a, B_a B_b^T], [0, -A_b^T]] s) = [[., F12], [0, .]], result F12 e^{s A_b^T}.
    """
    s = np.asarray(s, dtype=float).reshape(-1)
    Aa, Ba = dynamics.continuous_matrices(tau_a)
    Ab, Bb = dynamics.continuous_matrices(tau_b)
    M = np.zeros((6, 6))
    M[:3, :3] = Aa
    M[:3, 3:] = np.outer(Ba, Bb)
    M[3:, 3:] = -Ab.T
    E = scipy.linalg.expm(M[None] * s[:, None, None])
    out: F64 = E[:, :3, 3:] @ np.swapaxes(dynamics.expA(tau_b, s), -1, -2)
    if tau_a == tau_b:
        out = 0.5 * (out + np.swapaxes(out, -1, -2))
    return out


def input_response(tau: float, s: F64) -> F64:
    """e^{sA} B, (len(s), 3): the state response at lag s to a unit impulse of u."""
    s = np.asarray(s, dtype=float).reshape(-1)
    E = dynamics.expA(tau, s)
    return E[..., :, 2] / tau


@dataclass(frozen=True, eq=False)
class GameTables:
    """Read-only arrays derived from one config (see the module docstring)."""

    config: PlatoonConfig
    n_steps: int  # K
    dt: float  # [s]
    horizon: float  # T [s]
    tau: F64  # (N+1,) [s], leader first
    group_tau: F64  # (n_g,) distinct lags [s]
    gidx: NDArray[np.int64]  # (N+1,) group of each vehicle
    spacing_hat: F64  # (N, 3): d_hat_i = [d_i, 0, 0]
    safe_hat: F64  # (N, 3): r_hat_i = [r_i, 0, 0]
    omega: F64  # (N,)
    mu: F64  # (N,)
    epsilon: float
    u0: F64  # (K,) leader input [m/s^2]
    G: F64  # (n_g, K, 3): G_g[k] = Ad_g^{K-1-k} Bd_g
    W_suffix: F64  # (n_g, K+1, 3, 3): sum_{k>=k0} G_g[k] G_g[k]^T
    L_suffix: F64  # (n_g, K+1, 3): sum_{k>=k0} G_g[k] u_0[k]
    u0sq_suffix: F64  # (K+1,): dt sum_{k>=k0} u_0[k]^2
    leader_traj: F64  # (K+1, 3): the leader's state on the grid (env arithmetic)
    coeffs: StepCoefficients  # per vehicle (N+1,), exactly the env's
    _cache: dict[tuple[object, ...], F64] = field(default_factory=dict, repr=False)

    @property
    def n_followers(self) -> int:
        return int(self.tau.size - 1)

    @property
    def n_groups(self) -> int:
        return int(self.group_tau.size)

    @property
    def followers_homogeneous(self) -> bool:
        """All followers share one lag."""
        return bool(np.all(self.tau[1:] == self.tau[1]))

    # ------------------------------------------------------------- free response
    def free(self, g: int, k0: int) -> F64:
        """e^{(T - t_k0) A_g}, (3, 3)."""
        return dynamics.expA(self.group_tau[g], (self.n_steps - k0) * self.dt)

    # ------------------------------------------------------------- gramians
    def gamma(self, a: int, b: int, k0: int, time_model: str) -> F64:
        """Gamma_ab(k0) of the module docstring, (3, 3), for ``time_model`` in
        {"discrete", "continuous"}; cached."""
        key = (time_model, a, b, k0)
        out = self._cache.get(key)
        if out is not None:
            return out
        if time_model == "discrete":
            if a == b:
                out = self.W_suffix[a, k0] / self.dt
            else:
                out = np.einsum("kj,kl->jl", self.G[a, k0:], self.G[b, k0:]) / self.dt
        else:
            s = (self.n_steps - k0) * self.dt
            out = gramian_batch(self.group_tau[a], self.group_tau[b], np.array([s]))[0]
        out.setflags(write=False)
        if len(self._cache) > 100_000:
            self._cache.clear()
        self._cache[key] = out
        return out

    def psi_table(self, g: int, s: F64) -> F64:
        """Psi_g(s) (eq. Psi) for an array of s, (len(s), 3, 3)."""
        return gramian_batch(self.group_tau[g], self.group_tau[g], s)


def _reachability_closed_form(Bd: F64, group_tau: F64, K: int, dt: float) -> F64:
    m = (K - 1 - np.arange(K)) * dt  # (K,)
    E = dynamics.expA(group_tau[:, None], m[None, :])  # (n_g, K, 3, 3)
    return np.einsum("gkij,gj->gki", E, Bd)


@functools.lru_cache(maxsize=16)
def make_tables(config: PlatoonConfig) -> GameTables:
    """Build (and cache per config) the :class:`GameTables` of ``config``."""
    K, dt = config.n_steps, config.dt
    tau: F64 = np.array([config.leader_tau, *np.asarray(config.tau, dtype=float)])
    group_tau, gidx = np.unique(tau, return_inverse=True)
    _, Bd = dynamics.zoh(group_tau, dt)
    G = _reachability_closed_form(Bd, group_tau, K, dt)
    GG = np.einsum("gkj,gkl->gkjl", G, G)
    W_suffix = np.zeros((group_tau.size, K + 1, 3, 3))
    W_suffix[:, :K] = np.cumsum(GG[:, ::-1], axis=1)[:, ::-1]
    u0 = np.zeros(K) if config.leader_accel is None else np.array(config.leader_accel)
    L_suffix = np.zeros((group_tau.size, K + 1, 3))
    L_suffix[:, :K] = np.cumsum((G * u0[None, :, None])[:, ::-1], axis=1)[:, ::-1]
    u0sq = np.zeros(K + 1)
    u0sq[:K] = dt * np.cumsum((u0**2)[::-1])[::-1]
    coeffs = dynamics.step_coefficients(tau, dt)
    lead_c = StepCoefficients(coeffs.dt, *(np.asarray(a)[:1] for a in coeffs[1:]))
    lead = dynamics.integrate_zoh(config.x0[:1].copy(), u0[:, None], lead_c)[:, 0, :]
    spacing_hat = np.zeros((config.n_followers, 3))
    spacing_hat[:, 0] = config.spacing
    safe_hat = np.zeros((config.n_followers, 3))
    safe_hat[:, 0] = config.safe_distance
    tables = GameTables(
        config=config,
        n_steps=K,
        dt=dt,
        horizon=config.horizon,
        tau=tau,
        group_tau=group_tau,
        gidx=gidx.astype(np.int64),
        spacing_hat=spacing_hat,
        safe_hat=safe_hat,
        omega=np.array(config.omega),
        mu=np.array(config.mu),
        epsilon=config.epsilon,
        u0=u0,
        G=G,
        W_suffix=W_suffix,
        L_suffix=L_suffix,
        u0sq_suffix=u0sq,
        leader_traj=lead,
        coeffs=coeffs,
    )
    for a in (tau, group_tau, tables.gidx, spacing_hat, safe_hat, tables.omega, tables.mu,
              u0, G, W_suffix, L_suffix, u0sq, lead):
        a.setflags(write=False)
    return tables
