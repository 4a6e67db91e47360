"""The performance indices (PIs) of the platoon game, as pure batched functions.

For follower i, with the relative error state (proof of Theorem 1)::

    y_i = x_{i-1} - x_i - d_hat_i,   d_hat_i = [d_i, 0, 0]^T,   r_hat_i = [r_i, 0, 0]^T

the PI of eq. (cost) is ``J_i = omega_i |y_i(T)|^2 + int_0^T effort_i dt`` with
``effort_i = u_i^2`` ("absolute", the paper's eq. cost) or ``(u_{i-1} - u_i)^2``
("relative", the integrand the proof of Theorem 1 actually minimises). With collision
avoidance (eq. cost-col) the term::

    c_i(y) = 1 / (mu_i |y + d_hat_i - r_hat_i|^2 + epsilon)

is added at t = T ("terminal") or integrated over [0, T] ("running"). Note that
y + d_hat - r_hat = x_{i-1} - x_i - r_hat. The collision-risk function of eq. (func-f)
is ``f_i(y) = c_i(y)^2``.

For piecewise-constant inputs on a grid of step dt the effort integral is exact:
``dt * sum_k effort_i[k]``; the running collision term is integrated with the
trapezoidal rule on the same grid (its integrand is not polynomial in t).

:func:`errors`, :func:`gaps` and the collision term (:func:`collision_offset`,
:func:`collision_value`, :func:`collision_term`) are written against the Array-API
namespace of their inputs (:func:`namespace`), so the reference step
(:mod:`platoon_env.core.step`) runs them on numpy and on ``jax.numpy`` arrays alike.
"""

from __future__ import annotations

from typing import Any, TypeVar, overload

import numpy as np
from array_api_compat import array_namespace
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]
#: a cost: one Python float or an array of them (the float path of one platoon and the
#: solvers' scalar costs use the same sums as the batched arrays)
Cost = TypeVar("Cost", float, F64)


_NUMPY_TYPES = (np.ndarray, np.generic, float, int, list, tuple)


#: numpy's Array-API namespace: numpy itself from numpy 2, whose main namespace is the
#: standard's; before (the declared floor is numpy 1.23), array_api_compat's wrapper of it,
#: which adds the standard's names (``concat``, ``astype``, ...) around the same functions.
NUMPY_NAMESPACE: Any = np if hasattr(np, "concat") else array_namespace(np.zeros(0))


def namespace(*arrays: Any) -> Any:
    """The Array-API namespace of ``arrays``: :data:`NUMPY_NAMESPACE` when none is another
    library's array (this skips ``array_api_compat.array_namespace``'s dispatch, a few
    microseconds, on the sim's hot path), else ``array_namespace`` of those arrays
    (``jax.numpy`` for JAX arrays). Callers test ``xp is NUMPY_NAMESPACE`` for numpy's
    in-place fast paths."""
    others = [a for a in arrays if a is not None and not isinstance(a, _NUMPY_TYPES)]
    return array_namespace(*others) if others else NUMPY_NAMESPACE


def errors(x: F64, spacing: ArrayLike) -> F64:
    """y_i = x_{i-1} - x_i - d_hat_i for i = 1..N: (..., N, 3) from x (..., N+1, 3).

    numpy subtracts d_i in place from the fresh difference, which keeps x's memory
    layout (the order, and so the last bits, of numpy's three-term reductions downstream
    follow it); immutable arrays get the same values by a concatenation."""
    xp = namespace(x, spacing)
    y = x[..., :-1, :] - x[..., 1:, :]
    if xp is NUMPY_NAMESPACE:
        y[..., 0] -= np.asarray(spacing, dtype=float)
        return y
    d = xp.asarray(spacing, dtype=y.dtype)
    return xp.concat([y[..., :1] - d[..., None], y[..., 1:]], axis=-1)


def gaps(x: F64) -> F64:
    """Bumper gaps p_{i-1} - p_i, (..., N) [m]."""
    return x[..., :-1, 0] - x[..., 1:, 0]


def effort_rate(u: F64, mode: str) -> F64:
    """Integrand of the effort term for inputs u (..., N+1) (leader first): (..., N)."""
    if mode == "absolute":
        return u[..., 1:] ** 2
    return (u[..., :-1] - u[..., 1:]) ** 2


def terminal_error_cost(y: F64, omega: ArrayLike) -> F64:
    """omega_i |y_i|^2, (..., N)."""
    return np.asarray(omega) * np.einsum("...j,...j->...", y, y)


def collision_term(
    y: F64, spacing: ArrayLike, safe: ArrayLike, mu: ArrayLike, epsilon: float
) -> F64:
    """c_i(y) = 1 / (mu_i |y_i + d_hat_i - r_hat_i|^2 + epsilon) of eq. (cost-col), (..., N),
    at the errors y (..., N, 3): :func:`collision_value` at :func:`collision_offset`."""
    xp = namespace(y, spacing, safe, mu)
    if xp is NUMPY_NAMESPACE:
        shift = np.asarray(spacing, dtype=float) - np.asarray(safe, dtype=float)
    else:
        shift = xp.asarray(spacing, dtype=y.dtype) - xp.asarray(safe, dtype=y.dtype)
    return collision_value(collision_offset(y, shift), xp.asarray(mu), epsilon)


def collision_risk(
    y: F64, spacing: ArrayLike, safe: ArrayLike, mu: ArrayLike, epsilon: float
) -> F64:
    """f(y_i) of eq. (func-f): 1 / (mu_i |y_i + d_hat_i - r_hat_i|^2 + epsilon)^2."""
    return collision_term(y, spacing, safe, mu, epsilon) ** 2


def trapezoid(c: F64, dt: float) -> F64:
    """int_0^T c(t) dt by the trapezoidal rule on the grid t_k = k dt, for samples
    c (K+1, ...) (leading axis = time): dt (sum_k c_k - (c_0 + c_K) / 2)."""
    return dt * (c.sum(axis=0) - 0.5 * (c[0] + c[-1]))


def pi_total(effort: Cost, terminal: Cost, collision: Cost, penalty: Cost | None = None
             ) -> Cost:
    """J_i = effort + terminal + collision (+ the env's collision penalty), summed in this
    order by every evaluator (floating-point sums depend on the order), on floats or
    arrays alike."""
    total = effort + terminal + collision
    return total if penalty is None else total + penalty


def performance_index(
    traj: F64,
    u: F64,
    *,
    dt: float,
    spacing: ArrayLike,
    safe: ArrayLike,
    omega: ArrayLike,
    mu: ArrayLike,
    epsilon: float,
    effort: str = "absolute",
    collision_avoidance: str = "off",
) -> dict[str, F64]:
    """PI components of every follower from a sampled trajectory (reference evaluator).

    Args:
        traj: (K+1, ..., N+1, 3) states on the grid t_k = k dt.
        u: (K, ..., N+1) piecewise-constant inputs, leader first.

    Returns:
        dict of (..., N) arrays: ``effort``, ``terminal`` (omega |y(T)|^2), ``collision``
        (the CA term; 0 when off) and ``total``.
    """
    y = errors(traj, spacing)
    eff = dt * effort_rate(u, effort).sum(axis=0)
    term = terminal_error_cost(y[-1], omega)
    if collision_avoidance == "off":
        ca = np.zeros_like(term)
    elif collision_avoidance == "terminal":
        ca = collision_term(y[-1], spacing, safe, mu, epsilon)
    else:
        ca = trapezoid(collision_term(y, spacing, safe, mu, epsilon), dt)
    return {"effort": eff, "terminal": term, "collision": ca,
            "total": pi_total(eff, term, ca)}


# --- the collision term c(y), its gradient and Hessian, written once ---------------------
# Every solver evaluates c at the shifted error z = y + d_hat - r_hat (position entry
# y_p + d - r, the others unchanged), so these functions take z. With
# c = 1 / (mu |z|^2 + epsilon):
#     grad c = g z,   Hess c = g I + h z z^T,   g = -2 mu c^2,   h = 8 mu^2 c^3.


def collision_offset(y: F64, shift: ArrayLike) -> F64:
    """z = y + d_hat - r_hat, (..., 3), a new array.

    Args:
        y: (..., 3) relative errors [m, m/s, m/s^2].
        shift: d - r [m], broadcasting against ``y[..., 0]``.
    """
    xp = namespace(y, shift)
    # numpy: in place on a fresh copy, which keeps y's layout (see :func:`errors`)
    if xp is NUMPY_NAMESPACE:
        z = np.array(y, dtype=float)
        z[..., 0] += shift
        return z
    s = xp.asarray(shift, dtype=y.dtype)
    return xp.concat([y[..., :1] + s[..., None], y[..., 1:]], axis=-1)


def collision_value(z: F64, mu: ArrayLike, epsilon: float) -> F64:
    """c = 1 / (mu |z|^2 + epsilon) of eq. (cost-col), (...), at z (..., 3) (see
    :func:`collision_offset`); mu broadcasts against ``z[..., 0]``.

    |z|^2 is summed over the last axis in index order (numpy's reduction of three
    entries), the order :func:`collision_derivatives` does not keep."""
    xp = namespace(z, mu)
    m = mu if xp is NUMPY_NAMESPACE else xp.asarray(mu)
    return xp.asarray(1.0 / (m * xp.sum(z * z, axis=-1) + epsilon))


@overload
def collision_coefficients(c: float, mu: float) -> tuple[float, float]: ...
@overload
def collision_coefficients(c: F64, mu: F64 | float) -> tuple[F64, F64]: ...
def collision_coefficients(c: F64 | float, mu: F64 | float) -> tuple[F64 | float, F64 | float]:
    """(g, h) with grad c = g z and Hess c = g I + h z z^T: g = -2 mu c^2, h = 8 mu^2 c^3,
    elementwise for c from :func:`collision_value` (or a scalar c; mu broadcasts)."""
    return -2.0 * mu * c * c, 8.0 * mu * mu * c**3


def collision_derivatives(z: F64, mu: float, epsilon: float) -> tuple[float, F64, F64]:
    """c, grad c (3,) and Hess c (3, 3) at one point z (3,) (:func:`collision_offset`),
    with |z|^2 = z @ z (a dot product: the last bits may differ from
    :func:`collision_value`, which sums the squares in order)."""
    c = 1.0 / (mu * float(z @ z) + epsilon)
    g, h = collision_coefficients(c, mu)
    return c, g * z, g * np.eye(3) + h * np.outer(z, z)


def trapezoid_weights(n_steps: int, dt: float) -> F64:
    """(K+1,) weights w, w_0 = w_K = dt/2 and w_k = dt otherwise: ``w @ c`` is the
    trapezoidal rule of :func:`trapezoid` for samples c (K+1,) (the same sum, in another
    order, so the last bits may differ)."""
    w = np.full(n_steps + 1, float(dt))
    w[0] = w[-1] = 0.5 * dt
    return w
