"""The reference step of the platoon game: one env step, written to be read against the paper.

Vehicles are indexed leader first (0 = leader, 1..N the followers); x_i = (p_i, v_i, a_i).
Each vehicle follows eq. (dynamics)::

    p_i' = v_i,   v_i' = a_i,   tau_i a_i' + a_i = u_i

and with u_i held over a step of length dt (zero-order hold) the exact discrete map is::

    x_i(k+1) = Ad_i x_i(k) + Bd_i u_i(k),   [[Ad_i, Bd_i], [0, 1]] = expm([[A_i, B_i], [0, 0]] dt)
    Ad_i = [[1, dt, pa_i], [0, 1, va_i], [0, 0, aa_i]],   Bd_i = [pu_i, vu_i, au_i]^T

(the entries are ``model.coeffs``, :func:`platoon_env.core.dynamics.step_coefficients`).
With the errors y_i = x_{i-1} - x_i - d_hat_i, d_hat_i = [d_i, 0, 0]^T, follower i's PI is,
eq. (cost) and eq. (cost-col)::

    J_i = omega_i |y_i(T)|^2 + int_0^T e_i dt  [+ C_i]  [+ P_i]
    e_i = u_i^2 ("absolute") or (u_{i-1} - u_i)^2 ("relative")
    c_i(y) = 1 / (mu_i |y + d_hat_i - r_hat_i|^2 + epsilon),   r_hat_i = [r_i, 0, 0]^T
    C_i = c_i(y_i(T)) ("terminal") or int_0^T c_i(y_i) dt ("running"), 0 when "off"
    P_i = collision_penalty x (the number of steps on which follower i enters a collision)

and one step k -> k+1 (K = T/dt steps) adds to J_i the :class:`PIIncrement`::

    effort     dt e_i(u(k))                                  exact: u is constant on the step
    collision  dt/2 (c_i(y_i(k)) + c_i(y_i(k+1)))            "running" (trapezoidal rule)
               c_i(y_i(K)) if k+1 >= K                       "terminal"
    penalty    collision_penalty if g_i(k+1) < r_i <= g_i(k)   g_i = p_{i-1} - p_i, the gap
    terminal   omega_i |y_i(K)|^2 if k+1 >= K

The env's reward of the step (:func:`reward`) is minus that increment ("terminal" reward
mode) or, "shaped", minus its running part plus Phi(k+1) - Phi(k) (:func:`potential`).

This is the physics once, pure and unoptimised: no caching, no scratch, no float tricks.
It is written against the Array-API namespace of its inputs
(``array_api_compat.array_namespace``), so the same text steps numpy arrays and
``jax.numpy`` ones. The env runs optimisations of it, parity-tested against this module:
:func:`platoon_env.core.sim.step` (one fused pass over a batch of platoons, on flat
per-vehicle rows) and :func:`platoon_env.core.sim_scalar.one_step` (one small platoon on
Python floats).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

from array_api_compat import array_namespace

from platoon_env.core import game

__all__ = ["PIIncrement", "State", "StepModel", "free_errors", "potential", "reward", "step"]

Array = Any  # an Array-API array (numpy, jax.numpy, ...)


class StepConfig(Protocol):
    """The config fields the step reads (a :class:`~platoon_env.core.config.PlatoonConfig`
    has them); they select branches or are Python scalars, never traced arrays."""

    @property
    def effort(self) -> str: ...
    @property
    def collision_avoidance(self) -> str: ...
    @property
    def reward_mode(self) -> str: ...
    @property
    def collision_penalty(self) -> float: ...
    @property
    def reward_scale(self) -> float: ...
    @property
    def epsilon(self) -> float: ...
    @property
    def horizon(self) -> float: ...
    @property
    def dt(self) -> float: ...


class StepModel(Protocol):
    """What the step reads from its model: a :class:`~platoon_env.core.model.Model`, or
    any object with these attributes (the JAX backend passes its arrays this way, so that
    they can be traced and batched over configs)."""

    @property
    def config(self) -> StepConfig: ...
    @property
    def coeffs(self) -> Any: ...  # StepCoefficients: dt and (N+1,) pa, va, aa, pu, vu, au
    @property
    def n_steps(self) -> int: ...  # K
    @property
    def tau(self) -> Array: ...  # (N+1,) [s]
    @property
    def spacing(self) -> Array: ...  # (N,) d_i [m]
    @property
    def safe(self) -> Array: ...  # (N,) r_i [m]
    @property
    def omega(self) -> Array: ...  # (N,)
    @property
    def mu(self) -> Array: ...  # (N,)


class State(NamedTuple):
    """The physical state of one platoon or of a batch of them (leading axes ``...``)."""

    x: Array  # (..., N+1, 3) [m, m/s, m/s^2] positions, velocities, accelerations
    k: Array  # (...,) integer steps taken (t = k dt)


class PIIncrement(NamedTuple):
    """What one step adds to each follower's PI J_i, per term (module docstring); each
    (..., N). Their sum is the step's increment of J_i."""

    effort: Array  # dt e_i(u(k))
    collision: Array  # the collision-avoidance term's share of the step
    penalty: Array  # the collision penalty, on the step a collision starts
    terminal: Array  # omega_i |y_i(T)|^2 on the last step, else 0


def _collision_term(model: StepModel, y: Array) -> Array:
    """c_i(y) = 1 / (mu_i |y + d_hat_i - r_hat_i|^2 + epsilon) of eq. (cost-col), (..., N),
    at the errors y (..., N, 3) (:func:`platoon_env.core.game.collision_term`)."""
    return game.collision_term(y, model.spacing, model.safe, model.mu, model.config.epsilon)


def _terminal_error_cost(model: StepModel, y: Array) -> Array:
    """omega_i |y_i|^2, (..., N), at the errors y (..., N, 3)."""
    xp = array_namespace(y)
    y_p, y_v, y_a = y[..., 0], y[..., 1], y[..., 2]
    return xp.asarray(model.omega) * (y_p * y_p + y_v * y_v + y_a * y_a)


def step(model: StepModel, state: State, u: Array, u_leader: Array) -> tuple[State, PIIncrement]:
    """One env step of length dt: the next state and each follower's PI increment.

    Args:
        model: the config's derived arrays (:func:`platoon_env.core.model.model_of`).
        state: x (..., N+1, 3) [m, m/s, m/s^2] and k (...,) at t_k = k dt.
        u: (..., N) the followers' inputs on the step [m/s^2], held over it.
        u_leader: (...,) or a scalar, the leader's input u_0 on the step [m/s^2] (the env
            takes ``model.leader_u[min(k, K - 1)]``).

    Returns:
        ``(State(x(k+1), k+1), PIIncrement)`` as in the module docstring.
    """
    xp = array_namespace(state.x, u)
    cfg, co = model.config, model.coeffs
    dt, K = co.dt, model.n_steps
    x = state.x
    u0 = xp.broadcast_to(xp.asarray(u_leader, dtype=u.dtype), u.shape[:-1])
    u_all = xp.concat([u0[..., None], u], axis=-1)  # (..., N+1) leader first

    # eq. (dynamics) under zero-order hold: x(k+1) = Ad x(k) + Bd u(k), row by row
    pa, va, aa = xp.asarray(co.pa), xp.asarray(co.va), xp.asarray(co.aa)
    pu, vu, au = xp.asarray(co.pu), xp.asarray(co.vu), xp.asarray(co.au)
    p, v, a = x[..., 0], x[..., 1], x[..., 2]
    p_next = p + dt * v + pa * a + pu * u_all
    v_next = v + va * a + vu * u_all
    a_next = aa * a + au * u_all
    x_next = xp.stack([p_next, v_next, a_next], axis=-1)
    k_next = state.k + 1

    # eq. (cost): the effort integral of a constant input over the step
    if cfg.effort == "absolute":
        rate = u * u
    else:
        du = u_all[..., :-1] - u_all[..., 1:]  # u_{i-1} - u_i
        rate = du * du
    effort = dt * rate

    y, y_next = game.errors(x, model.spacing), game.errors(x_next, model.spacing)
    zero = xp.zeros_like(effort)
    is_last = xp.asarray(k_next >= K)[..., None]  # broadcasts over the followers
    terminal = xp.where(is_last, _terminal_error_cost(model, y_next), zero)

    # eq. (cost-col)
    if cfg.collision_avoidance == "running":
        collision = 0.5 * dt * (_collision_term(model, y) + _collision_term(model, y_next))
    elif cfg.collision_avoidance == "terminal":
        collision = xp.where(is_last, _collision_term(model, y_next), zero)
    else:
        collision = zero

    # the env's collision penalty: on the step on which a gap first falls below r_i
    safe = xp.asarray(model.safe)
    was_in = (x[..., :-1, 0] - x[..., 1:, 0]) < safe
    now_in = (p_next[..., :-1] - p_next[..., 1:]) < safe
    entered = xp.astype(xp.logical_and(now_in, xp.logical_not(was_in)), effort.dtype)
    penalty = cfg.collision_penalty * entered

    return State(x_next, k_next), PIIncrement(effort, collision, penalty, terminal)


def free_errors(model: StepModel, state: State) -> Array:
    """yhat_i (..., N, 3): the errors at T if no vehicle applied any more input (the
    observation's ``pred_*`` fields, and the argument of :func:`potential`, whose
    docstring gives the formulas). :func:`platoon_env.core.sim.free_errors` is its
    optimisation on the sim's flat rows."""
    xp = array_namespace(state.x)
    x, K = state.x, model.n_steps
    k = xp.astype(xp.minimum(xp.asarray(state.k), K), x.dtype)
    to_go = model.config.horizon - model.config.dt * k
    s = xp.where(k >= K, xp.zeros_like(to_go), to_go)[..., None]  # (..., 1)
    tau = xp.asarray(model.tau)  # (N+1,)
    c2 = xp.exp(-s / tau)
    c1 = tau * (1.0 - c2)
    c0 = tau * tau * (c2 - 1.0) + tau * s
    p, v, a = x[..., 0], x[..., 1], x[..., 2]
    free = xp.stack([p + s * v + c0 * a, v + c1 * a, c2 * a], axis=-1)  # x^free(T)
    return game.errors(free, model.spacing)


def potential(model: StepModel, state: State) -> Array:
    """The shaping potential Phi(k) = -(omega_i |yhat_i|^2 + C_i(yhat_i)), (..., N).

    yhat_i = e^{sA_{i-1}} x_{i-1} - e^{sA_i} x_i - d_hat_i, s = T - t_k (0 from k = K on),
    is the error at T if no vehicle applied any more input; C_i is c_i of eq. (cost-col)
    with "terminal" collision avoidance, else 0. With e^{sA} = [[1, s, c0], [0, 1, c1],
    [0, 0, c2]] (:func:`platoon_env.core.dynamics.expA`)::

        c2 = e^{-s/tau},   c1 = tau (1 - c2),   c0 = tau^2 (c2 - 1) + tau s

    At k = K, yhat = y(T): Phi(K) is minus the terminal cost.
    """
    yhat = free_errors(model, state)
    cost = _terminal_error_cost(model, yhat)
    if model.config.collision_avoidance == "terminal":
        cost = cost + _collision_term(model, yhat)
    return -cost


def reward(model: StepModel, state: State, next_state: State, increment: PIIncrement) -> Array:
    """The env's reward of the step ``state`` -> ``next_state`` whose PI increment is
    ``increment`` (:func:`step`), (..., N).

    "terminal" reward mode: -(J_i(k+1) - J_i(k)), so the return is -J_i. "shaped": the
    terms paid at T move into the potential, r = -(running increment) + Phi(k+1) - Phi(k),
    so the return is -J_i - Phi(0) (Ng, Harada & Russell 1999, gamma = 1). Either is
    divided by ``config.reward_scale`` (the rewards' unit).
    """
    cfg = model.config
    running = increment.effort + increment.penalty
    if cfg.collision_avoidance == "running":
        running = running + increment.collision
    if cfg.reward_mode == "shaped":
        r = -running + potential(model, next_state) - potential(model, state)
    else:
        at_end = increment.terminal
        if cfg.collision_avoidance == "terminal":
            at_end = at_end + increment.collision
        r = -(running + at_end)
    # the rewards' unit: the return is -J_i / reward_scale (info["pi"] stays J_i)
    return r if cfg.reward_scale == 1.0 else r / cfg.reward_scale
