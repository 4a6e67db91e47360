"""Exact open-loop Nash equilibria of the platoon game, continuous and discretised.

**Why a recursion along the platoon is exact.** Vehicle i's PI (eq. cost / eq.
cost-col) depends only on its own input and on its predecessor's trajectory (and, with
the relative effort, input); nothing behind i enters it. So in an open-loop Nash
equilibrium vehicle 1 best-responds to the leader's known input, vehicle 2 to vehicle
1's equilibrium input, and so on: solving the N best responses in order gives the
equilibrium, and it is unique because each best response is (for the quadratic PI) the
unique minimiser of a strictly convex problem.

**Best response** (module :mod:`platoon_env.core.terminal_ca`): with the predecessor's plan fixed,
vehicle i's terminal error is y_i(T) = b_i + Gamma_ii lam_i, its effort lam_i^T Gamma_ii
lam_i, with Gamma the gramian of the remaining horizon (:mod:`platoon_env.core.model`) and::

    absolute effort (int u_i^2, the paper's eq. cost):   u_i(s) = -B^T e^{(T-s)A^T} lam_i
        b_i = x_{i-1}(T) - e^{(T-t0)A_i} x_i(t0) - d_hat_i
    relative effort (int (u_{i-1} - u_i)^2):              xi_i(s) = +B^T e^{(T-s)A^T} lam_i
        b_i = x_{i-1}(T) - e^{(T-t0)A_i} x_i(t0) - d_hat_i - int e^{(T-s)A_i} B_i u_{i-1}(s) ds

and, for the quadratic PI, lam_i = -omega_i y_i(T), y_i(T) = (I + omega_i Gamma_ii)^{-1} b_i.

Continuous time, absolute effort, homogeneous lag, constant-velocity leader: with
e_i = y_i(T) this is the recursion e_i = (I + omega_i Psi(T))^{-1} (e^{TA} y_i(0) +
omega_{i-1} Psi(T) e_{i-1}), u_i(t) = omega_i B^T e^{(T-t)A^T} e_i (omega_0 e_0 := 0),
because x_{i-1}(T) - e^{TA} x_i(0) - d_hat_i = e^{TA} y_i(0) + omega_{i-1} Psi(T) e_{i-1}.

Relative effort: the predecessor's input cancels from vehicle i's problem (choosing u_i
is choosing xi_i), so the optimal xi_i is a dominant strategy. For equal lags it is
Theorem 1's eq. (sol-xi) and u_i = u_0 - sum_{j<=i} xi_j (eq. notion-u when u_0 = 0):
**Theorem 1's controller is the exact open-loop Nash equilibrium of the relative-effort
game, not of the paper's eq. (cost)** (tested: :class:`~platoon_env.baselines.paper.PaperNash`
equals ``ContinuousNash(effort="relative")``).

``time_model="discrete"`` replaces Psi by the discrete gramian (1/dt) sum G G^T of the
env's zero-order hold: the result is the exact equilibrium of the discretised game the
env plays (piecewise-constant inputs, effort dt sum u_k^2), for any lags and any leader
input ``config.leader_accel``. ``time_model="continuous"`` is the equilibrium of the
continuous-time game; the env then applies its exact step averages.
``collision="terminal"`` solves each best response of eq. (cost-col) numerically in 3-D
(the best of several local minima, see :func:`~platoon_env.core.terminal_ca.minimize_terminal_ca`):
the exact problem that Theorem 2's estimate approximates.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from platoon_env.baselines.base import PlanPolicy
from platoon_env.baselines.plan import ExpPlan
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.model import Model
from platoon_env.core.terminal_ca import minimize_terminal_ca, quadratic_lambda

F64 = NDArray[np.float64]
TimeModel = Literal["continuous", "discrete"]
_EFFORTS = ("absolute", "relative")
_TIME_MODELS = ("continuous", "discrete")
_COLLISION = ("off", "terminal")


def solve_open_loop_nash(
    model: Model,
    x: F64,
    k0: int,
    *,
    effort: str,
    time_model: str,
    collision: str = "off",
    know_leader: bool = True,
    y_warm: F64 | None = None,
) -> tuple[ExpPlan, F64]:
    """The equilibrium plan from state x (N+1, 3) at step k0, and its y_i(T) (N, 3).

    ``know_leader=False`` plans as if u_0 = 0 on [t_k0, T] (the plan then ignores
    ``config.leader_accel``; its closed-loop variant reacts to the leader instead).
    ``y_warm`` (N, 3): terminal errors of a previous plan; with ``collision="terminal"``
    the numerical best responses then start there (and at the quadratic optimum) only,
    instead of the full multi-start.
    Cost: O(N n_g) 3x3 operations (n_g distinct lags), after the model tables.
    """
    t = model
    n, ng = t.n_followers, t.n_groups
    lead = np.zeros(n + 1)
    c = np.zeros((n + 1, ng, 3))
    yT = np.zeros((n, 3))
    lead[0] = 1.0 if know_leader else 0.0
    g0 = int(t.gidx[0])
    L = t.L_suffix[:, k0] if know_leader else np.zeros((ng, 3))
    x_T_prev = t.free(g0, k0) @ x[0] + lead[0] * L[g0]
    for i in range(1, n + 1):
        gi = int(t.gidx[i])
        free_i = t.free(gi, k0) @ x[i]
        if effort == "absolute":
            forced = np.zeros(3)
        else:
            forced = lead[i - 1] * L[gi]
            for g in range(ng):
                if np.any(c[i - 1, g]):
                    forced = forced + t.gamma(gi, g, k0, time_model) @ c[i - 1, g]
        b = x_T_prev - free_i - forced - t.spacing_hat[i - 1]
        gam = t.gamma(gi, gi, k0, time_model)
        om = float(t.omega[i - 1])
        if collision == "off":
            lam = quadratic_lambda(b, gam, om)
        else:
            lam = minimize_terminal_ca(
                b, gam, om, float(t.mu[i - 1]), t.epsilon,
                t.spacing_hat[i - 1], t.safe_hat[i - 1],
                y_starts=() if y_warm is None else (y_warm[i - 1],),
                multi_start=y_warm is None,
            ).lam
        y = b + gam @ lam
        yT[i - 1] = y
        if effort == "absolute":
            c[i, gi] = -lam
            x_T_prev = free_i - gam @ lam
        else:
            lead[i] = lead[i - 1]
            c[i] = c[i - 1]
            c[i, gi] -= lam
            x_T_prev = free_i + forced - gam @ lam
    plan = ExpPlan(model=t, k0=k0, time_model=time_model, lead=lead, c=c,
                   x_start=np.array(x, dtype=float))
    return plan, yT


class ExactNash(PlanPolicy):
    """The exact open-loop Nash equilibrium of one of the game's variants.

    Args:
        config: the scenario.
        effort: ``"absolute"`` (int u_i^2, eq. cost) or ``"relative"``
            (int (u_{i-1} - u_i)^2); default ``config.effort``.
        time_model: ``"discrete"`` (the env's game, exact in the env) or
            ``"continuous"`` (the paper's continuous-time game).
        collision: ``"off"`` (eq. cost) or ``"terminal"`` (eq. cost-col, numerical
            3-D best responses).
        know_leader: use ``config.leader_accel`` (default) or plan with u_0 = 0.
        resolve_every, precise: see :class:`~platoon_env.baselines.base.BaselinePolicy`.

    After ``reset``: ``plan`` (the current :class:`~platoon_env.baselines.plan.ExpPlan`) and
    ``terminal_error`` (N, 3), the predicted y_i(T) of the reset plan.
    """

    def __init__(
        self,
        config: PlatoonConfig,
        *,
        effort: str | None = None,
        time_model: str = "discrete",
        collision: str = "off",
        know_leader: bool = True,
        resolve_every: int | None = None,
        precise: bool = False,
    ) -> None:
        effort = config.effort if effort is None else effort
        if effort not in _EFFORTS:
            raise ValueError(f"effort must be one of {_EFFORTS}, got {effort!r}")
        if time_model not in _TIME_MODELS:
            raise ValueError(f"time_model must be one of {_TIME_MODELS}, got {time_model!r}")
        if collision not in _COLLISION:
            raise ValueError(f"collision must be one of {_COLLISION}, got {collision!r}")
        self.effort = effort
        self.time_model = time_model
        self.collision = collision
        self.know_leader = bool(know_leader)
        ca = "_terminal_ca" if collision == "terminal" else ""
        self.name = f"nash_{time_model}_{effort}{ca}"
        super().__init__(config, resolve_every=resolve_every, precise=precise)

    def _make_plan(self, x: F64, k: int) -> ExpPlan:
        warm = None
        if self.collision == "terminal" and self._plan is not None and k != self._k_reset:
            warm = self._plan.terminal_error()
        plan, _ = solve_open_loop_nash(
            self.model, x, k, effort=self.effort, time_model=self.time_model,
            collision=self.collision, know_leader=self.know_leader, y_warm=warm,
        )
        return plan

    @property
    def terminal_error(self) -> F64:
        """Predicted y_i(T) (N, 3) of the reset plan."""
        return np.asarray(self.initial_plan.terminal_error(), dtype=float)


class ContinuousNash(ExactNash):
    """:class:`ExactNash` with ``time_model="continuous"``: the open-loop Nash equilibrium
    of the continuous-time game (eq. dynamics, eq. cost) for the chosen effort term."""

    def __init__(self, config: PlatoonConfig, **kwargs: object) -> None:
        super().__init__(config, time_model="continuous", **kwargs)  # type: ignore[arg-type]


class DiscreteNash(ExactNash):
    """:class:`ExactNash` with ``time_model="discrete"``: the exact Nash equilibrium of the
    discretised game the env plays (no vehicle can gain by deviating, to rounding)."""

    def __init__(self, config: PlatoonConfig, **kwargs: object) -> None:
        super().__init__(config, time_model="discrete", **kwargs)  # type: ignore[arg-type]
