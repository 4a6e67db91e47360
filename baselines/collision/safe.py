"""The collision-free (constrained) open-loop equilibrium: the same PI, each follower
with its own hard constraint gap_i(k) >= r_i on every sample (:func:`solve_safe_nash`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from platoon_env.baselines.collision.certificates import constrained_best_response
from platoon_env.baselines.collision.convolution import convolution_problem
from platoon_env.baselines.collision.newton import (
    batch_cost,
    newton_best_response,
    rollout_errors,
    vehicle_batch,
)
from platoon_env.baselines.collision.problem import (
    F64,
    CollisionNashError,
    Effort,
    Mode,
    absolute,
    integrate,
    make_game,
    within_tolerance,
)
from platoon_env.baselines.collision.solve import (
    CollisionNashSolution,
    pi_of_controls,
    solve_collision_nash,
    stationarity_residuals,
)
from platoon_env.baselines.collision.terminal import vehicle_terminal_response
from platoon_env.core import game
from platoon_env.core.config import PlatoonConfig

__all__ = ["SafeNashSolution", "solve_safe_nash"]


@dataclass(frozen=True)
class SafeNashSolution:
    """An open-loop equilibrium of the game with each follower's own hard constraint
    gap_i(k) >= r_i, k = 1..K (and the action box): see :func:`solve_safe_nash`.

    Attributes:
        u, u_leader, trajectory, pi, pi_parts, mode, effort, dt, wall_time: as in
            :class:`CollisionNashSolution`.
        constrained: (N,) True where vehicle i's unconstrained best response collided
            or left the action box |u| <= u_max, and it plays its best response within
            both constraints instead.
        lower_bound: (N,) lower bound on J_i over i's collision-free responses: for a
            constrained vehicle the rigorous dual bound (terminal form: Lagrangian dual;
            running form: QP dual, looser); for an unconstrained one J_i itself (the
            global unconstrained minimum for the terminal form; the best local one found
            for the running form). J_i - lower_bound bounds what i could gain by
            deviating within the constrained game.
        kkt_residual: (N,) first-order (KKT) residual [m/s^2]: the gradient residual for
            unconstrained vehicles, the NNLS multiplier residual for constrained ones.
        unconstrained: the equilibrium of the PI without the constraint.
    """

    u: F64
    u_leader: F64
    trajectory: F64
    pi: F64
    pi_parts: dict[str, F64]
    constrained: NDArray[np.bool_]
    lower_bound: F64
    kkt_residual: F64
    unconstrained: CollisionNashSolution
    mode: str
    effort: str
    dt: float
    wall_time: float

    @property
    def residual(self) -> float:
        """Largest KKT residual over the followers [m/s^2]."""
        return float(np.max(self.kkt_residual))

    @property
    def min_gap(self) -> F64:
        """(N,) smallest predicted gap over the grid [m]."""
        return np.asarray(game.gaps(self.trajectory).min(axis=0))


def solve_safe_nash(
    config: PlatoonConfig,
    *,
    mode: Mode | None = None,
    effort: Effort | None = None,
    x0: F64 | None = None,
    k0: int = 0,
    leader_u: F64 | None = None,
    tol: float = 1e-9,
    margin: float = 1e-6,
) -> SafeNashSolution:
    """Collision-free open-loop equilibrium: every follower minimises the same PI as in
    :func:`solve_collision_nash`, subject to its own constraint that every sampled gap
    to its predecessor stays >= r_i (the env's collision test) and |u| <= u_max.

    Vehicle i's constraint involves only x_{i-1} and x_i, so the generalised Nash
    equilibrium is again one forward sweep: vehicle i plays its unconstrained best
    response when that is collision-free and inside the action box (then it is also the
    constrained one), else its best collision-free response within the box (SLSQP on
    the K inputs from several starts, with
    the Lagrangian / QP dual lower bound of :func:`collision_free_bound`; for the
    terminal form the bound has closed the gap in every case measured, which certifies
    global optimality). Arguments as :func:`solve_collision_nash`; ``margin`` [m] is
    added to r_i in the constraint so that the optimiser's feasibility tolerance cannot
    turn an active constraint into a (1e-10 m) collision in the env.

    Raises:
        CollisionNashError: when some vehicle has no collision-free response at all
            (its predecessor's plan makes the collision unavoidable within u_max).
    """
    t_start = time.perf_counter()
    mode_ = config.collision_avoidance if mode is None else mode
    effort_ = config.effort if effort is None else effort
    free = solve_collision_nash(config, mode=mode_, effort=effort_, x0=x0, k0=k0,
                                leader_u=leader_u, tol=tol)
    g = make_game(config, mode_, effort_, x0, k0, leader_u)
    u = free.u.copy()
    n = g.n
    constrained = np.zeros(n, dtype=bool)
    lower = np.array(free.pi, dtype=float)
    kkt = np.array([r.residual for r in free.reports])
    changed = False  # has some predecessor left the unconstrained equilibrium?
    for i in range(1, n + 1):
        X = integrate(g, u)
        full = np.concatenate([g.u_leader[:, None], u], axis=1)
        if changed:  # re-solve the unconstrained best response to the new predecessor
            ut, _ = vehicle_terminal_response(g, i, u, X, 1.0, mode_ != "off")
            if mode_ == "running":
                b = vehicle_batch(g, i, u, X, 2)
                U, res, scale, _, _ = newton_best_response(
                    b, np.array([u[:, i - 1], ut]), tol, 200)
                J = batch_cost(b, rollout_errors(b, U), U)
                j = int(np.argmin(np.where(within_tolerance(res, scale, tol), J, np.inf)))
                ut = U[j]
            u[:, i - 1] = ut
            full[:, i] = ut
        prob = convolution_problem(config, i, X, full, mode_, effort_)
        r_i = float(config.safe_distance[i - 1])  # type: ignore[index]
        d_i = float(config.spacing[i - 1])  # type: ignore[index]
        gap = prob.y(u[:, i - 1])[1:, 0] + d_i
        lower[i - 1] = prob.cost_grad(u[:, i - 1])[0]
        if np.all(gap >= r_i + margin) and np.max(np.abs(u[:, i - 1])) <= config.u_max:
            continue
        cbr = constrained_best_response(config, i, X, full, mode=mode_, effort=effort_,
                                         starts=[u[:, i - 1]], margin=margin)
        if not np.isfinite(cbr.cost):
            raise CollisionNashError(
                f"safe Nash ({mode_}, {effort_}): vehicle {i} has no collision-free "
                f"response (lower bound {cbr.lower_bound}); the collision is unavoidable "
                f"within u_max = {config.u_max}"
            )
        u[:, i - 1] = cbr.u
        constrained[i - 1] = True
        lower[i - 1] = cbr.lower_bound
        kkt[i - 1] = cbr.kkt_residual
        changed = True
    X = integrate(g, u)
    parts = pi_of_controls(config, X, u, g.u_leader, mode_, effort_)
    if changed:  # residuals of the re-solved unconstrained vehicles, from the trajectory
        res_all = stationarity_residuals(g, u)[0]
        kkt = np.where(constrained, kkt, res_all)
    return SafeNashSolution(
        u=u, u_leader=g.u_leader.copy(), trajectory=absolute(g, X), pi=parts["total"],
        pi_parts=parts,
        constrained=constrained, lower_bound=lower, kkt_residual=kkt, unconstrained=free,
        mode=mode_, effort=effort_, dt=g.dt, wall_time=time.perf_counter() - t_start,
    )
