"""The batched functional core: reset, step, observe. numpy only; no Python loop over
vehicles or platoons. Every env in this package (the PettingZoo ParallelEnv, the
Gymnasium views, the vector envs) is a thin adapter over these functions.

The step is an optimisation of the reference step :func:`platoon_env.core.step.step`
(the physics and the PI increments written once, readably), parity-tested against
core.step. It trades readability for one fused pass of numpy calls over the whole batch:
flat per-vehicle rows, scratch reused between steps, the terms summed in the order of the
reference's equations so that the states and PI terms come out as its own.
:func:`step_observe` + :func:`observation` (the batched adapters) equal :func:`step` then
:func:`observe` bit for bit: one pass shares the component differences and the
free-response prediction between the step, the observation and the shaping potential,
in blocks of platoons that stay in the cache (:data:`STEP_BLOCK_VEHICLES`). The
ParallelEnv of a small platoon (N <= 32) steps the same equations, in the same order, on
the Python floats of one platoon instead (:mod:`platoon_env.core.sim_scalar`), where these
functions would spend their time in the overhead of ~60 numpy calls on arrays of a few
numbers.

Shapes: B platoons, N followers, N+1 vehicles (leader at index 0), K = T/dt steps.

Rewards (per follower, per step k -> k+1, all in units of the PI)::

    terminal mode:  r_k = -(dt * effort_k + R_k + P_k) - [k+1 == K] (omega |y_K|^2 + C_K)
    shaped mode:    r_k = -(dt * effort_k + R_k + P_k) + Phi_{k+1} - Phi_k
    Phi_k = -(omega |yhat_k|^2 + C(yhat_k)),   yhat_k = x_{i-1}^free(T) - x_i^free(T) - d_hat

where effort_k is the effort integrand of the (constant) inputs on step k, R_k the
running collision term on the step (trapezoidal, "running" mode only), C the terminal
collision term ("terminal" mode only, else 0), P_k the collision penalty, and
x^free(T) = e^{(T-t_k) A} x(t_k) the free (zero-input) response to the horizon. At k = K,
yhat_K = y_K, so Phi_K is minus the terminal cost and the shaped return is
``-J_i - Phi_0`` (Ng, Harada & Russell 1999, with gamma = 1): it differs from -J_i by a
constant of the initial state alone, reported as ``shaping_offset`` = -Phi_0.
"""

from __future__ import annotations

from typing import Any, NamedTuple, overload

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import game, information
from platoon_env.core.initial_states import (  # noqa: F401  (re-exported: sim's names before)
    sample_initial_states,
    sample_initial_states_per_platoon,
)
from platoon_env.core.model import Model, ThreadScratch

F64 = NDArray[np.float64]
OBS_DIM = 12
OBS_FIELDS = (
    "gap_error",  # y_p = p_{i-1} - p_i - d_i [m]
    "rel_velocity",  # y_v = v_{i-1} - v_i [m/s]
    "rel_acceleration",  # y_a = a_{i-1} - a_i [m/s^2]
    "pred_gap_error",  # free-response prediction of y_p(T) [m]
    "pred_rel_velocity",  # ... of y_v(T) [m/s]
    "pred_rel_acceleration",  # ... of y_a(T) [m/s^2]
    "safety_margin",  # p_{i-1} - p_i - r_i [m]; < 0 is a collision
    "time_to_go",  # (T - t) / T in [0, 1]
    "predecessor_input",  # u_{i-1} on the previous step [m/s^2] (0 at t = 0)
    "omega",  # omega_i
    "mu",  # mu_i
    "tau",  # tau_i [s]
)
#: The observation layout of a config (OBS_FIELDS, plus a topology's fields) and its
#: length: :func:`platoon_env.core.information.obs_fields`, ``obs_dim``.
obs_fields = information.obs_fields
obs_dim = information.obs_dim


class SimState(NamedTuple):
    """State of B platoons. Every field has a leading batch axis. The states :func:`step`
    returns hold ``x`` as a transposed view of contiguous (3, B, N+1) position, velocity
    and acceleration rows (the next step reads them without strides); any (B, N+1, 3)
    array is accepted."""

    x: F64  # (B, N+1, 3) [m, m/s, m/s^2]
    k: NDArray[np.int64]  # (B,) steps taken
    u_prev: F64  # (B, N+1) inputs of the previous step (0 before the first)
    effort: F64  # (B, N) accumulated effort cost  int effort dt
    terminal: F64  # (B, N) omega |y(T)|^2, 0 until t = T
    collision_cost: F64  # (B, N) accumulated collision-avoidance term
    penalty: F64  # (B, N) accumulated collision penalties
    potential: F64  # (B, N) Phi at the current step (shaped mode; else 0)
    shaping_offset: F64  # (B, N) -Phi_0
    min_gap: F64  # (B, N) smallest sampled gap so far [m]
    in_collision: NDArray[np.bool_]  # (B, N) gap < r_i now
    collided: NDArray[np.bool_]  # (B, N) gap < r_i at some sample so far
    done: NDArray[np.bool_]  # (B,) terminated or truncated


def pi(state: SimState) -> F64:
    """J_i accumulated so far, (B, N): effort + terminal + collision + penalty
    (:func:`platoon_env.core.game.pi_total`); at t = T the PI of the episode."""
    return game.pi_total(state.effort, state.terminal, state.collision_cost, state.penalty)


class StepResult(NamedTuple):
    state: SimState
    reward: F64  # (B, N)
    terminated: NDArray[np.bool_]  # (B,)
    truncated: NDArray[np.bool_]  # (B,)
    u: F64  # (B, N+1) applied inputs (leader first)


# ---------------------------------------------------------------- the batched core
# Per-vehicle quantities are computed on the flat (B (N+1),) vehicle axis, where slot j
# of a platoon holds follower j+1's value (a difference x_j - x_{j+1}) and slot N (the
# last of each platoon) is scratch: numpy's inner loops then run over the whole batch,
# not over the N+1 vehicles of one platoon (an inner loop of length 5 costs several
# times a long one), and temporaries are reused (``out=``): at B = 16384 each pass over
# memory, not its arithmetic, is the cost of an operation. A step's temporaries, their
# views and its constants (as 0-d arrays: a Python float operand costs a conversion a
# call) are cached per model, block size and thread (:func:`_scratch`): at small N a
# step is ~35 numpy calls' dispatch. Every sum is formed in the order of the equations
# in the docstrings, so fusing passes changes no bit.


def _components(x: F64) -> F64 | None:
    """(3, B (N+1)): the contiguous position, velocity and acceleration rows behind a
    state ``x`` (B, N+1, 3) that the core built (a transposed view of them, see
    :func:`_propagate`); None for any other layout (an initial state, a copy)."""
    t = x.transpose(2, 0, 1)
    # each component's (B, N+1) rows contiguous (a block of them too): a view
    return t.reshape(3, -1) if t[0].flags.c_contiguous and t.dtype == np.float64 else None


def _differences(x: F64, d: F64) -> None:
    """Fill d (3, B (N+1)) with x_j - x_{j+1} per component on the flat vehicle axis
    (slot N of each platoon is scratch; the very last one is set to 0)."""
    S = _components(x)
    d[:, -1] = 0.0
    if S is not None:
        np.subtract(S[:, :-1], S[:, 1:], out=d[:, :-1])
    else:
        xf = x.reshape(-1, 3)
        np.subtract(xf[:-1].T, xf[1:].T, out=d[:, :-1])


def _uniform_step(k: NDArray[np.int64]) -> int | None:
    """k[0] when every platoon is at the same step (the usual case: synchronised
    fixed-horizon episodes), else None."""
    k0 = int(k[0])  # (count_nonzero: a fraction of the time of .all() on small arrays)
    return k0 if k.shape[0] == 1 or not np.count_nonzero(k != k0) else None


def _scaled_accelerations(model: Model, a: F64, k: NDArray[np.int64], k0: int | None,
                          out: F64) -> F64 | float:
    """Fill out (3, B, N+1) with c_r a per vehicle (r = 0, 1, 2), the acceleration terms
    of the free response e^{sA} x (``dynamics.expA``: e^{sA} = [[1, s, c0], [0, 1, c1],
    [0, 0, c2]] per vehicle) from the accelerations ``a`` (B, N+1) at the steps ``k``,
    s = T - t_k; returns s (0-d, or per flat vehicle (B (N+1),)). ``k0``: the step of
    every platoon (:func:`_uniform_step`), or None."""
    K = model.n_steps
    if k0 is not None:  # one row of the table for every platoon
        k0 = min(k0, K)
        s_k, c = _free_table(model)
        np.multiply(c[k0], a, out=out)
        return s_k[k0]
    kk = np.minimum(k, K)
    s = np.repeat(np.where(kk >= K, 0.0, model.config.horizon - model.config.dt * kk),
                  a.shape[1])
    np.multiply(model.free_rows(kk).transpose(1, 0, 2), a, out=out)
    return s


def _free_table(model: Model) -> tuple[list[F64], list[F64]]:
    """Per step k <= K: s = T - t_k (0 at K) as a 0-d array (numpy converts a Python
    float operand at every call) and the coefficients c_r of :func:`_scaled_accelerations`
    as (3, 1, 1) (one lag) or (3, 1, N+1) columns (cached)."""
    out = model.cache.free_table
    if out is None:
        K, cfg = model.n_steps, model.config
        out = ([np.array(cfg.horizon - cfg.dt * k if k < K else 0.0) for k in range(K + 1)],
               [c[:, :1, None] if model.n_groups == 1
                else c[:, model.gidx][:, None, :] for c in model.free_group])
        model.cache.free_table = out
    return out


class _Views(NamedTuple):
    """Views of observation fields F (12, B (N+1)) that a step writes (:func:`_views`)."""

    F: F64
    gaps: F64  # F[0] as (B, N), scratch slots dropped
    r: tuple[F64, ...]  # the rows F[0], ..., F[8]
    followers: F64  # (12, B, N): the followers' slots
    flat: tuple[F64, F64] | None  # rows 0-2, 3-5 as one flat row less its last (F contiguous)


def _views(F: F64, B: int, n1: int) -> _Views:
    flat = ((F[0:3].reshape(-1)[:-1], F[3:6].reshape(-1)[:-1]) if F.flags.c_contiguous
            else None)
    return _Views(F, F[0].reshape(B, n1)[:, :-1], tuple(F[:9]),
                  F.reshape(F.shape[0], B, n1)[:, :, :-1], flat)


def _predict(V: _Views, s: F64 | float) -> None:
    """The free-response errors in rows 3-5 of F (R >= 8, B (N+1)), which hold the
    differences c_{i-1} a_{i-1} - c_i a_i of :func:`_scaled_accelerations` (flat, as
    :func:`_differences`), with the gap errors y_p in row 0 and y_v = d_1 in row 1:
    yhat_i = e^{(T-t_k) A_{i-1}} x_{i-1} - e^{(T-t_k) A_i} x_i - d_hat_i, the error at T
    if no vehicle applied any more input::

        yhat_p = (y_p + s y_v) + (c0_{i-1} a_{i-1} - c0_i a_i)
        yhat_v = y_v + (c1_{i-1} a_{i-1} - c1_i a_i),   yhat_a = c2_{i-1} a_{i-1} - c2_i a_i

    Row 7 (time to go, written after) is the scratch row of y_p + s y_v.
    """
    r = V.r
    np.multiply(s, r[1], out=r[7])
    np.add(r[0], r[7], out=r[7])
    np.add(r[7], r[3], out=r[3])  # (y_p + s y_v) + the differences
    np.add(r[1], r[4], out=r[4])  # y_v + the differences


def _followers(F: F64, B: int, n1: int, dtype: Any = np.float64) -> Any:
    """(B, N, D) C-contiguous of ``dtype`` from flat fields F (D, B (N+1)), scratch slots
    dropped: one transposing pass (with the cast)."""
    out = np.empty((B, n1 - 1, F.shape[0]), dtype=dtype)
    out.transpose(2, 0, 1)[...] = F.reshape(F.shape[0], B, n1)[:, :, :-1]
    return out


def _free_errors(model: Model, x: F64, k: NDArray[np.int64]) -> F64:
    """yhat of :func:`_predict` as (B, N, 3), C-contiguous (einsum's reduction order,
    in the terminal cost, depends on the memory layout)."""
    B, n1 = x.shape[0], x.shape[1]
    d = np.empty((9, B * n1))  # rows 0-8 of the observation fields (:func:`_predict`)
    s = _state_differences(model, x, k, _uniform_step(k), d)
    np.subtract(d[0], _tiled(model, B).spacing, out=d[0])
    _predict(_views(d, B, n1), s)
    return _followers(d[3:6], B, n1)


def free_errors(model: Model, x: F64, k: NDArray[np.int64]) -> F64:
    """The free-response prediction of the errors at t = T, (B, N, 3).

    yhat_i = e^{(T-t_k) A_{i-1}} x_{i-1} - e^{(T-t_k) A_i} x_i - d_hat_i: the error y_i(T)
    if no vehicle applied any more input after step k, from the states ``x``
    (B, N+1, 3) [m, m/s, m/s^2] at the steps ``k`` (B,) (clipped to K). The observations'
    ``pred_*`` fields and the shaping potential are this function; with equal lags it is
    e^{(T-t_k) A} y_i(t_k). An optimisation of :func:`platoon_env.core.step.free_errors`
    (the differences of the states first, then the free response: another association,
    so the last bits may differ), parity-tested against it.
    """
    return _free_errors(model, np.asarray(x, dtype=float), np.asarray(k, dtype=np.int64))


def terminal_cost(model: Model, y: F64) -> F64:
    """omega_i |y_i|^2, plus c_i(y_i) in the "terminal" collision mode, (B, N), at the
    errors y (B, N, 3): the cost paid at T, and minus the shaping potential at the
    free-response errors (module docstring)."""
    cost = game.terminal_error_cost(y, model.omega)
    if model.config.collision_avoidance == "terminal":
        cost = cost + game.collision_term(
            y, model.spacing, model.safe, model.mu, model.config.epsilon
        )
    return cost


def _potential(model: Model, x: F64, k: NDArray[np.int64]) -> F64:
    return -terminal_cost(model, _free_errors(model, x, k))


def init(model: Model, x0: F64) -> SimState:
    """Initial state of B platoons from x0 (B, N+1, 3)."""
    x0 = np.array(x0, dtype=float)
    B, n1 = x0.shape[0], x0.shape[1]
    n = n1 - 1
    k = np.zeros(B, dtype=np.int64)
    g = game.gaps(x0)
    if model.config.reward_mode == "shaped":
        phi = _potential(model, x0, k)
    else:
        phi = np.zeros((B, n))
    zeros = np.zeros((B, n))
    coll = g < model.safe
    return SimState(
        x=x0,
        k=k,
        u_prev=np.zeros((B, n1)),
        effort=zeros,
        terminal=zeros.copy(),
        collision_cost=zeros.copy(),
        penalty=zeros.copy(),
        potential=phi,
        shaping_offset=-phi,
        min_gap=g,
        in_collision=coll,
        collided=coll.copy(),
        done=np.zeros(B, dtype=bool),
    )


#: Vehicles per block of the batched step. B (N+1) vehicles are stepped in
#: round(B (N+1) / STEP_BLOCK_VEHICLES) blocks (at least one, at most one a platoon) of
#: whole platoons, as equal as may be: :func:`step` and :func:`step_observe` run their
#: ~35 passes over memory block after block, each block writing its rows of the outputs
#: (allocated once for the batch), so that a block's temporaries and the observation
#: fields it casts to float32 (a scratch of one block, :func:`step_observe`) stay in the
#: cache between passes (about 300 bytes a vehicle: 20 MB for a block, within this
#: machine's 32 MB L3) instead of streaming from memory in every pass. Every operation in
#: a block is elementwise per vehicle or per platoon, so the blocks change no bit; what
#: reduces over the three components (the terminal cost's einsum) runs on the whole batch
#: after the blocks. Much smaller blocks pay numpy's per-call overhead once a block, much
#: larger ones fall out of the cache (:func:`platoon_env.bench.core_blocks` compares the
#: default with one block); below 98304 vehicles a step is one block.
STEP_BLOCK_VEHICLES = 65536


def step(model: Model, state: SimState, u_followers: F64, *,
         block_vehicles: int | None = None) -> StepResult:
    """Advance B platoons by one step of length dt under inputs u_followers (B, N) [m/s^2].

    :func:`platoon_env.core.step.step` and :func:`~platoon_env.core.step.reward` of a
    batch, with the episode's bookkeeping (gaps, collisions, termination), optimised as
    one fused pass over the batch; parity-tested against core.step.

    Pure: ``state`` is not modified. Inputs must already be finite and inside the
    action bound (the adapters validate and clip). ``block_vehicles``: vehicles per block
    (default :data:`STEP_BLOCK_VEHICLES`; the result does not depend on it).
    """
    return _step(model, state, np.asarray(u_followers, dtype=float), None, block_vehicles, None)


@overload
def step_observe(model: Model, state: SimState, u_followers: F64, out: F64 | None = None, *,
                 block_vehicles: int | None = None, observations: None = None,
                 ) -> tuple[StepResult, F64]: ...
@overload
def step_observe(model: Model, state: SimState, u_followers: F64, out: F64 | None = None, *,
                 block_vehicles: int | None = None, observations: NDArray[np.float32],
                 ) -> tuple[StepResult, F64 | None]: ...
def step_observe(
    model: Model, state: SimState, u_followers: F64, out: F64 | None = None, *,
    block_vehicles: int | None = None, observations: NDArray[np.float32] | None = None,
) -> tuple[StepResult, F64 | None]:
    """:func:`step`, and the perfect-information observation fields of the new state,
    (12, B (N+1)) float64 on the flat vehicle axis (for :func:`observation`; None with
    ``observations``, below, unless the reward is shaped): one pass
    shares the component differences between the observation and the errors, and the
    free-response prediction between the observation and the shaping potential. Equal,
    bit for bit, to ``step`` followed by ``observe``.

    ``out``: a buffer from :func:`fields_buffer` to fill (its constant rows are written
    once, there), else a new one. ``block_vehicles``: as :func:`step`.
    ``observations``: a (B, N, 12) float32 array to fill, block by block, with the
    perfect-information observations of the new state (what :func:`observation` makes
    of the fields without an information state, bit for bit). Then, unless the reward
    is shaped (its potential is computed from the fields of the whole batch), nothing
    reads the float64 fields after their block has cast them: each block computes them
    in one scratch of a block (:func:`_scratch`, not 96 bytes a vehicle written to
    memory), ``out`` is left untouched, and the fields returned are None.
    """
    x = state.x
    u = np.asarray(u_followers, dtype=float)
    if observations is not None and model.config.reward_mode != "shaped":
        return _step(model, state, u, None, block_vehicles, observations), None
    F = fields_buffer(model, x.shape[0]) if out is None else out
    return _step(model, state, u, F, block_vehicles, observations), F


def fields_buffer(model: Model, B: int) -> F64:
    """A (12, B (N+1)) float64 buffer for the observation fields of B platoons, with the
    per-vehicle constants (fields 9-11: omega, mu, tau) already in place."""
    F = np.empty((OBS_DIM, B * (model.n_followers + 1)))
    F[9:12] = _tiled(model, B).static
    return F


def _scratch(model: Model, B: int, fields: bool) -> tuple[_FlatCoefficients, _Views | None]:
    """The step coefficients of a block of B platoons (:func:`_coefficients`, with their
    scratch) and, if ``fields``, :func:`_views` of a :func:`fields_buffer` of B platoons
    that every step of ``model`` in this thread reuses (cached in
    :meth:`~platoon_env.core.model.Model.thread_cache`: no large array allocated a step; what
    its scratch slots hold is never read)."""
    cache = model.thread_cache()
    V: _Views | None = None
    if fields:
        V = cache.fields.get(B)
        if V is None:
            F = fields_buffer(model, B)
            F[:9] = 0.0
            V = cache.fields[B] = _views(F, B, model.n_followers + 1)
    return _coefficients(model, B, cache), V


class _StepOut(NamedTuple):
    """The per-platoon outputs of a step that its blocks fill (rows of B platoons);
    ``collision_cost`` and ``penalty`` only where the config accumulates them."""

    u: F64  # (B, N+1) applied inputs
    reward: F64  # (B, N) minus this step's cost (effort, running term, penalty)
    effort: F64  # (B, N)
    collision_cost: F64 | None  # (B, N), running collision avoidance only
    penalty: F64 | None  # (B, N), collision penalty > 0 only
    min_gap: F64  # (B, N)
    in_collision: NDArray[np.bool_]  # (B, N)
    collided: NDArray[np.bool_]  # (B, N)


def _step(model: Model, state: SimState, u_followers: F64, F: F64 | None,
          block_vehicles: int | None, obs: NDArray[np.float32] | None) -> StepResult:
    cfg = model.config
    K = model.n_steps
    B, n1 = state.x.shape[0], state.x.shape[1]
    n = n1 - 1
    k0 = _uniform_step(state.k)  # the step of every platoon, or None
    k_new = state.k + 1
    # (B,) terminated (T reached, so far), truncated (never), done: one allocation
    ends = np.zeros((3, B), dtype=bool)
    terminated, truncated, done = ends[0], ends[1], ends[2]
    u = np.empty((B, n1))  # the applied inputs, leader first
    if k0 is None:
        np.greater_equal(k_new, K, out=terminated)
        any_end = bool(np.count_nonzero(terminated))
        u[:, 0] = model.leader_u[np.minimum(state.k, K - 1)]
    else:
        any_end = k0 + 1 >= K
        if any_end:
            ends[::2] = True  # terminated, and done (= terminated, set again below)
        u[:, 0] = model.floats.leader_u[min(k0, K - 1)]
    u[:, 1:] = u_followers
    X = np.empty((3, B, n1))  # the new state's position, velocity, acceleration rows
    x_new = X.transpose(1, 2, 0)  # (B, N+1, 3), see _propagate
    running, penalised = cfg.collision_avoidance == "running", cfg.collision_penalty > 0
    rows = np.empty((3 + running + penalised, B, n))  # the (B, N) float outputs
    flags = np.empty((2, B, n), dtype=bool)
    out = _StepOut(u, rows[0], rows[1], rows[3] if running else None,
                   rows[-1] if penalised else None, rows[2], flags[0], flags[1])
    target = STEP_BLOCK_VEHICLES if block_vehicles is None else block_vehicles
    n_blocks = min(B, max(1, round(B * n1 / target)))
    per = -(-B // n_blocks)  # platoons a block, as equal as may be
    scratch = F is None and obs is not None  # fields in a block's scratch (step_observe)
    if per >= B:  # one block
        c, V = _scratch(model, B, scratch)
        _step_block(model, state, u_followers, k_new, k0, X, out, c,
                    V if scratch else None if F is None else _views(F, B, n1), obs, scratch,
                    True)
    else:
        for b0 in range(0, B, per):
            blk = slice(b0, b0 + per)
            b1 = min(b0 + per, B)
            c, V = _scratch(model, b1 - b0, scratch)
            _step_block(model, SimState._make(f[blk] for f in state), u_followers[blk],
                        k_new[blk], k0, X[:, blk],
                        _StepOut._make(None if f is None else f[blk] for f in out), c,
                        V if scratch else None if F is None
                        else _views(F[:, b0 * n1:b1 * n1], b1 - b0, n1),
                        None if obs is None else obs[blk], scratch, False)

    effort, reward = out.effort, out.reward
    collision_cost = state.collision_cost if out.collision_cost is None else out.collision_cost
    penalty = state.penalty if out.penalty is None else out.penalty
    terminal = state.terminal
    if any_end:
        # C-contiguous: einsum's reduction order (last bits) depends on the layout
        y_new = np.ascontiguousarray(game.errors(x_new, model.spacing))
        term_err = np.where(terminated[:, None], game.terminal_error_cost(y_new, model.omega), 0.0)
        terminal = state.terminal + term_err
        if cfg.collision_avoidance == "terminal":
            ca_T = game.collision_term(y_new, model.spacing, model.safe, model.mu, cfg.epsilon)
            collision_cost = collision_cost + np.where(terminated[:, None], ca_T, 0.0)
    if cfg.reward_mode == "shaped":
        if F is None:
            phi = _potential(model, x_new, k_new)
        else:  # the prediction is observation fields 3-5
            phi = -terminal_cost(model, _followers(F[3:6], B, n1))
        reward = reward + phi - state.potential
    else:
        phi = state.potential
        if any_end:
            reward = reward - np.where(terminated[:, None], terminal_cost(model, y_new), 0.0)

    # T is part of the game (the terminal cost is paid at T, time to go is observed):
    # reaching it terminates the episode, it never truncates it (docs/env.md, Episode End)
    if cfg.terminate_on_collision:
        terminated |= out.in_collision.any(axis=1)
    if k0 is None or cfg.terminate_on_collision:
        done[:] = terminated  # done = terminated | truncated: the core never truncates
    new_state = SimState(  # positional (a fraction of the keywords' time), in field order:
        x_new, k_new, out.u,  # x, k, u_prev
        effort, terminal, collision_cost, penalty,
        phi, state.shaping_offset,  # potential, shaping_offset
        out.min_gap, out.in_collision, out.collided, done,
    )
    if cfg.reward_scale != 1.0:  # the rewards' unit (PlatoonConfig.reward_scale)
        reward = reward / cfg.reward_scale
    return StepResult(new_state, reward, terminated, truncated, out.u)


def _step_block(model: Model, state: SimState, u_followers: F64, k_new: NDArray[np.int64],
                k0: int | None, X: F64, o: _StepOut, c: _FlatCoefficients, V: _Views | None,
                obs: NDArray[np.float32] | None, scratch: bool, whole: bool) -> None:
    """The elementwise part of :func:`step` for one block of platoons: the state update
    and PI increments of :func:`platoon_env.core.step.step`, traded for one fused numpy
    pass over the block's flat rows into preallocated outputs (parity-tested against
    core.step). ``state``,
    ``u_followers``, ``k_new`` (the steps after this one) are the block's rows; ``X``
    (3, B, N+1) (the new states' component rows, :func:`_propagate`), ``o`` (``u``
    already filled), the observation fields' :func:`_views` ``V`` (or None; a block's
    ``scratch``, or its rows of the batch's) and ``obs`` (their float32 observations, or
    None) are the block's rows of the outputs, filled here; ``c``: its coefficients;
    ``whole``: the block is the batch. The reward is left as minus the step's cost
    (effort, running collision term, penalty), formed negated: -(c_1 + c_2) = -c_1 - c_2
    and e - (-c) = e + c bit for bit; the terminal cost and the shaping potential are
    added on the whole batch."""
    cfg = model.config
    u = o.u
    S = X.reshape(3, -1)  # a view: each component's block of rows is contiguous
    _propagate(state.x, u, S, c)
    reward = o.reward  # this block's own rows
    if cfg.effort == "absolute":  # u_i^2 of game.effort_rate, on the contiguous inputs
        np.multiply(u_followers, u_followers, out=reward)
    else:
        reward[...] = game.effort_rate(u, cfg.effort)
    np.multiply(c.neg_dt, reward, out=reward)
    np.subtract(state.effort, reward, out=o.effort)
    if o.collision_cost is not None:  # running collision avoidance (elementwise)
        dt = cfg.dt
        y_old = game.errors(state.x, model.spacing)
        y_new = game.errors(X.transpose(1, 2, 0), model.spacing)
        c_old = game.collision_term(y_old, model.spacing, model.safe, model.mu, cfg.epsilon)
        c_new = game.collision_term(y_new, model.spacing, model.safe, model.mu, cfg.epsilon)
        run = 0.5 * dt * (c_old + c_new)
        np.subtract(reward, run, out=reward)
        np.add(state.collision_cost, run, out=o.collision_cost)

    g = c.g  # gaps p_{i-1} - p_i (B, N), contiguous
    if V is not None:  # the observation fields of the new state, whose row 0 holds the gaps
        k1 = None if k0 is None else k0 + 1
        s = _scaled_accelerations(model, X[2], k_new, k1, c.T3)
        # :func:`_differences`: on the flat rows where contiguous (trivially iterated;
        # the last slot of a row then holds a difference across rows: scratch)
        if V.flat is not None and whole:
            Sf = X.reshape(-1)
            np.subtract(Sf[:-1], Sf[1:], out=V.flat[0])
        else:
            np.subtract(S[:, :-1], S[:, 1:], out=V.F[0:3, :-1])
        if V.flat is not None:
            np.subtract(*c.T_flat, out=V.flat[1])
        else:
            np.subtract(c.T[:, :-1], c.T[:, 1:], out=V.F[3:6, :-1])
        if not scratch:  # (a scratch's are never read)
            V.F[:6, -1] = 0.0  # the very last slot
        np.copyto(g, V.gaps)
    else:
        positions = X[0]  # (B, N+1), contiguous rows
        np.subtract(positions[:, :-1], positions[:, 1:], out=g)
    in_coll = np.less(g, c.safe_followers, out=o.in_collision)  # g < r_i
    np.minimum(state.min_gap, g, out=o.min_gap)
    if o.penalty is not None:
        pen = cfg.collision_penalty * (in_coll & ~state.in_collision)
        np.subtract(reward, pen, out=reward)
        np.add(state.penalty, pen, out=o.penalty)
    np.logical_or(state.collided, in_coll, out=o.collided)
    if V is not None:
        _fields(model, V, s, k_new, k1, u)
        if obs is not None:
            obs.transpose(2, 0, 1)[...] = V.followers  # as :func:`_followers`


class _FlatCoefficients(NamedTuple):
    """:class:`StepCoefficients` arranged for :func:`_propagate` on a block of B
    platoons: 0-d arrays (as (r, 1) columns) when every vehicle has the same lag, else
    tiled over the flat axis; with the block's scratch (per thread) and views of it."""

    dt: F64  # ()
    neg_dt: F64  # () -dt
    aa: F64  # () or (B (N+1),)
    a_rows: F64  # (2, 1) or (2, B (N+1)): pa, va
    u_rows: F64  # (3, 1) or (3, B (N+1)): pu, vu, au
    T: F64  # (3, B (N+1)) scratch: products, then the scaled accelerations
    T01: F64  # T[:2]
    T_rows: tuple[F64, F64]  # T[0], T[1]
    T3: F64  # T as (3, B, N+1)
    T_flat: tuple[F64, F64]  # T flat less its last, less its first (the differences)
    g: F64  # (B, N) scratch: the gaps
    safe_followers: F64  # (B, N) :func:`_tiled`


def _propagate(x: F64, u: F64, O: F64, c: _FlatCoefficients) -> None:
    """The zero-order-hold update of :func:`platoon_env.core.step.step` on the flat
    (B (N+1),) vehicle axis, traded for six numpy calls on whole rows written into ``O``;
    the same arithmetic in the same order::

        p' = ((p + dt v) + pa a) + pu u,   v' = (v + va a) + vu u,   a' = aa a + au u

    (the a and the u terms' products of the rows in one call each, in the scratch of
    ``c``, :func:`_coefficients`), written into ``O`` (3, B (N+1)): the
    position, velocity and acceleration rows behind the states :func:`step` returns (a
    transposed (B, N+1, 3) view of contiguous (3, B, N+1) rows, :func:`_components`):
    the next step, the differences and the prediction read them without strides.
    Values, shapes and indexing are those of any (B, N+1, 3) array; a copy is
    C-contiguous again.
    """
    S = _components(x)
    if S is None:
        M = x.shape[0] * x.shape[1]
        p, v, a = (x[:, :, j].reshape(M) for j in range(3))
    else:
        p, v, a = S[0], S[1], S[2]
    O0, O1, T = O[0], O[1], c.T
    np.multiply(c.dt, v, out=O0)
    np.add(p, O0, out=O0)  # p + dt v
    np.multiply(c.aa, a, out=O[2])  # aa a
    np.multiply(c.a_rows, a, out=c.T01)
    np.add(O0, c.T_rows[0], out=O0)  # + pa a
    np.add(v, c.T_rows[1], out=O1)  # v + va a
    np.add(O, np.multiply(c.u_rows, u.reshape(-1), out=T), out=O)  # + pu u, + vu u, + au u


def _coefficients(model: Model, B: int, cache: ThreadScratch) -> _FlatCoefficients:
    """The step coefficients of :func:`_propagate` for a block of B, with its scratch
    (cached in ``cache``, the model's :meth:`~platoon_env.core.model.Model.thread_cache`)."""
    c: _FlatCoefficients | None = cache.coefficients.get(B)
    if c is None:
        co, n1 = model.coeffs, model.n_followers + 1
        T = np.zeros((3, B * n1))
        scratch = (T, T[:2], (T[0], T[1]), T.reshape(3, B, n1),
                   (T.reshape(-1)[:-1], T.reshape(-1)[1:]),
                   np.zeros((B, n1 - 1)), _tiled(model, B).safe_followers)
        neg_dt = np.array(-model.config.dt)
        if all(bool(np.all(a == a[0])) for a in co[1:]):  # one lag: its floats
            c = _FlatCoefficients(np.array(co.dt), neg_dt, np.array(co.aa[0], dtype=float),
                                  np.array([[co.pa[0]], [co.va[0]]], dtype=float),
                                  np.array([[co.pu[0]], [co.vu[0]], [co.au[0]]], dtype=float),
                                  *scratch)
        else:
            def tile(*rows: F64) -> F64:
                return np.stack([np.tile(r, B) for r in rows])

            c = _FlatCoefficients(np.array(co.dt), neg_dt, np.tile(co.aa, B),
                                  tile(co.pa, co.va), tile(co.pu, co.vu, co.au), *scratch)
        cache.coefficients[B] = c
    return c


class _Tiles(NamedTuple):
    """A model's per-vehicle constants tiled over B platoons (:func:`_tiled`)."""

    spacing: F64  # (B (N+1),) d_i, 0 in the leader's slot [m]
    safe: F64  # (B (N+1),) r_i, 0 in the leader's slot [m]
    safe_followers: F64  # (B, N) r_i [m]
    static: F64  # (3, B (N+1)) omega, mu, tau, 0 in the leader's slot


def _tiled(model: Model, B: int) -> _Tiles:
    """Per-vehicle constants tiled over a flat (B (N+1),) axis, cached per batch size;
    the leader's slot (index N of each platoon) holds 0 (and ``safe_followers``, the
    (B, N) safe distances). An operand broadcast from (N,) would run numpy's inner loop
    over the N followers of one platoon."""
    out: _Tiles | None = model.cache.tiles.get(B)
    if out is None:
        def pad(v: F64) -> F64:
            return np.concatenate([v, [0.0]])

        out = model.cache.tiles[B] = _Tiles(
            spacing=np.tile(pad(model.spacing), B),
            safe=np.tile(pad(model.safe), B),
            safe_followers=np.tile(model.safe, (B, 1)),
            static=np.tile(np.vstack([model.obs_static, np.zeros((1, 3))]).T, (1, B)),
        )
    return out


def _state_differences(model: Model, x: F64, k: NDArray[np.int64], k0: int | None,
                       d: F64) -> F64 | float:
    """Fill rows 0-5 of d (R >= 6, B (N+1)) with the differences x_j - x_{j+1} of the
    states x (B, N+1, 3) at the steps k (rows 0-2, :func:`_differences`) and of their
    scaled accelerations (rows 3-5, :func:`_scaled_accelerations`, whose s it returns);
    ``k0``: :func:`_uniform_step` of k."""
    B, n1 = x.shape[0], x.shape[1]
    _differences(x, d[0:3])
    ca = np.empty((3, B * n1))
    s = _scaled_accelerations(model, x[:, :, 2], k, k0, ca.reshape(3, B, n1))
    d[3:6, -1] = 0.0  # as :func:`_differences`
    np.subtract(ca[:, :-1], ca[:, 1:], out=d[3:6, :-1])
    return s


def _fields(model: Model, V: _Views, s: F64 | float, k: NDArray[np.int64], k0: int | None,
            u_prev: F64) -> None:
    """Fill the observation fields F (12, B (N+1)) of states at the steps k (``k0``:
    :func:`_uniform_step` of k), whose inputs on the previous step were u_prev (B, N+1),
    from rows 0-5 as :func:`_state_differences` fills them (``s``: its s) and rows 9-11,
    the constants (:func:`fields_buffer`); ``V``: :func:`_views` of F."""
    B, n1 = u_prev.shape
    tiles = _tiled(model, B)
    r = V.r
    np.subtract(r[0], tiles.safe, out=r[6])  # safety margin p_{i-1} - p_i - r_i
    np.subtract(r[0], tiles.spacing, out=r[0])  # gap error
    _predict(V, s)
    if k0 is not None:
        r[7].fill(1.0 - k0 / model.n_steps)
    else:
        r[7].reshape(B, n1)[...] = (1.0 - k / model.n_steps)[:, None]
    np.copyto(r[8], u_prev.reshape(-1))


def observation(model: Model, state: SimState, F: F64,
                info: information.InfoState | None = None) -> NDArray[np.float32]:
    """The observations (B, N, D) float32 of :func:`observe` from the perfect-information
    fields ``F`` (12, B (N+1)) of ``state`` (:func:`step_observe`; modified in place when
    ``info`` is given)."""
    x = state.x
    if info is not None:
        F = information.observe_into(model, x, state.k, info, F)
    out: NDArray[np.float32] = _followers(F, x.shape[0], x.shape[1], np.float32)
    return out


def observe(
    model: Model, state: SimState, info: information.InfoState | None = None
) -> NDArray[np.float32]:
    """Per-follower observations (B, N, D) float32, C-contiguous; fields in
    :data:`OBS_FIELDS` (D = 12), or, with an information state ``info`` (imperfect
    information, see :mod:`platoon_env.core.information`), in ``obs_fields(model.config)``:
    the measured and received values instead of the true ones, plus the topology's
    fields.

    Computed field by field on flat (B (N+1),) float64 arrays, where slot j of a platoon
    is follower j+1 (x_j - x_{j+1}) and slot N is scratch, then cast and transposed in
    one pass: with (B, N+1, 3) states, per-field writes into the (B, N, 12) float32
    layout would be strided with inner loops of length N.
    """
    x = state.x
    F = fields_buffer(model, x.shape[0])
    k0 = _uniform_step(state.k)
    s = _state_differences(model, x, state.k, k0, F)
    _fields(model, _views(F, x.shape[0], x.shape[1]), s, state.k, k0, state.u_prev)
    return observation(model, state, F, info)


def global_state(model: Model, state: SimState) -> NDArray[np.float32]:
    """Global state (B, 1 + 4 (N+1)) float32 for centralised critics:
    [(T - t)/T, then per vehicle 0..N: p_i - p_0 [m], v_i [m/s], a_i [m/s^2],
    u_i on the previous step [m/s^2]]."""
    x = state.x
    B, n1 = x.shape[0], x.shape[1]
    out = np.empty((B, 1 + 4 * n1), dtype=np.float32)
    out[:, 0] = 1.0 - state.k / model.n_steps
    per = np.empty((B, n1, 4))
    per[..., 0] = x[..., 0] - x[:, :1, 0]
    per[..., 1:3] = x[..., 1:3]
    per[..., 3] = state.u_prev
    out[:, 1:] = per.reshape(B, -1)
    return out
