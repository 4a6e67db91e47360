r"""Numerical open-loop Nash equilibrium of the collision-avoidance platoon game.

The game is the one the env plays (``platoon_env.core.sim``): piecewise-constant inputs
u_{i,k} on the grid t_k = k dt, k = 0..K-1, exact zero-order-hold dynamics
``x_i(k+1) = Ad_i x_i(k) + Bd_i u_{i,k}`` (``platoon_env.core.dynamics.zoh``) and, for
follower i with y_i(k) = x_{i-1}(k) - x_i(k) - d_hat_i,

.. math::

    J_i(u) = dt \sum_k (u_{i,k} - a_{i,k})^2 + \omega_i |y_i(K)|^2
             + \sum_{k=0}^{K} \rho_k\, c_i(y_i(k)),
    \qquad c_i(y) = \frac{1}{\mu_i |y + \hat d_i - \hat r_i|^2 + \epsilon}

with a_i = 0 ("absolute" effort, eq. cost) or a_i = u_{i-1} ("relative" effort), and
rho = e_K (``"terminal"``, eq. cost-col), rho_k = dt w_k with trapezoid weights w_0 = w_K
= 1/2, w_k = 1 otherwise (``"running"``), or rho = 0 (``"off"``, eq. cost). The term
c_i is bounded by 1/epsilon and penalises the state y_i being near r_hat_i - d_hat_i,
i.e. (gap = r_i, relative speed 0, relative acceleration 0); f_i = c_i^2 is eq. func-f.

Modules
-------
``game``          the data of one (sub-)horizon (:class:`~.game.CollisionGame`), argument
                  checks, the weights rho, integration, :class:`CollisionNashError`
``terminal``      the terminal-form best response: exact 3-dim reduction, all
                  stationary points by the secular equation (certified global)
``newton``        batched Newton on the running form by a Riccati recursion, block-Jacobi
``solve``         :func:`solve_collision_nash`, :func:`first_order_residual`,
                  :func:`pi_of_controls`
``convolution``   vehicle i's PI as a function of its own inputs, by convolution
``certificates``  can any best response avoid the collision: the collision-free QP and
                  its dual bound, the constrained best response
``safe``          :func:`solve_safe_nash`, the collision-free (constrained) equilibrium
``independent``   L-BFGS-B best responses and NashConv (:func:`independent_nash_conv`)
``policy``        :class:`CollisionNash`, the baseline policy, and its plan
``report``        the tables of ``docs/collision_avoidance.md`` (``scripts/collision_report.py``)
``bench``         the solver's run time (``scripts/bench_collision_solver.py``)

The value, gradient and Hessian of c live in :mod:`platoon_env.core.game`
(``collision_value``, ``collision_coefficients``, ``collision_derivatives``); the ZOH
tables in :attr:`platoon_env.core.model.Model.zoh_tables`. ``docs/collision_avoidance.md``
has the derivations, results and API table.

Example::

    from platoon_env import make_config
    from platoon_env.baselines.collision import CollisionNash, solve_collision_nash

    cfg = make_config("closing_in", collision_avoidance="running")
    sol = solve_collision_nash(cfg)      # sol.u (K, N), sol.residual, sol.reports
    policy = CollisionNash(cfg, resolve_every=1)
"""

from __future__ import annotations

from platoon_env.baselines.collision.certificates import (
    CollisionCertificate,
    ConstrainedBestResponse,
    collision_free_bound,
    constrained_best_response,
)
from platoon_env.baselines.collision.controller import CollisionNash, SolutionPlan
from platoon_env.baselines.collision.independent import (
    IndependentNashConv,
    best_response_lbfgs,
    independent_nash_conv,
)
from platoon_env.baselines.collision.problem import CollisionNashError, Effort, Mode
from platoon_env.baselines.collision.safe import SafeNashSolution, solve_safe_nash
from platoon_env.baselines.collision.solve import (
    CollisionNashSolution,
    VehicleReport,
    first_order_residual,
    pi_of_controls,
    solve_collision_nash,
)
from platoon_env.baselines.collision.terminal import TerminalBestResponse, terminal_best_response

__all__ = [
    "CollisionCertificate",
    "CollisionNash",
    "CollisionNashError",
    "CollisionNashSolution",
    "ConstrainedBestResponse",
    "Effort",
    "IndependentNashConv",
    "Mode",
    "SafeNashSolution",
    "SolutionPlan",
    "TerminalBestResponse",
    "VehicleReport",
    "best_response_lbfgs",
    "collision_free_bound",
    "constrained_best_response",
    "first_order_residual",
    "independent_nash_conv",
    "pi_of_controls",
    "solve_collision_nash",
    "solve_safe_nash",
    "terminal_best_response",
]
