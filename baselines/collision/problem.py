"""The data of one (sub-)horizon of the collision-avoidance game, as the solvers see it.

:func:`make_game` checks the arguments once and gathers, for the horizon [k0 dt, T]
from a state x0, the per-vehicle ZOH tables (``platoon_env.core.model.Model.zoh_tables``),
the weights, the leader's inputs and the weights rho_k of c(y_k) in J_i
(:func:`collision_weights`) into a read-only :class:`CollisionGame`. Vehicles are
indexed leader first (0 = leader, 1..N the followers); followers' arrays (N,) are
indexed i - 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import game
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.dynamics import StepCoefficients, integrate_zoh, matrix_power
from platoon_env.core.model import model_of

__all__ = [
    "CollisionGame",
    "CollisionNashError",
    "Effort",
    "F64",
    "Mode",
    "VehicleReport",
    "absolute",
    "collision_weights",
    "error_trajectory",
    "integrate",
    "make_game",
    "within_tolerance",
]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleReport:
    """Convergence report of one follower's best response at the equilibrium.

    Attributes:
        vehicle: i (1..N).
        iterations: Newton iterations in which this vehicle's residual exceeded its
            tolerance ``tol (1 + residual_scale)`` (terminal/off: Newton iterations
            polishing the selected 3-dim root).
        residual: first-order residual ``max_k |dJ_i/du_{i,k}| / (2 dt)`` [m/s^2] at the
            returned equilibrium, computed from the integrated trajectory.
        residual_scale: S_i, the size of the two terms whose difference is that
            residual, dJ_i/du_{i,k} = 2 dt (u_{i,k} - a_{i,k}) - Bd_i . lambda_i(k+1)
            (the costate lambda_i carries omega_i y_i(K) and the mu-terms rho_k grad c):
            ``S_i = max_k max(|u_{i,k} - a_{i,k}|, |Bd_i . lambda_i(k+1)| / (2 dt))``
            [m/s^2]. The vehicle has converged when residual <= tol (1 + S_i)
            (:func:`within_tolerance`).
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
    residual_scale: float
    gradient_inf: float
    min_curvature: float
    n_stationary: int
    candidate_costs: tuple[float, ...]
    cost_gap: float
    max_abs_u: float
Mode = Literal["off", "terminal", "running"]
Effort = Literal["absolute", "relative"]


class CollisionNashError(RuntimeError):
    """The numerical equilibrium could not be computed to the requested tolerance.

    ``report`` holds the per-vehicle :class:`VehicleReport`
    list when available.
    """

    def __init__(self, message: str, report: Sequence[VehicleReport] | None = None) -> None:
        super().__init__(message)
        self.report = tuple(report or ())


@dataclass(frozen=True)
class CollisionGame:
    """Everything the solvers need about one (sub-)horizon of the game (read-only)."""

    K: int  # steps in the solved horizon
    dt: float
    n: int  # followers
    Ad: F64  # (N+1, 3, 3) leader first
    Bd: F64  # (N+1, 3)
    G: F64  # (N+1, K, 3)  G[i, k] = Ad_i^{K-1-k} Bd_i
    AdK: F64  # (N+1, 3, 3)  Ad_i^K
    coeffs: StepCoefficients  # (N+1,)
    x0: F64  # (N+1, 3), positions relative to ``origin``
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
    origin: float = 0.0  # [m] the leader's position at step k0, subtracted from x0


def within_tolerance(
    residual: F64 | float, scale: F64 | float, tol: float
) -> NDArray[np.bool_]:
    r"""Convergence test of every solver in this package, relative to the problem's scale:

    .. math::

        \text{residual} \le \text{tol}\,(1 + S)

    with S the size of the terms the residual is the difference of, in the residual's
    unit (the first-order residual: :attr:`VehicleReport.residual_scale` [m/s^2]; the
    terminal 3-dim equation: max(|e|, |e_free|, |W lambda|) [m]). Relative to S where S
    > 1 (far-apart vehicles, stiff weights: the round-off of a difference of large terms
    scales with them), absolute (tol itself) below: the ``atol = rtol = tol`` of
    ``numpy.isclose``.
    """
    return np.asarray(np.asarray(residual) <= tol * (1.0 + np.asarray(scale)))


def collision_weights(mode: str, K: int, dt: float) -> F64:
    """rho (K+1,), the weight of c(y_k) in J_i: e_K (``"terminal"``), the trapezoid
    weights (``"running"``, :func:`platoon_env.core.game.trapezoid_weights`) or 0 (``"off"``)."""
    if mode == "running":
        return game.trapezoid_weights(K, dt)
    rho = np.zeros(K + 1)
    if mode == "terminal":
        rho[K] = 1.0
    return rho


def make_game(
    config: PlatoonConfig,
    mode: str,
    effort: str,
    x0: F64 | None,
    k0: int,
    leader_u: F64 | None,
) -> CollisionGame:
    """The game on steps k0..K-1 from x0 (N+1, 3) (default ``config.x0``) with the
    leader's inputs ``leader_u`` (K - k0,) (default ``config.leader_accel[k0:]``).

    Positions are taken relative to the leader's, ``origin = x0[0, 0]``: the game is
    invariant under a common shift of every position (Ad_i e_1 = e_1), and the errors
    y_i = x_{i-1} - x_i - d_hat_i, differences of positions, then carry no round-off of
    the absolute positions (10^6 m on a highway would cost 1e-10 m in every y_i).
    :func:`integrate` returns trajectories in these coordinates; :func:`absolute`
    shifts them back.

    Raises:
        ValueError: naming the argument, for k0 outside [0, K), a leader_u or x0 of the
            wrong shape, or an unknown ``mode`` / ``effort``.
    """
    K_full = config.n_steps
    if not 0 <= k0 < K_full:
        raise ValueError(f"start step k0 must be in [0, {K_full}), got {k0}")
    K = K_full - k0
    model = model_of(config)
    Ad, Bd, G_full = model.zoh_tables
    if leader_u is None:
        lu = np.array(model.leader_u[k0:])
    else:
        lu = np.asarray(leader_u, dtype=float).reshape(-1)
        if lu.shape != (K,):
            raise ValueError(f"leader_u must have length K - k0 = {K}, got {lu.shape}")
    x = np.array(config.x0 if x0 is None else x0, dtype=float)
    if x.shape != (config.n_vehicles, 3):
        raise ValueError(f"x0 must have shape ({config.n_vehicles}, 3), got {x.shape}")
    origin = float(x[0, 0])
    x[:, 0] -= origin
    if mode not in ("off", "terminal", "running"):
        raise ValueError(f"mode must be 'off', 'terminal' or 'running', got {mode!r}")
    if effort not in ("absolute", "relative"):
        raise ValueError(f"effort must be 'absolute' or 'relative', got {effort!r}")
    return CollisionGame(
        K=K, dt=config.dt, n=config.n_followers, Ad=Ad, Bd=Bd,
        G=G_full[:, k0:], AdK=matrix_power(Ad, K), coeffs=model.coeffs, x0=x,
        u_leader=lu, spacing=model.spacing, shift=model.spacing - model.safe,
        omega=model.omega, mu=model.mu, eps=config.epsilon,
        rho=collision_weights(mode, K, config.dt), mode=mode, effort=effort, config=config,
        origin=origin,
    )


def integrate(g: CollisionGame, u: F64) -> F64:
    """(K+1, N+1, 3) trajectory for followers' inputs u (K, N), positions relative to
    ``g.origin`` (:func:`make_game`)."""
    full = np.concatenate([g.u_leader[:, None], u], axis=1)
    return integrate_zoh(g.x0, full, g.coeffs)


def absolute(g: CollisionGame, X: F64) -> F64:
    """A trajectory X (..., N+1, 3) of :func:`integrate` in absolute positions."""
    out = np.array(X, dtype=float)
    out[..., 0] += g.origin
    return out


def error_trajectory(g: CollisionGame, X: F64) -> F64:
    """y (N, K+1, 3) of a trajectory X (K+1, N+1, 3), follower-major."""
    y = np.swapaxes(X[:, :-1] - X[:, 1:], 0, 1).copy()
    y[..., 0] -= g.spacing[:, None]
    return y
