"""Third-order linearised longitudinal dynamics and their exact discretisation.

Each vehicle i (paper, eq. dynamics)::

    p_i' = v_i,   v_i' = a_i,   tau_i a_i' + a_i = u_i
    x_i' = A_i x_i + B_i u_i,   A_i = [[0, 1, 0], [0, 0, 1], [0, 0, -1/tau_i]],
                                B_i = [0, 0, 1/tau_i]^T

With the input held constant over a step of length dt (zero-order hold) the exact
discrete map is ``x_{k+1} = Ad x_k + Bd u_k`` with ``[[Ad, Bd], [0, 1]] =
expm([[A, B], [0, 0]] dt)``. Because A has the same sparsity for every tau, Ad is upper
triangular with ones on the first two diagonal entries; :func:`propagate` applies it
component-wise, which is what makes a batched step cheap. Everything here is pure numpy/
scipy and batched over leading axes.

Arrays: states ``x`` are ``(..., n_vehicles, 3)`` [m, m/s, m/s^2]; inputs ``u`` are
``(..., n_vehicles)`` [m/s^2].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def continuous_matrices(tau: ArrayLike) -> tuple[F64, F64]:
    """A (..., 3, 3) and B (..., 3) of eq. (dynamics) for engine lags ``tau`` (...)."""
    tau = np.asarray(tau, dtype=float)
    A = np.zeros(tau.shape + (3, 3))
    A[..., 0, 1] = 1.0
    A[..., 1, 2] = 1.0
    A[..., 2, 2] = -1.0 / tau
    B = np.zeros(tau.shape + (3,))
    B[..., 2] = 1.0 / tau
    return A, B


def zoh(tau: ArrayLike, dt: float) -> tuple[F64, F64]:
    """Exact zero-order-hold discretisation: Ad (..., 3, 3), Bd (..., 3).

    Computed as the matrix exponential of the augmented 4x4 matrix [[A, B], [0, 0]] dt.
    """
    A, B = continuous_matrices(tau)
    M = np.zeros(A.shape[:-2] + (4, 4))
    M[..., :3, :3] = A * dt
    M[..., :3, 3] = B * dt
    E = scipy.linalg.expm(M)
    return np.ascontiguousarray(E[..., :3, :3]), np.ascontiguousarray(E[..., :3, 3])


def expA(tau: ArrayLike, s: ArrayLike) -> F64:
    """Closed form of e^{sA} (..., 3, 3), broadcasting ``tau`` against ``s``.

    e^{sA} = [[1, s, tau^2 (e^{-s/tau} - 1 + s/tau)],
              [0, 1, tau (1 - e^{-s/tau})],
              [0, 0, e^{-s/tau}]]
    """
    tau, s = np.broadcast_arrays(np.asarray(tau, dtype=float), np.asarray(s, dtype=float))
    c0, c1, c2 = lag_entries(tau, s)
    out = np.zeros(tau.shape + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 1, 1] = 1.0
    out[..., 0, 1] = s
    out[..., 0, 2] = c0
    out[..., 1, 2] = c1
    out[..., 2, 2] = c2
    return out


def lag_entries(tau: ArrayLike, s: ArrayLike) -> tuple[F64, F64, F64]:
    """The entries of e^{sA} that depend on the lag (column 2 of :func:`expA`):
    c0 = tau^2 (e^{-s/tau} - 1 + s/tau), c1 = tau (1 - e^{-s/tau}), c2 = e^{-s/tau},
    broadcasting ``tau`` against ``s`` (no (..., 3, 3) temporaries)."""
    tau, s = np.broadcast_arrays(np.asarray(tau, dtype=float), np.asarray(s, dtype=float))
    e = np.exp(-s / tau)
    return tau * tau * (e - 1.0) + tau * s, tau * (1.0 - e), e


def psi(tau: float, t: float) -> F64:
    """Psi(t) = int_0^t e^{(t-s)A} B B^T e^{(t-s)A^T} ds of eq. (Psi), (3, 3).

    See :func:`cross_gramian` (Van Loan's method with doubling); symmetrised.
    """
    P = cross_gramian(tau, tau, t)
    return 0.5 * (P + P.T)


def _van_loan(Aa: F64, Ba: F64, Ab: F64, Bb: F64, h: float) -> F64:
    """Van Loan: expm([[A_a, B_a B_b^T], [0, -A_b^T]] h) = [[F11, F12], [0, F22]] with
    F12 = int_0^h e^{(h-s)A_a} B_a B_b^T e^{-s A_b^T} ds, so the gramian is F12 e^{h A_b^T}."""
    M = np.zeros((6, 6))
    M[:3, :3] = Aa
    M[:3, 3:] = np.outer(Ba, Bb)
    M[3:, 3:] = -Ab.T
    E = scipy.linalg.expm(M * h)
    out: F64 = E[:3, 3:] @ scipy.linalg.expm(Ab * h).T
    return out


def cross_gramian(tau_a: float, tau_b: float, t: float) -> F64:
    """int_0^t e^{(t-s)A_a} B_a B_b^T e^{(t-s)A_b^T} ds, (3, 3).

    Equals Psi(t) of eq. (Psi) when tau_a == tau_b; the cross term is needed for
    heterogeneous platoons. Van Loan's block exponential loses accuracy when t/tau is
    large (e^{-tA^T} grows like e^{t/tau}), so it is applied on a short interval
    h = t / 2^n <= min(tau) / 2 and doubled n times with the exact identity
    ``W(2h) = e^{hA_a} W(h) e^{hA_b^T} + W(h)``.
    """
    Aa, Ba = continuous_matrices(tau_a)
    Ab, Bb = continuous_matrices(tau_b)
    if t == 0:
        return np.zeros((3, 3))
    n = max(0, int(np.ceil(np.log2(max(t / (0.5 * min(tau_a, tau_b)), 1.0)))))
    h = t / 2**n
    W = _van_loan(Aa, Ba, Ab, Bb, h)
    Ea, Eb = expA(tau_a, h), expA(tau_b, h)
    for _ in range(n):
        W = Ea @ W @ Eb.T + W
        Ea, Eb = Ea @ Ea, Eb @ Eb
    return W


class StepCoefficients(NamedTuple):
    """The non-trivial entries of Ad and Bd per vehicle, shapes (n_vehicles,).

    p' = p + dt v + pa a + pu u;  v' = v + va a + vu u;  a' = aa a + au u.
    """

    dt: float
    pa: F64
    va: F64
    aa: F64
    pu: F64
    vu: F64
    au: F64


def step_coefficients(tau: ArrayLike, dt: float) -> StepCoefficients:
    """Extract the structured ZOH coefficients from :func:`zoh` (computed once per config)."""
    Ad, Bd = zoh(tau, dt)
    return StepCoefficients(
        dt=float(dt),
        pa=Ad[..., 0, 2].copy(),
        va=Ad[..., 1, 2].copy(),
        aa=Ad[..., 2, 2].copy(),
        pu=Bd[..., 0].copy(),
        vu=Bd[..., 1].copy(),
        au=Bd[..., 2].copy(),
    )


def propagate(x: F64, u: F64, c: StepCoefficients) -> F64:
    """One exact ZOH step for a batch: x (..., n_vehicles, 3), u (..., n_vehicles).

    Equal to ``einsum('vij,...vj->...vi', Ad, x) + u[..., None] * Bd`` (tested), using
    the structure of Ad and Bd so that no 3x3 products are formed.
    """
    p = x[..., 0]
    v = x[..., 1]
    a = x[..., 2]
    out = np.empty_like(x)
    out[..., 0] = p + c.dt * v + c.pa * a + c.pu * u
    out[..., 1] = v + c.va * a + c.vu * u
    out[..., 2] = c.aa * a + c.au * u
    return out


def reachability(Ad: F64, Bd: F64, n_steps: int) -> F64:
    """G (..., n_steps, 3) with G[k] = Ad^{K-1-k} Bd, so x_K = Ad^K x_0 + sum_k G[k] u_k."""
    G = np.empty(Ad.shape[:-2] + (n_steps, 3))
    g = Bd.copy()
    for k in range(n_steps - 1, -1, -1):
        G[..., k, :] = g
        g = np.einsum("...ij,...j->...i", Ad, g)
    return G


def matrix_power(Ad: F64, n: int) -> F64:
    """Ad^n, batched over leading axes."""
    return np.linalg.matrix_power(Ad, n)


def integrate_zoh(x0: F64, u: F64, c: StepCoefficients) -> F64:
    """Trajectory (n_steps + 1, ..., n_vehicles, 3) of the ZOH system under inputs
    u (n_steps, ..., n_vehicles)."""
    traj = np.empty((u.shape[0] + 1,) + np.shape(x0))
    traj[0] = x0
    for k in range(u.shape[0]):
        traj[k + 1] = propagate(traj[k], u[k], c)
    return traj


def expm_batch(M: F64) -> F64:
    """e^M for a stack of small matrices M (..., d, d), in numpy only.

    Scaling and squaring with a degree-18 Taylor polynomial on M / 2^s, |M / 2^s|_1 <= 1/2
    (truncation < 1e-22). Used instead of ``scipy.linalg.expm`` on stacks of 3x3 to 6x6
    matrices: a few stacked matmuls for the whole stack instead of a scipy call, with its
    own small BLAS calls, per matrix.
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

    Batched form of :func:`platoon_env.core.dynamics.cross_gramian`: Van Loan's block
    exponential expm([[A_a, B_a B_b^T], [0, -A_b^T]] h) = [[., F12], [0, .]], W(h) =
    F12 e^{h A_b^T}, on h = s / 2^n <= min(tau) / 2 (for larger h, F12 grows like
    e^{h/tau} and the product loses ~1e-6 to cancellation), then n doublings
    W(2h) = e^{hA_a} W(h) e^{hA_b^T} + W(h); ``scipy.integrate.quad_vec`` of the integrand
    is the independent reference.
    """
    s = np.asarray(s, dtype=float).reshape(-1)
    Aa, Ba = continuous_matrices(tau_a)
    Ab, Bb = continuous_matrices(tau_b)
    M = np.zeros((6, 6))
    M[:3, :3] = Aa
    M[:3, 3:] = np.outer(Ba, Bb)
    M[3:, 3:] = -Ab.T
    smax = float(s.max()) if s.size else 0.0
    n = max(0, int(np.ceil(np.log2(max(smax / (0.5 * min(tau_a, tau_b)), 1.0)))))
    h = s / 2**n
    E = expm_batch(M[None] * h[:, None, None])
    W: F64 = E[:, :3, 3:] @ np.linalg.inv(E[:, 3:, 3:])  # F22^{-1} = e^{h A_b^T}
    Ea, Eb = expA(tau_a, h), expA(tau_b, h)
    for _ in range(n):
        W = Ea @ W @ np.swapaxes(Eb, -1, -2) + W
        Ea, Eb = Ea @ Ea, Eb @ Eb
    if tau_a == tau_b:
        W = 0.5 * (W + np.swapaxes(W, -1, -2))
    return W


def input_response(tau: float, s: F64) -> F64:
    """e^{sA} B, (len(s), 3): the state response at lag s to a unit impulse of u."""
    s = np.asarray(s, dtype=float).reshape(-1)
    E = expA(tau, s)
    return E[..., :, 2] / tau


def zoh_batch(tau: float, sigma: F64) -> tuple[F64, F64]:
    """Exact ZOH maps Ad (len(sigma), 3, 3), Bd (len(sigma), 3) for steps of lengths
    ``sigma`` (numpy-only :func:`expm_batch`; :func:`zoh` uses scipy's expm)."""
    A, B = continuous_matrices(tau)
    M = np.zeros((4, 4))
    M[:3, :3] = A
    M[:3, 3] = B
    E = expm_batch(M[None] * np.asarray(sigma, dtype=float).reshape(-1, 1, 1))
    return E[:, :3, :3], E[:, :3, 3]


def reachability_closed_form(Bd: F64, tau: F64, n_steps: int, dt: float) -> F64:
    """G (n_g, K, 3) with G[g, k] = e^{(K-1-k) dt A_g} Bd_g = Ad_g^{K-1-k} Bd_g, from the
    closed form of e^{sA} (:func:`expA`) for lags ``tau`` (n_g,) and Bd (n_g, 3).

    The same matrix as :func:`reachability` (which multiplies Ad out step by step);
    the two differ in the last bits only, and each solver keeps the one it was
    validated with."""
    m = (n_steps - 1 - np.arange(n_steps)) * dt  # (K,)
    E = expA(np.asarray(tau)[:, None], m[None, :])  # (n_g, K, 3, 3)
    return np.einsum("gkij,gj->gki", E, Bd)
