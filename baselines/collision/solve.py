r"""The open-loop Nash equilibrium of the collision-avoidance game: the solver.

J_i depends only on the inputs of vehicles 0..i, so the open-loop Nash equilibrium is
obtained exactly by one forward sweep of best responses: vehicle 1 against the leader,
2 against 1's equilibrium inputs, ... Each best response is a smooth single-agent,
nonconvex problem. Writing y_i(k+1) = Ad_i y_i(k) - Bd_i u_{i,k} + delta_i(k) with
delta_i(k) = x_{i-1}(k+1) - Ad_i x_{i-1}(k) (Ad_i d_hat = d_hat) makes it a
discrete-time optimal control problem in y_i with affine dynamics.

The terminal form (and mode ``"off"``, the quadratic game) is solved by one sweep of
exact 3-dim best responses (:mod:`platoon_env.baselines.collision.terminal`); the running form by
block-Jacobi Riccati-Newton (:mod:`platoon_env.baselines.collision.newton`) from the quadratic
game's equilibrium, then, with ``global_search``, a forward sweep that re-solves each
vehicle's best response from several starts (the quadratic and terminal-form best
responses, a = u_{i-1}, softer/stiffer omega, the collision-free start of
:func:`platoon_env.baselines.collision.certificates.collision_free_start`) and keeps the lowest
local minimum.

The first-order residual reported is ``max_k |dJ_i/du_{i,k}| / (2 dt)`` [m/s^2], the
violation of the stationarity equation u_i = a_i + (1/(2dt)) (...) in control units.
Every convergence test is relative to the size of the terms the residual is formed
from, ``residual_i <= tol (1 + S_i)`` with
``S_i = max_k max(|u_{i,k} - a_{i,k}|, |Bd_i . lambda_i(k+1)| / (2 dt))``
(:func:`platoon_env.baselines.collision.problem.within_tolerance`), so that far-apart vehicles and
stiff weights, whose terms are large, are judged by the same relative round-off.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from platoon_env.baselines.collision.certificates import collision_free_start
from platoon_env.baselines.collision.newton import (
    batch_cost,
    jacobi,
    newton_best_response,
    predecessor_batch,
    residual_and_scale,
    riccati,
    rollout_errors,
    state_cost_derivatives,
    vehicle_batch,
)
from platoon_env.baselines.collision.problem import (
    F64,
    CollisionGame,
    CollisionNashError,
    Effort,
    Mode,
    VehicleReport,
    absolute,
    error_trajectory,
    integrate,
    make_game,
    within_tolerance,
)
from platoon_env.baselines.collision.terminal import terminal_sweep, vehicle_terminal_response
from platoon_env.core import game
from platoon_env.core.config import PlatoonConfig

__all__ = [
    "CollisionNashSolution",
    "VehicleReport",
    "first_order_residual",
    "pi_of_controls",
    "solve_collision_nash",
    "stationarity_residuals",
]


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
        steps_outside_box: (N,) number of steps k with |u_{i,k}| > ``config.u_max``.
            The equilibrium is that of the game without the action box (the paper's
            game); where it leaves the box, an env clips those inputs, as it does every
            baseline's, and flags them in ``info["clipped"]``, so the realised PI
            differs from ``pi``. (The equilibrium *with* the box as a constraint of
            each player is another object: a box-constrained best response is not the
            unconstrained one clipped.)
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
    steps_outside_box: NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def residual(self) -> float:
        """Largest first-order residual over the followers [m/s^2]."""
        return max(r.residual for r in self.reports)

    @property
    def min_gap(self) -> F64:
        """(N,) smallest predicted gap p_{i-1} - p_i over the grid [m]."""
        return np.asarray(game.gaps(self.trajectory).min(axis=0))


def _global_sweep(
    g: CollisionGame, u: F64, tol: float, max_iter: int
) -> tuple[F64, list[tuple[int, tuple[float, ...]]]]:
    """Forward sweep: re-solve each best response from several starts; keep the best."""
    found: list[tuple[int, tuple[float, ...]]] = []
    for i in range(1, g.n + 1):
        X = integrate(g, u)
        starts = [u[:, i - 1]]
        for collision, scale in ((False, 1.0), (True, 1.0), (False, 0.1), (False, 10.0)):
            ut, _ = vehicle_terminal_response(g, i, u, X, scale, collision)
            starts.append(ut)
        full = np.concatenate([g.u_leader[:, None], u], axis=1)
        starts.append(full[:, i - 1] if g.effort == "relative" else np.zeros(g.K))
        # the other side of the bump: the best quadratic plan that never collides
        starts.append(collision_free_start(g.config, i, X, full, g.mode, g.effort))
        b = vehicle_batch(g, i, u, X, len(starts))
        U, res, res_scale, curv, _ = newton_best_response(b, np.array(starts), tol, max_iter)
        J = batch_cost(b, rollout_errors(b, U), U)
        ok = within_tolerance(res, res_scale, tol) & (curv > 0)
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
                u, _, _, _, _ = jacobi(g, u, tol, max_iter, first=i + 1)
    return u, found


def stationarity_residuals(g: CollisionGame, u: F64) -> tuple[F64, F64, F64, F64]:
    """At followers' inputs u (K, N): the first-order residual
    max_k |dJ_i/du_{i,k}| / (2 dt) (N,) [m/s^2], its scale S_i (N,) [m/s^2]
    (:attr:`VehicleReport.residual_scale`), the gradient inf-norm (N,) and the
    smallest unregularised Riccati pivot / 2 dt (N,) (> 0: a strict local minimum)."""
    X = integrate(g, u)
    b = predecessor_batch(g, u, X)
    q, Q = state_cost_derivatives(b, error_trajectory(g, X))
    uT = u.T.copy()
    res, scale, grad = residual_and_scale(b, uT, q)
    gi = np.max(np.abs(grad), axis=1)
    _, _, Quu = riccati(b, uT, q, Q, np.zeros(g.n))
    return res, scale, gi, np.min(Quu, axis=1) / (2.0 * g.dt)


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
        tol: relative tolerance of the first-order residual: vehicle i has converged
            when residual_i <= tol (1 + S_i), S_i [m/s^2] the size of the terms forming
            it (:attr:`VehicleReport.residual_scale`,
            :func:`platoon_env.baselines.collision.problem.within_tolerance`); the Newton iterations
            stop on the same test.
        max_iter: Newton iteration limit.

    Returns:
        :class:`CollisionNashSolution`. The action box ``u_max`` is not part of the
        game solved: an equilibrium that leaves it is returned, with
        ``steps_outside_box`` counting the steps (the env clips them, as for every
        other baseline).

    Raises:
        CollisionNashError: when the residual does not reach its tolerance (the message
            and ``.report`` give the per-vehicle residuals), or when a best response is
            not a strict local minimum.
    """
    t_start = time.perf_counter()
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    g = make_game(config, mode_, effort_, x0, k0, leader_u)
    counts = [0] * g.n
    candidates: list[tuple[float, ...]] = [()] * g.n
    if mode_ in ("off", "terminal"):
        u, brs = terminal_sweep(g, collision=(mode_ == "terminal"))
        counts = [br.newton_iterations for br in brs]
        candidates = [tuple(c for _, c, _ in br.stationary) for br in brs]
        outer = 1
    else:
        u = terminal_sweep(g, collision=False)[0] if warm_start is None else np.array(
            warm_start, dtype=float)
        if u.shape != (g.K, g.n):
            raise ValueError(f"warm_start must have shape ({g.K}, {g.n}), got {u.shape}")
        u, _, _, it_v, outer = jacobi(g, u, tol, max_iter)
        counts = [int(c) for c in it_v]
        candidates = [()] * g.n
        if global_search:
            u, found = _global_sweep(g, u, tol, max_iter)
            for i, costs in found:
                candidates[i - 1] = costs
    res, scale, gi, curv_run = stationarity_residuals(g, u)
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
            residual_scale=float(scale[i]), gradient_inf=float(gi[i]), min_curvature=float(curv),
            n_stationary=len(candidates[i]) if candidates[i] else 1,
            candidate_costs=cands, cost_gap=float(gap),
            max_abs_u=float(np.max(np.abs(u[:, i]))),
        ))
    bad = [r for r in reports if not within_tolerance(r.residual, r.residual_scale, tol)
           or not r.min_curvature > 0]
    if bad:
        worst = max(bad, key=lambda r: r.residual / (1.0 + r.residual_scale))
        raise CollisionNashError(
            f"collision Nash ({mode_}, {effort_}) did not converge: vehicle "
            f"{worst.vehicle} residual {worst.residual:.3e} > tol (1 + S) = "
            f"{tol:.1e} (1 + {worst.residual_scale:.3g}) or curvature "
            f"{worst.min_curvature:.3e} <= 0 after {outer} iterations", reports,
        )
    X = integrate(g, u)
    parts = pi_of_controls(config, X, u, g.u_leader, mode_, effort_)
    return CollisionNashSolution(
        u=u, u_leader=g.u_leader.copy(), trajectory=absolute(g, X), pi=parts["total"],
        pi_parts=parts,
        reports=tuple(reports), mode=mode_, effort=effort_, iterations=outer,
        wall_time=time.perf_counter() - t_start, dt=g.dt,
        steps_outside_box=np.sum(np.abs(u) > config.u_max, axis=0),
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
    g = make_game(config, mode_, effort_, np.asarray(x0, dtype=float), 0, u_full[:, 0])
    return stationarity_residuals(g, np.ascontiguousarray(u_full[:, 1:]))[0]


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
