"""One platoon on Python floats: the reference step (:func:`platoon_env.core.step.step`)
and the batched core's bookkeeping (:mod:`platoon_env.core.sim`) for the PettingZoo
ParallelEnv of a small platoon (N <= 32).

An optimisation of core.step, parity-tested against core.step: Python floats for
N <= 32, where the batched functions' ~60 numpy calls on arrays of 4-5 numbers cost more
(~1 us each, whatever they compute) than the arithmetic. The functions here are the
batched core's equations, operation for operation in the same order, on Python floats
(IEEE doubles, as numpy's), so their results equal the batched functions' bit for bit.
What only numpy computes in a given order (the terminal cost's einsum, the information
model) is still computed by the batched functions.

:func:`one_step`, :func:`one_fields`, :func:`one_observation` and
:func:`one_global_state` are :func:`platoon_env.core.sim.step`,
:func:`~platoon_env.core.sim.observe` and :func:`~platoon_env.core.sim.global_state` of one
platoon (:class:`OneState`: a :class:`~platoon_env.core.sim.SimState` holding a single
platoon, B = 1, without its batch axis; :func:`one_state` and :func:`batch_of_one`
convert). Shapes: N followers, N+1 vehicles (leader at index 0).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import game, information
from platoon_env.core.model import Model
from platoon_env.core.sim import OBS_DIM, SimState, terminal_cost


class OneState(NamedTuple):
    """:class:`SimState` of one platoon without the batch axis, as Python lists
    (:func:`one_state`, :func:`batch_of_one`)."""

    p: list[float]  # (N+1,) positions [m]
    v: list[float]  # (N+1,) velocities [m/s]
    a: list[float]  # (N+1,) accelerations [m/s^2]
    k: int  # steps taken
    u_prev: list[float]  # (N+1,) inputs of the previous step
    effort: list[float]  # (N,) as SimState, per follower
    terminal: list[float]
    collision_cost: list[float]
    penalty: list[float]
    potential: list[float]
    shaping_offset: list[float]
    min_gap: list[float]
    in_collision: list[bool]
    collided: list[bool]
    done: bool


def one_state(state: SimState) -> OneState:
    """The :class:`OneState` of a :class:`SimState` that holds one platoon (B = 1)."""
    x = state.x[0]
    return OneState(
        x[:, 0].tolist(), x[:, 1].tolist(), x[:, 2].tolist(), int(state.k[0]),
        state.u_prev[0].tolist(), state.effort[0].tolist(), state.terminal[0].tolist(),
        state.collision_cost[0].tolist(), state.penalty[0].tolist(),
        state.potential[0].tolist(), state.shaping_offset[0].tolist(),
        state.min_gap[0].tolist(), state.in_collision[0].tolist(),
        state.collided[0].tolist(), bool(state.done[0]),
    )


def batch_of_one(one: OneState) -> SimState:
    """The :class:`SimState` (B = 1, C-contiguous arrays) of a :class:`OneState`."""
    return SimState(
        x=np.array([[one.p, one.v, one.a]]).transpose(0, 2, 1).copy(),
        k=np.array([one.k], dtype=np.int64),
        u_prev=np.array([one.u_prev]),
        effort=np.array([one.effort]),
        terminal=np.array([one.terminal]),
        collision_cost=np.array([one.collision_cost]),
        penalty=np.array([one.penalty]),
        potential=np.array([one.potential]),
        shaping_offset=np.array([one.shaping_offset]),
        min_gap=np.array([one.min_gap]),
        in_collision=np.array([one.in_collision], dtype=bool),
        collided=np.array([one.collided], dtype=bool),
        done=np.array([one.done]),
    )


def one_fields(model: Model, one: OneState) -> list[list[float]]:
    """The perfect-information observation fields of each follower, (N, 12) as lists
    (:func:`~platoon_env.core.sim.observe`'s, before the cast to float32)."""
    c = model.floats
    K = model.n_steps
    k = one.k
    k0 = min(k, K)
    s = model.config.horizon - model.config.dt * k0 if k0 < K else 0.0
    row0, row1, row2 = model.free_group[k0].tolist()  # e^{sA} entries per lag group
    ttg = 1.0 - k / K
    p, v, a, u, g = one.p, one.v, one.a, one.u_prev, c.gidx
    out = []
    for i in range(1, len(p)):
        j = i - 1
        d0 = p[j] - p[i]
        d1 = v[j] - v[i]
        y_p = d0 - c.spacing[j]
        a_j, a_i, g_j, g_i = a[j], a[i], g[j], g[i]
        out.append([
            y_p, d1, a_j - a_i,
            (y_p + s * d1) + (row0[g_j] * a_j - row0[g_i] * a_i),
            d1 + (row1[g_j] * a_j - row1[g_i] * a_i),
            row2[g_j] * a_j - row2[g_i] * a_i,
            d0 - c.safe[j], ttg, u[j], *c.static[j],
        ])
    return out


def one_observation(model: Model, one: OneState, fields: list[list[float]],
                    info: information.InfoState | None = None,
                    state: SimState | None = None) -> NDArray[np.float32]:
    """(N, D) float32 observations of one platoon from its :func:`one_fields`; with an
    information state, through :func:`platoon_env.core.information.observe_into` (``state``:
    the one's :func:`batch_of_one`, if at hand)."""
    if info is None:
        return np.array(fields, dtype=np.float32)
    s = batch_of_one(one) if state is None else state
    n1 = len(one.p)
    F = np.zeros((OBS_DIM, n1))
    F[:, :-1] = np.array(fields).T
    F = information.observe_into(model, s.x, s.k, info, F)
    return F[:, :-1].T.astype(np.float32)


def one_step(model: Model, one: OneState, u_followers: list[float]
             ) -> tuple[OneState, list[float], bool, list[list[float]]]:
    """:func:`~platoon_env.core.sim.step` of one platoon on floats: (the new state, its rewards
    (N,), terminated, the new state's :func:`one_fields`). Truncation is never set here.

    An optimisation of :func:`platoon_env.core.step.step` (parity-tested against core.step):
    list comprehensions on Python floats instead of ~60 numpy calls on arrays of N+1
    numbers."""
    cfg = model.config
    c = model.floats
    dt = cfg.dt
    K = model.n_steps
    k = one.k
    n1 = len(one.p)
    u = [c.leader_u[min(k, K - 1)], *u_followers]
    p, v, a = one.p, one.v, one.a
    pa, va, aa, pu, vu, au = c.pa, c.va, c.aa, c.pu, c.vu, c.au
    p2 = [p[j] + dt * v[j] + pa[j] * a[j] + pu[j] * u[j] for j in range(n1)]
    v2 = [v[j] + va[j] * a[j] + vu[j] * u[j] for j in range(n1)]
    a2 = [aa[j] * a[j] + au[j] * u[j] for j in range(n1)]
    k2 = k + 1
    at_end = k2 >= K
    if cfg.effort == "absolute":
        step_cost = [dt * (w * w) for w in u_followers]
    else:
        step_cost = [dt * ((u[j] - u[j + 1]) * (u[j] - u[j + 1])) for j in range(n1 - 1)]
    effort = [e + w for e, w in zip(one.effort, step_cost, strict=True)]
    collision_cost = one.collision_cost
    if cfg.collision_avoidance == "running":
        mu, shift, eps, h = c.mu, c.shift, cfg.epsilon, 0.5 * dt
        run = []
        for j in range(n1 - 1):
            i = j + 1
            terms = []
            for P, V, A in ((p, v, a), (p2, v2, a2)):
                z = P[j] - P[i] - c.spacing[j] + shift[j]
                dv, da = V[j] - V[i], A[j] - A[i]
                # game.collision_value at game.collision_offset, on floats, in its order
                terms.append(1.0 / (mu[j] * (z * z + dv * dv + da * da) + eps))
            run.append(h * (terms[0] + terms[1]))
        step_cost = [w + r for w, r in zip(step_cost, run, strict=True)]
        collision_cost = [cc + r for cc, r in zip(collision_cost, run, strict=True)]
    gaps = [p2[j] - p2[j + 1] for j in range(n1 - 1)]
    in_coll = [gap < r for gap, r in zip(gaps, c.safe, strict=True)]
    # np.minimum(min_gap, gap): the second when not smaller (or a nan)
    min_gap = [m if (m < gap or m != m) else gap for m, gap in zip(one.min_gap, gaps, strict=True)]
    penalty = one.penalty
    if cfg.collision_penalty > 0:
        cp = cfg.collision_penalty
        pen = [cp * (1.0 if now and not before else 0.0)
               for now, before in zip(in_coll, one.in_collision, strict=True)]
        step_cost = [w + q for w, q in zip(step_cost, pen, strict=True)]
        penalty = [q0 + q for q0, q in zip(penalty, pen, strict=True)]
    new = OneState(p2, v2, a2, k2, u, effort, one.terminal, collision_cost, penalty,
                   one.potential, one.shaping_offset, min_gap, in_coll,
                   [was or now for was, now in zip(one.collided, in_coll, strict=True)], False)
    fields = one_fields(model, new)
    reward = [-w for w in step_cost]
    terminal = one.terminal
    if at_end:  # the terminal cost, by the batched functions (einsum's order)
        y = np.array([[f[:3] for f in fields]])  # (1, N, 3): y(T) = fields 0-2
        terminal = (np.asarray(one.terminal)
                    + game.terminal_error_cost(y, model.omega)[0]).tolist()
        if cfg.collision_avoidance == "terminal":
            ca_T = game.collision_term(y, model.spacing, model.safe, model.mu, cfg.epsilon)
            collision_cost = (np.asarray(collision_cost) + ca_T[0]).tolist()
    potential = one.potential
    if cfg.reward_mode == "shaped":
        yhat = np.array([[f[3:6] for f in fields]])  # (1, N, 3) C-contiguous
        potential = (-terminal_cost(model, yhat)[0]).tolist()
        reward = [(r + q) - q0 for r, q, q0 in zip(reward, potential, one.potential, strict=True)]
    elif at_end:
        cost = terminal_cost(model, np.array([[f[:3] for f in fields]]))[0].tolist()
        reward = [r - q for r, q in zip(reward, cost, strict=True)]
    if cfg.reward_scale != 1.0:  # the rewards' unit (PlatoonConfig.reward_scale)
        reward = [r / cfg.reward_scale for r in reward]
    terminated = at_end or (cfg.terminate_on_collision and any(in_coll))
    new = new._replace(terminal=terminal, collision_cost=collision_cost,
                       potential=potential, done=terminated)
    return new, reward, terminated, fields


def one_global_state(model: Model, one: OneState) -> NDArray[np.float32]:
    """:func:`~platoon_env.core.sim.global_state` of one platoon, (1 + 4 (N+1),) float32."""
    vals = [1.0 - one.k / model.n_steps]
    p0 = one.p[0]
    for P, V, A, U in zip(one.p, one.v, one.a, one.u_prev, strict=True):
        vals += (P - p0, V, A, U)
    return np.array(vals, dtype=np.float32)
