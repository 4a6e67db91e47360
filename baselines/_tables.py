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
from numpy.typing import NDArray

from platoon_env import dynamics
from platoon_env.config import PlatoonConfig
from platoon_env.dynamics import StepCoefficients

F64 = NDArray[np.float64]


def expm_batch(M: F64) -> F64:
    """e^M for a stack of small matrices M (..., d, d), in numpy only.

    Scaling and squaring with a degree-18 Taylor polynomial on M / 2^s, |M / 2^s|_1 <= 1/2
    (truncation < 1e-22). Used instead of ``scipy.linalg.expm`` on stacks of 3x3 to 6x6
    matrices, whose per-matrix BLAS calls are ~100x slower when the CPUs are shared.
    """
    M = np.asarray(M, dtype=float)
    d = M.shape[-1]
    norm = np.abs(M).sum(axis=-2).max(axis=-1)  # 1-norm per matrix
    smax = int(np.ceil(np.log2(max(float(norm.max(initial=0.0)) / 0.5, 1.0))))
    X = M / 2.0**smax
    eye = np.broadcast_to(np.eye(d), M.shape)
    E = eye.copy()
    for j in range(18, 0, -1):
        E = eye + (X @ E) / j
    for _ in range(smax):
        E = E @ E
    return np.asarray(E, dtype=float)


def gramian_batch(tau_a: float, tau_b: float, s: F64) -> F64:
    """int_0^s e^{(s-r)A_a} B_a B_b^T e^{(s-r)A_b^T} dr for an array of s: (len(s), 3, 3).

    Batched form of :func:`platoon_env.dynamics.cross_gramian`: Van Loan's block
    exponential expm([[A_a, B_a B_b^T], [0, -A_b^T]] h) = [[., F12], [0, .]], W(h) =
    F12 e^{h A_b^T}, on h = s / 2^n <= min(tau) / 2 (for larger h, F12 grows like
    e^{h/tau} and the product loses ~1e-6 to cancellation), then n doublings
    W(2h) = e^{hA_a} W(h) e^{hA_b^T} + W(h). Tested against mpmath quadrature.
    """
    s = np.asarray(s, dtype=float).reshape(-1)
    Aa, Ba = dynamics.continuous_matrices(tau_a)
    Ab, Bb = dynamics.continuous_matrices(tau_b)
    M = np.zeros((6, 6))
    M[:3, :3] = Aa
    M[:3, 3:] = np.outer(Ba, Bb)
    M[3:, 3:] = -Ab.T
    smax = float(s.max()) if s.size else 0.0
    n = max(0, int(np.ceil(np.log2(max(smax / (0.5 * min(tau_a, tau_b)), 1.0)))))
    h = s / 2**n
    E = expm_batch(M[None] * h[:, None, None])
    W: F64 = E[:, :3, 3:] @ np.linalg.inv(E[:, 3:, 3:])  # F22^{-1} = e^{h A_b^T}
    Ea, Eb = dynamics.expA(tau_a, h), dynamics.expA(tau_b, h)
    for _ in range(n):
        W = Ea @ W @ np.swapaxes(Eb, -1, -2) + W
        Ea, Eb = Ea @ Ea, Eb @ Eb
    if tau_a == tau_b:
        W = 0.5 * (W + np.swapaxes(W, -1, -2))
    return W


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
        elif a == b:
            out = self.psi_remaining(a)[k0]
        else:
            s = (self.n_steps - k0) * self.dt
            out = gramian_batch(self.group_tau[a], self.group_tau[b], np.array([s]))[0]
        out.setflags(write=False)
        if len(self._cache) > 100_000:
            self._cache.clear()
        self._cache[key] = out
        return out

    def psi_remaining(self, g: int) -> F64:
        """Psi_g(T - t_k0) for every k0 = 0..K, (K+1, 3, 3): computed once, on first use
        (so that continuous-time re-solves only look it up)."""
        key = ("psi_remaining", g)
        out = self._cache.get(key)
        if out is None:
            s = (self.n_steps - np.arange(self.n_steps + 1, dtype=float)) * self.dt
            out = self.psi_table(g, np.asarray(s, dtype=float))
            out.setflags(write=False)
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
