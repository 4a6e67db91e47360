"""Fixed feedback laws from the per-vehicle observation: the LQ plans that the RL agents
start from (residual policies), are compared against, and that define the optional V2V
observation. numpy only (no torch).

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
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from platoon_env.analysis.rollout import Obs
from platoon_env.core import sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.model import model_of
from platoon_env.core.terminal_ca import lq_value_matrix
from platoon_env.envs.spaces import agent_name

__all__ = ["LAWS", "LQLawPolicy", "LQTables", "law_inputs", "lq_hold_inputs", "lq_v2v_plan"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

#: The laws by name.
LAWS = ("lq_hold", "lq_v2v")

_TIME_TO_GO = sim.OBS_FIELDS.index("time_to_go")
_PRED = slice(sim.OBS_FIELDS.index("pred_gap_error"), sim.OBS_FIELDS.index("pred_gap_error") + 3)
_U_PREV = sim.OBS_FIELDS.index("predecessor_input")


class LQTables:
    """The per-follower tables of the module docstring for one config.

    Attributes:
        G: (N, K, 3) G_i[m] of follower i's own input.
        M: (N, K+1, 3, 3) omega_i (I + (omega_i/dt) W_i(k))^{-1} (M[:, K] = omega_i I).
        H: (N, K+1, 3) H_{i-1}(k): the predecessor holding a unit input from step k on.
        W_pred: (N, K+1, 3, 3) W_{i-1}(k) of the predecessor's lag.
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
        k = np.rint((1.0 - np.asarray(obs[..., _TIME_TO_GO], dtype=float)) * self.n_steps)
        return np.clip(k, 0, self.n_steps).astype(np.intp)

    def plan(self, yp: F64, k: NDArray[np.intp]) -> tuple[F64, F64]:
        """(u_i[k] (B, N), e_i (B, N, 3)) of the closed form for predictions yp
        (B, N, 3) = yhat + P at steps k (B,)."""
        v = np.arange(self.n_followers)
        kk = np.minimum(k, self.n_steps - 1)[:, None]
        My = np.einsum("bnij,bnj->bni", self.M[v, k[:, None]], yp)  # omega e
        u = np.einsum("bni,bni->bn", self.G[v, kk], My) / self.dt
        u = np.where((k >= self.n_steps)[:, None], 0.0, u)
        return u, My / self.omega[:, None]


def lq_hold_inputs(tables: LQTables, obs: NDArray[Any]) -> F64:
    """The ``lq_hold`` law: inputs (B, N) [m/s^2] for observations (B, N, D)."""
    o = np.asarray(obs, dtype=np.float64)
    k = tables.step_index(o[:, 0])
    v = np.arange(tables.n_followers)
    yp = o[..., _PRED] + o[..., _U_PREV, None] * tables.H[v, k[:, None]]
    return tables.plan(yp, k)[0]


def lq_v2v_plan(tables: LQTables, obs: NDArray[Any]) -> tuple[F64, F64, F64]:
    """The ``lq_v2v`` law for observations (B, N, D): inputs u (B, N) [m/s^2], the
    planned terminal errors e (B, N, 3) every vehicle sends, and the predecessor effect
    P (B, N, 3) each vehicle computed from its predecessor's message."""
    o = np.asarray(obs, dtype=np.float64)
    B, n = o.shape[0], tables.n_followers
    k = tables.step_index(o[:, 0])
    u = np.empty((B, n))
    e = np.empty((B, n, 3))
    P = np.empty((B, n, 3))
    P[:, 0] = tables.leader_effect[k]
    for i in range(n):
        if i > 0:
            P[:, i] = (tables.omega_pred[i] / tables.dt) * np.einsum(
                "bij,bj->bi", tables.W_pred[i, k], e[:, i - 1])
        yp = o[:, i, _PRED] + P[:, i]
        Mi = tables.M[i, k]  # (B, 3, 3)
        ome = np.einsum("bij,bj->bi", Mi, yp)
        e[:, i] = ome / tables.omega[i]
        kk = np.minimum(k, tables.n_steps - 1)
        u[:, i] = np.where(k >= tables.n_steps, 0.0,
                           np.einsum("bi,bi->b", tables.G[i, kk], ome) / tables.dt)
    return u, e, P


def law_inputs(law: str, tables: LQTables, obs: NDArray[Any]) -> F64:
    """Inputs (B, N) of the law named ``law`` (:data:`LAWS`) for obs (B, N, D)."""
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
