"""Vehicle i's PI as a function of its own inputs alone, by convolution.

With the others' inputs held at realised values (trajectory X (K+1, N+1, 3), inputs
u_full (K, N+1), leader first), follower i's errors are affine in its inputs u (K,)::

    y(k) = y_free(k) - sum_{j<k} h[k-1-j] u_j,     h[m] = Ad_i^m Bd_i

(y_free: the errors under u = 0). :class:`ConvolutionProblem` evaluates J_i and its
gradient (an adjoint by correlation) without any code of the Riccati-Newton solver, so
the certificates (:mod:`platoon_env.baselines.collision.certificates`) and the independent NashConv
(:mod:`platoon_env.baselines.collision.independent`) are built on it; long horizons convolve by FFT.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from platoon_env.baselines.collision.problem import F64, collision_weights
from platoon_env.core import game
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.model import model_of

__all__ = ["ConvolutionProblem", "convolution_problem"]


def _impulse(Ad: F64, Bd: F64, K: int) -> F64:
    """h (K, 3), h[m] = Ad^m Bd: ``dynamics.reachability`` reversed, multiplied out by
    matmul instead of einsum (the same product; the last bits differ, and the
    certificates and the independent NashConv are defined on this one)."""
    h = np.empty((K, 3))
    v = Bd.copy()
    for m in range(K):
        h[m] = v
        v = Ad @ v
    return h


_FFT_MIN = 128  # longer horizons convolve by FFT


@dataclass(frozen=True)
class ConvolutionProblem:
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
        """Errors y (K+1, 3) under inputs u (K,)."""
        K = u.size
        if K > _FFT_MIN:
            conv = scipy.signal.fftconvolve(self.h, u[:, None], axes=0)[:K]
        else:
            conv = np.stack([np.convolve(self.h[:, c], u)[:K] for c in range(3)], axis=1)
        y = self.y_free.copy()
        y[1:] -= conv
        return y

    def cost_grad(self, u: F64) -> tuple[float, F64]:
        """(J_i(u), dJ_i/du (K,))."""
        y = self.y(u)
        z = game.collision_offset(y, self.shift)
        c = game.collision_value(z, self.mu, self.eps)
        J = game.pi_total(float(self.dt * np.sum((u - self.a) ** 2)),
                          float(self.omega * (y[-1] @ y[-1])), float(self.rho @ c))
        gc, _ = game.collision_coefficients(c, self.mu)
        gy = (gc * self.rho)[:, None] * z  # dJ/dy (K+1, 3)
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


def convolution_problem(
    config: PlatoonConfig, i: int, X: F64, u_full: F64, mode: str, effort: str
) -> ConvolutionProblem:
    """Vehicle i's problem given the realised trajectory X (K+1, N+1, 3) and inputs
    u_full (K, N+1) of everybody (leader first)."""
    K = u_full.shape[0]
    m = model_of(config)
    Ad_all, Bd_all, _ = m.zoh_tables
    Ad, Bd = Ad_all[i], Bd_all[i]
    own_free = np.empty((K + 1, 3))
    v = X[0, i].copy()
    for k in range(K + 1):
        own_free[k] = v
        v = Ad @ v
    y_free = X[:, i - 1] - own_free
    y_free[:, 0] -= m.spacing[i - 1]
    a = u_full[:, i - 1] if effort == "relative" else np.zeros(K)
    return ConvolutionProblem(
        h=_impulse(Ad, Bd, K), y_free=y_free, a=a, omega=float(m.omega[i - 1]),
        mu=float(m.mu[i - 1]), eps=config.epsilon,
        shift=float(m.spacing[i - 1] - m.safe[i - 1]),
        rho=collision_weights(mode, K, config.dt), dt=config.dt,
    )
