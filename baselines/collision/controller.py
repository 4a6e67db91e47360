"""The collision-avoidance equilibrium as a baseline policy: :class:`CollisionNash`
(open loop or receding horizon, unconstrained or safe) and the plan it plays
(:class:`SolutionPlan`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from platoon_env.baselines.base import PlanPolicy
from platoon_env.baselines.collision.problem import F64
from platoon_env.baselines.collision.safe import SafeNashSolution, solve_safe_nash
from platoon_env.baselines.collision.solve import CollisionNashSolution, solve_collision_nash
from platoon_env.core import game
from platoon_env.core.config import PlatoonConfig

__all__ = ["CollisionNash", "SolutionPlan"]


@dataclass(frozen=True, eq=False)
class SolutionPlan:
    """A :class:`CollisionNashSolution` made at step k0, in the plan interface of
    :class:`platoon_env.baselines.base.PlanPolicy` (inputs, input_table, trajectory, effort,
    terminal_error)."""

    solution: CollisionNashSolution | SafeNashSolution
    k0: int
    spacing: F64  # (N,) [m]

    def inputs(self, k: int) -> F64:
        """Followers' inputs (N,) [m/s^2] on step k (k0 <= k < K)."""
        return np.asarray(self.solution.u[k - self.k0], dtype=float)

    def input_table(self) -> F64:
        """(K - k0, N+1) inputs, leader first."""
        return np.concatenate([self.solution.u_leader[:, None], self.solution.u], axis=1)

    def trajectory(self) -> F64:
        """(K - k0 + 1, N+1, 3) predicted states."""
        return self.solution.trajectory

    def terminal_error(self) -> F64:
        """(N, 3) predicted y_i(K)."""
        return np.asarray(game.errors(self.solution.trajectory[-1], self.spacing), dtype=float)

    def effort(self, mode: str) -> F64:
        """(N,) predicted effort term dt sum_k effort_i[k] under ``mode``."""
        rate = game.effort_rate(self.input_table(), mode)
        return np.asarray(self.solution.dt * rate.sum(axis=0), dtype=float)


class CollisionNash(PlanPolicy):
    """The numerical open-loop Nash equilibrium of the collision-avoidance game as a
    baseline policy (:class:`platoon_env.baselines.base.PlanPolicy` interface).

    Open loop (default): solved once at ``reset`` from the env's state.
    Receding horizon (``resolve_every=k``): re-solved every k steps from the current
    state on the shrinking horizon [t_k, T], warm-started from the previous plan. In the
    nominal game (no noise, leader as assumed) an open-loop Nash equilibrium is
    time-consistent along its own path, so the two coincide to solver tolerance; they
    differ when the state leaves the predicted path (noise, a leader the plan did not
    know: ``know_leader=False``).

    Args:
        config: the scenario.
        mode: ``"terminal"``, ``"running"`` or ``"off"``; default
            ``config.collision_avoidance`` (``"terminal"`` if that is ``"off"``).
        effort: ``"absolute"`` / ``"relative"``; default ``config.effort``.
        know_leader: plan with ``config.leader_accel`` (default) or with u_0 = 0 from
            the current leader state (the paper's constant-velocity assumption).
        global_search: multi-start sweep of the running form at reset (re-solves only
            continue the previous local equilibrium unless ``resolve_global``).
        safe: play the collision-free equilibrium of :func:`solve_safe_nash` (the same
            PI with each follower's hard constraint gap >= r_i) instead.
        tol: relative tolerance of the first-order residual (residual_i <= tol (1 + S_i),
            :func:`~platoon_env.baselines.collision.solve.solve_collision_nash`).
        resolve_every, precise: see :class:`platoon_env.baselines.base.BaselinePolicy`.

    **Action box.** The equilibrium is that of the game without the action box (as for
    ``nash_discrete_terminal_ca`` and every other planning baseline): inputs beyond
    ``u_max`` are sent as planned and the env clips them and flags them in
    ``info["clipped"]`` (``steps_outside_box`` counts them in the plan made at reset);
    the realised PI then differs from ``predicted_pi()``. The ``safe`` variant instead
    makes the box a constraint of every player's best response.

    After ``reset``: ``solutions`` (every solve of the episode, with its convergence
    report and run time) and ``solution`` (the one made at reset).
    """

    def __init__(
        self,
        config: PlatoonConfig,
        *,
        mode: str | None = None,
        effort: str | None = None,
        know_leader: bool = True,
        global_search: bool = True,
        resolve_global: bool = False,
        safe: bool = False,
        tol: float = 1e-9,
        resolve_every: int | None = None,
        precise: bool = False,
    ) -> None:
        if mode is None:
            mode = "terminal" if config.collision_avoidance == "off" else config.collision_avoidance
        effort = config.effort if effort is None else effort
        if mode not in ("off", "terminal", "running"):
            raise ValueError(f"mode must be 'off', 'terminal' or 'running', got {mode!r}")
        if effort not in ("absolute", "relative"):
            raise ValueError(f"effort must be 'absolute' or 'relative', got {effort!r}")
        self.mode: str = mode
        self.effort: str = effort
        self.know_leader = bool(know_leader)
        self.global_search = bool(global_search)
        self.resolve_global = bool(resolve_global)
        self.safe = bool(safe)
        self.tol = float(tol)
        self.name = (f"collision_nash_{mode}_{effort}" + ("_safe" if safe else "")
                     + ("" if know_leader else "_cv"))
        super().__init__(config, resolve_every=resolve_every, precise=precise)
        self.solutions: list[CollisionNashSolution | SafeNashSolution] = []

    def _solve(self, x: F64, k: int, *, initial: bool) -> None:
        if initial:
            self.solutions = []
            self._plan = None
        super()._solve(x, k, initial=initial)

    def _make_plan(self, x: F64, k: int) -> SolutionPlan:
        K = self.config.n_steps
        leader_u = None if self.know_leader else np.zeros(K - k)
        warm = None
        prev = self._plan
        if self.mode == "running" and isinstance(prev, SolutionPlan) and k >= prev.k0:
            warm = prev.solution.u[k - prev.k0:]
        first = not self.solutions
        sol: CollisionNashSolution | SafeNashSolution
        if self.safe:
            sol = solve_safe_nash(self.config, mode=self.mode, effort=self.effort,  # type: ignore[arg-type]
                                  x0=x, k0=k, leader_u=leader_u, tol=self.tol)
        else:
            sol = solve_collision_nash(
                self.config, mode=self.mode, effort=self.effort, x0=x, k0=k,  # type: ignore[arg-type]
                leader_u=leader_u, warm_start=warm, tol=self.tol,
                global_search=self.global_search and (first or self.resolve_global),
            )
        self.solutions.append(sol)
        return SolutionPlan(sol, k, np.array(self.config.spacing, dtype=float))

    @property
    def solution(self) -> CollisionNashSolution | SafeNashSolution:
        """The equilibrium solved at reset."""
        if not self.solutions:
            raise RuntimeError(f"{self.name}: call reset() first")
        return self.solutions[0]

    @property
    def solve_time(self) -> float:
        """Total solver wall time of the episode so far [s]."""
        return float(sum(s.wall_time for s in self.solutions))

    @property
    def steps_outside_box(self) -> NDArray[np.int64]:
        """(N,) steps of the plan made at reset with |u_{i,k}| > u_max, which the env
        clips (and flags in ``info["clipped"]``) as it does for every baseline: the
        equilibrium solved is that of the game without the box (see
        :attr:`~platoon_env.baselines.collision.solve.CollisionNashSolution.steps_outside_box`)."""
        u = self.solution.u
        return np.asarray(np.sum(np.abs(u) > self.config.u_max, axis=0), dtype=np.int64)

    @property
    def max_residual(self) -> float:
        """Largest first-order residual over every solve of the episode [m/s^2]."""
        return max(s.residual for s in self.solutions)
