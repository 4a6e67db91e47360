"""Fixed feedback laws from the per-vehicle observation: the LQ plans that the RL agents
start from (residual policies), are compared against, and that define the optional V2V
observation (no torch, no SB3).

Vehicle i's own problem, if it knew the effect P_i(k) of its predecessor's remaining
inputs on x_{i-1}(T), is a 3-D LQ problem with a closed form on the env grid
(:mod:`platoon_env.core.model`: G_i[m] = Ad_i^{K-1-m} Bd_i, W_i(k) = sum_{m>=k} G_i G_i^T)::

    y_i(T)   = yhat_i(k) + P_i(k) - sum_{m>=k} G_i[m] u_i[m]
    e_i(k)   = (I + (omega_i/dt) W_i(k))^{-1} (yhat_i(k) + P_i(k))    planned y_i(T)
    u_i[m]   = (omega_i/dt) G_i[m]^T e_i(k),  m >= k                   planned inputs

with yhat_i(k) the observed free-response prediction (``pred_*`` fields). The laws
differ only in the estimate of P_i:

* ``lq_hold`` (:func:`lq_hold_inputs`): the predecessor holds its last input,
  P_i = H_{i-1}(k) u_{i-1}(k-1) with H_j(k) = sum_{m>=k} G_j[m]: the policy that is greedy
  with respect to the RL shaping potential (:mod:`platoon_env.rl.shaping`), computable
  from the 12-float observation alone.
* ``lq_v2v`` (:func:`lq_v2v_plan`): the predecessor sends its own planned terminal error
  e_{i-1}(k) over V2V (three floats, computed front to back within the step; the
  leader's plan is its known input u_0), so P_i = (omega_{i-1}/dt) W_{i-1}(k) e_{i-1}(k)
  (for vehicle 1, P_1 = sum_{m>=k} G_0[m] u_0[m]). This is the recursion of the exact
  open-loop Nash equilibrium of the discretised game (:mod:`platoon_env.baselines.nash`), so every
  vehicle playing ``lq_v2v`` reproduces ``nash_discrete`` (up to the float32 rounding
  of the observation): the information in the message is all the observation lacks.

Both are exact for the absolute effort term without collision avoidance (the stated PI
of ``paper_random``); on other PIs they are still well-defined laws. They read the 12
base fields of :data:`platoon_env.core.sim.OBS_FIELDS` by position, so observations (B, N, D)
may carry more fields after them (an information topology's 4, D = 16), which the laws
ignore.

The same observation gives the shaping potential of :mod:`platoon_env.rl.shaping`,
Phi_i(k) = -y'_i(k)^T M_i(k) y'_i(k) with y'_i = yhat_i + H_{i-1}(k) u_{i-1}(k-1) the
prediction ``lq_hold`` plans from (:func:`lq_potential`).

The tables are computed once per config by numpy (:class:`LQTables`); the per-step
formulas (:func:`lq_plan`, :func:`lq_hold_inputs`, :func:`lq_v2v_plan`,
:func:`lq_potential`) are written against the namespace of their inputs
(:func:`platoon_env.core.game.namespace`), so that the JAX trainer runs the same text on
the tables as ``jax.numpy`` arrays (:func:`platoon_env.jax.params.law_tables`). Beyond the
Array-API standard they use ``einsum`` and integer-array indexing, which numpy and
``jax.numpy`` both have. On numpy they compute in float64 whatever the observations'
dtype; elsewhere in the dtype of their inputs (the trainer's float32).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from platoon_env.analysis.rollout import Obs
from platoon_env.core import sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.game import NUMPY_NAMESPACE, namespace
from platoon_env.core.model import model_of
from platoon_env.core.terminal_ca import lq_value_matrix
from platoon_env.envs.spaces import agent_name

__all__ = ["LAWS", "LQLawPolicy", "LQTables", "LawTables", "hold_effect", "law_inputs",
           "lq_corrected_inputs", "lq_hold_inputs", "lq_plan", "lq_potential", "lq_v2v_plan"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
Array = Any  # a numpy or jax.numpy array

#: The laws by name.
LAWS = ("lq_hold", "lq_v2v")

_TIME_TO_GO = sim.OBS_FIELDS.index("time_to_go")
_PRED = slice(sim.OBS_FIELDS.index("pred_gap_error"), sim.OBS_FIELDS.index("pred_gap_error") + 3)
_U_PREV = sim.OBS_FIELDS.index("predecessor_input")


class LawTables(Protocol):
    """What the per-step formulas read: an :class:`LQTables`, or any object with these
    attributes (the JAX backend passes them as ``jax.numpy`` arrays,
    :func:`platoon_env.jax.params.law_tables`). Shapes as in :class:`LQTables`."""

    @property
    def G(self) -> Array: ...  # (N, K, 3)
    @property
    def M(self) -> Array: ...  # (N, K+1, 3, 3)
    @property
    def H(self) -> Array: ...  # (N, K+1, 3)
    @property
    def W_pred(self) -> Array: ...  # (N, K+1, 3, 3)
    @property
    def omega(self) -> Array: ...  # (N,)
    @property
    def omega_pred(self) -> Array: ...  # (N,)
    @property
    def leader_effect(self) -> Array: ...  # (K+1, 3)
    @property
    def n_steps(self) -> int: ...  # K
    @property
    def dt(self) -> Any: ...  # [s] a float or a 0-d array


class LQTables:
    """The per-follower tables of the module docstring for one config (numpy, float64).

    Attributes:
        G: (N, K, 3) G_i[m] of follower i's own input.
        M: (N, K+1, 3, 3) omega_i (I + (omega_i/dt) W_i(k))^{-1} (M[:, K] = omega_i I).
        H: (N, K+1, 3) H_{i-1}(k): the predecessor holding a unit input from step k on.
        W_pred: (N, K+1, 3, 3) W_{i-1}(k) of the predecessor's lag.
        omega: (N,) omega_i.
        omega_pred: (N,) omega_{i-1} (0 for the leader, whose plan is known).
        leader_effect: (K+1, 3) sum_{m>=k} G_0[m] u_0[m], the leader's known input.
        n_steps: K.  dt: the step [s].
    """

    def __init__(self, config: PlatoonConfig) -> None:
        m = model_of(config)
        K, dt = m.n_steps, m.dt
        own, pred = m.gidx[1:], m.gidx[:-1]
        self.G: F64 = np.asarray(m.G[own])
        Gs = np.zeros((m.n_groups, K + 1, 3))
        Gs[:, :K] = np.cumsum(m.G[:, ::-1], axis=1)[:, ::-1]
        self.H: F64 = Gs[pred]
        self.M: F64 = lq_value_matrix(np.asarray(m.W_suffix[own]), m.omega[:, None], dt)
        self.W_pred: F64 = np.asarray(m.W_suffix[pred])
        self.omega: F64 = np.asarray(m.omega, dtype=float)
        self.omega_pred: F64 = np.concatenate([[0.0], self.omega[:-1]])
        self.leader_effect: F64 = np.asarray(m.L_suffix[m.gidx[0]])
        self.n_steps = K
        self.dt = dt
        self.n_followers = m.n_followers

    def step_index(self, obs: NDArray[Any]) -> NDArray[np.intp]:
        """The step k of each observation (from ``time_to_go``), (...,)."""
        return _step_index(NUMPY_NAMESPACE, self,
                           np.asarray(obs[..., _TIME_TO_GO], dtype=float))


def _step_index(xp: Any, tables: LawTables, time_to_go: Array) -> Array:
    """k = rint((1 - time_to_go) K) in [0, K], integers of the shape of ``time_to_go``."""
    K = tables.n_steps
    k = xp.clip(xp.round((1.0 - time_to_go) * K), 0, K)
    return xp.astype(k, np.intp if xp is NUMPY_NAMESPACE else xp.int32)


def _as_float64(xp: Any, a: Array) -> Array:
    """numpy inputs in float64 (the laws' precision there); other arrays as they are."""
    return np.asarray(a, dtype=np.float64) if xp is NUMPY_NAMESPACE else a


def _hold_prediction(tables: LawTables, obs: Array, vehicle: Array, k: Array) -> Array:
    """y' = yhat + H_{i-1}(k) u_{i-1}(k-1) (..., 3) of observations (..., D) of the
    followers ``vehicle`` at steps k (both broadcast to obs.shape[:-1])."""
    return obs[..., _PRED] + obs[..., _U_PREV, None] * tables.H[vehicle, k]


def lq_plan(tables: LawTables, vehicle: Array, k: Array, yp: Array) -> tuple[Array, Array]:
    """The closed form of the module docstring: (u_i[k] (...), omega_i e_i (..., 3)) of
    the followers ``vehicle`` (indices 0..N-1) at steps k for predictions yp (..., 3) =
    yhat + P (``vehicle`` and k broadcast to yp.shape[:-1]); u = 0 from k = K on."""
    xp = namespace(yp, tables.M)
    K = tables.n_steps
    ome = xp.einsum("...ij,...j->...i", tables.M[vehicle, k], yp)  # omega e
    u = xp.einsum("...i,...i->...", tables.G[vehicle, xp.minimum(k, K - 1)], ome) / tables.dt
    return xp.where(k >= K, 0.0, u), ome


def lq_hold_inputs(tables: LawTables, obs: Array) -> Array:
    """The ``lq_hold`` law: inputs (..., N) [m/s^2] for observations (..., N, D)."""
    xp = namespace(obs, tables.M)
    o = _as_float64(xp, obs)
    k = _step_index(xp, tables, o[..., _TIME_TO_GO])  # (..., N): each from its own obs
    v = xp.arange(o.shape[-2])
    return lq_plan(tables, v, k, _hold_prediction(tables, o, v, k))[0]


def hold_effect(tables: LawTables, obs: Array) -> Array:
    """``lq_hold``'s estimate of the predecessor effect, P_i = H_{i-1}(k) u_{i-1}(k-1)
    (..., N, 3), for observations (..., N, D), each vehicle from its own observation."""
    xp = namespace(obs, tables.M)
    o = _as_float64(xp, obs)
    k = _step_index(xp, tables, o[..., _TIME_TO_GO])
    return o[..., _U_PREV, None] * tables.H[xp.arange(o.shape[-2]), k]


def lq_corrected_inputs(tables: LawTables, obs: Array, correction: Array) -> Array:
    """The LQ plan from ``lq_hold``'s prediction plus a correction of the predecessor
    effect: u_i = the :func:`lq_plan` input for yhat_i + H_{i-1}(k) u_{i-1}(k-1) + c_i,
    inputs (..., N) [m/s^2] for observations (..., N, D) and corrections c (..., N, 3)
    [m, m/s, m/s^2] (c = 0: ``lq_hold``; c = P_v2v - H u_{i-1}: ``lq_v2v``). The action
    space of a prediction-space residual agent (:mod:`platoon_env.rl.agent_spec`)."""
    xp = namespace(obs, tables.M, correction)
    o = _as_float64(xp, obs)
    k = _step_index(xp, tables, o[..., _TIME_TO_GO])
    v = xp.arange(o.shape[-2])
    yp = _hold_prediction(tables, o, v, k) + _as_float64(xp, correction)
    return lq_plan(tables, v, k, yp)[0]


def lq_v2v_plan(tables: LawTables, obs: Array) -> tuple[Array, Array, Array]:
    """The ``lq_v2v`` law for observations (..., N, D): inputs u (..., N) [m/s^2], the
    planned terminal errors e (..., N, 3) every vehicle sends, and the predecessor effect
    P (..., N, 3) each vehicle computed from its predecessor's message."""
    xp = namespace(obs, tables.M)
    o = _as_float64(xp, obs)
    k = _step_index(xp, tables, o[..., 0, _TIME_TO_GO])  # (...,)
    u: list[Array] = []
    e: list[Array] = []
    P = [tables.leader_effect[k]]
    for i in range(o.shape[-2]):  # front to back: each plan needs the predecessor's
        if i > 0:
            P.append((tables.omega_pred[i] / tables.dt) * xp.einsum(
                "...ij,...j->...i", tables.W_pred[i, k], e[i - 1]))
        u_i, ome = lq_plan(tables, i, k, o[..., i, _PRED] + P[i])
        u.append(u_i)
        e.append(ome / tables.omega[i])
    return xp.stack(u, axis=-1), xp.stack(e, axis=-2), xp.stack(P, axis=-2)


def lq_potential(tables: LawTables, obs: Array, vehicle: Array,
                 effect: Array | None = None) -> Array:
    """The LQ shaping potential Phi (...) of :mod:`platoon_env.rl.shaping` for
    observations (..., D) (the env's 12 fields first) of the followers ``vehicle``
    (indices 0..N-1, broadcast to obs.shape[:-1]); 0 at the end of the episode.
    ``effect`` (..., 3): a known effect of the predecessor's remaining inputs on y_i(T)
    in place of the hold estimate H u_{i-1}."""
    xp = namespace(obs, tables.M, effect)
    o = _as_float64(xp, obs)
    k = _step_index(xp, tables, o[..., _TIME_TO_GO])
    if effect is None:
        y = _hold_prediction(tables, o, vehicle, k)
    else:
        y = o[..., _PRED] + _as_float64(xp, effect)
    phi = -xp.einsum("...i,...ij,...j->...", y, tables.M[vehicle, k], y)
    return xp.where(k >= tables.n_steps, 0.0, phi)


def law_inputs(law: str, tables: LawTables, obs: Array) -> Array:
    """Inputs (..., N) of the law named ``law`` (:data:`LAWS`) for obs (..., N, D)."""
    if law == "lq_hold":
        return lq_hold_inputs(tables, obs)
    if law == "lq_v2v":
        return lq_v2v_plan(tables, obs)[0]
    raise ValueError(f"unknown law {law!r}; known: {', '.join(LAWS)}")


class LQLawPolicy:
    """A law of this module as a joint policy (:class:`platoon_env.analysis.rollout.Policy`) and a
    batched one (:meth:`inputs_batch`, for :func:`platoon_env.analysis.rollout.rollout_batch`)."""

    def __init__(self, config: PlatoonConfig, law: str = "lq_hold") -> None:
        if law not in LAWS:
            raise ValueError(f"unknown law {law!r}; known: {', '.join(LAWS)}")
        self.config = config
        self.law = law
        self.name = law
        self.tables = LQTables(config)
        self._agents = [agent_name(i) for i in range(1, config.n_followers + 1)]
        self._scale = 1.0

    def reset(self, env: Any) -> None:
        """Learn the env's action convention (the law has no memory)."""
        cfg = env.config
        self._scale = cfg.u_max if cfg.action_scale == "normalized" else 1.0

    def inputs_batch(self, obs: NDArray[Any]) -> F64:
        """Physical inputs (B, N) [m/s^2] for observations (B, N, D)."""
        return law_inputs(self.law, self.tables, obs)

    def act(self, obs: Obs) -> dict[str, NDArray[np.float32]]:
        u = self.inputs_batch(np.stack([obs[a] for a in self._agents])[None])[0]
        return {a: np.array([u[i] / self._scale], dtype=np.float32)
                for i, a in enumerate(self._agents)}
