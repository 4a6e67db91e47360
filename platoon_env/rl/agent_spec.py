"""What an RL agent sees and how its action becomes an input: :class:`AgentSpec` (saved
in the bundle's JSON), :class:`AgentIO` (the spec bound to one scenario's tables);
:class:`platoon_env.rl.vec_env.VecAgent` applies it during training. numpy only (no
torch, no SB3): a numpy re-implementation of the actor needs only this module.

**Observation** (the actor's features, in this order):

* the env fields the agent reads: the vehicle's own 12 floats
  (:data:`platoon_env.core.sim.OBS_FIELDS`), then, for an agent trained under an information
  topology (``topology="predecessor_leader"`` or ``"two_predecessor"``), the topology's
  4 fields (:data:`platoon_env.core.information.EXTRA_FIELDS`): positions 0..15 are those
  of :func:`platoon_env.core.information.obs_fields` (the env's observation as it is);
* ``observation="v2v"``: then 3 floats, the effect P_i(k) on y_i(T) of the
  predecessor's remaining *planned* inputs, computed from the planned terminal error
  that the predecessor sends over V2V (:func:`platoon_env.rl.laws.lq_v2v_plan`: every
  vehicle runs the LQ planner as its predictor and broadcasts its plan, front to back
  within the step; vehicle 1 gets the leader's known input). A richer but realistic
  observation: three floats per vehicle and step on the V2V link the game already
  assumes for u_{i-1}.

So ``obs_dim`` = 12 (+ 4 with a topology) (+ 3 for ``"v2v"``). The laws and the
``"v2v"`` plan read the 12 base fields only (they are written on them); the topology's
fields reach the actor network only. An agent of the predecessor topology (the default)
run on a config with a topology reads the 12 base fields and ignores the 4 appended
ones (it never had them); an agent trained with a topology needs a config with the same
topology (``ValueError`` otherwise).

**Action** a in [-1, 1] (the actor's, one float):

* plain (``residual=None``): u = action_bound * a;
* residual (``residual="lq_hold"`` or ``"lq_v2v"``): u = law(obs) + residual_scale * a,
  clipped to +-action_bound: a fixed law of :mod:`platoon_env.rl.laws` plus a learned,
  bounded correction (the actor's mean starts near 0, so training starts at the law).
* prediction-space residual (``residual="lq_hold"``, ``residual_space="prediction"``):
  the actor's action is three floats a in [-1, 1]^3, a correction of ``lq_hold``'s
  estimate H_{i-1} u_{i-1} of the predecessor's effect on y_i(T) by
  prediction_scale * a, which the LQ plan turns into the input
  (:func:`platoon_env.rl.laws.lq_corrected_inputs`), clipped to +-action_bound. The
  actor also reads that estimate (3 floats after the others), so ``obs_dim`` grows by 3.
  The JAX APG trainer (:mod:`platoon_env.jax.apg`) trains such agents; SB3's recipe does
  not.

Examples:
    >>> from platoon_env import make_config
    >>> io = AgentIO(AgentSpec(action_bound=3.0, residual="lq_hold"), make_config("paper_random"))
    >>> # io.features(obs) (B, N, 12) -> (B, N, 12); io.inputs(obs, a) -> u (B, N)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import information, sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.envs.spaces import observation_space
from platoon_env.rl.laws import (
    LAWS,
    LQTables,
    hold_effect,
    law_inputs,
    lq_corrected_inputs,
    lq_v2v_plan,
)

__all__ = ["OBSERVATIONS", "RESIDUAL_SPACES", "AgentIO", "AgentSpec", "feature_space"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

#: Observation kinds and their sizes under the predecessor topology (a topology adds
#: its 4 fields, :attr:`AgentSpec.obs_dim`).
OBSERVATIONS = {"plain": sim.OBS_DIM, "v2v": sim.OBS_DIM + 3}

#: Where a residual agent's action acts (:attr:`AgentSpec.residual_space`).
RESIDUAL_SPACES = ("input", "prediction")

#: Size of the ``"v2v"`` plan's extra features (P_i, 3 floats).
V2V_DIM = OBSERVATIONS["v2v"] - OBSERVATIONS["plain"]

#: Observation widths of the topologies that append fields (16).
_TOPOLOGY_DIMS = {sim.OBS_DIM + len(f) for f in information.EXTRA_FIELDS.values() if f}


@dataclass(frozen=True)
class AgentSpec:
    """The agent's observation and action convention (module docstring).

    Attributes:
        action_bound: the actuator bound [m/s^2]; a plain agent sends u = bound * a.
        observation: ``"plain"`` or ``"v2v"`` (:data:`OBSERVATIONS`).
        residual: ``None`` (plain PPO) or a law of :data:`platoon_env.rl.laws.LAWS`.
        residual_scale: the correction's range [m/s^2] (residual agents only).
        topology: the information topology whose fields the actor reads
            (:data:`platoon_env.core.information.EXTRA_FIELDS`; the training scenario's).
            Left out of :meth:`to_dict` when ``"predecessor"``, so a default agent's
            JSON is what it was before topologies.
        residual_space: ``"input"`` (u = law + residual_scale a) or ``"prediction"``
            (module docstring; ``residual="lq_hold"`` only). Left out of :meth:`to_dict`
            with ``prediction_scale`` when ``"input"``.
        prediction_scale: the prediction-space correction's range per component
            [m, m/s, m/s^2].
    """

    action_bound: float
    observation: str = "plain"
    residual: str | None = None
    residual_scale: float = 0.5
    topology: str = "predecessor"
    residual_space: str = "input"
    prediction_scale: tuple[float, float, float] = (100.0, 10.0, 1.0)

    def __post_init__(self) -> None:
        if not float(self.action_bound) > 0:
            raise ValueError(f"action_bound must be > 0, got {self.action_bound!r}")
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {sorted(OBSERVATIONS)}, got "
                             f"{self.observation!r}")
        if self.residual is not None and self.residual not in LAWS:
            raise ValueError(f"residual must be None or one of {list(LAWS)}, got "
                             f"{self.residual!r}")
        if not float(self.residual_scale) > 0:
            raise ValueError(f"residual_scale must be > 0, got {self.residual_scale!r}")
        if self.topology not in information.EXTRA_FIELDS:
            raise ValueError(f"topology must be one of {list(information.EXTRA_FIELDS)}, "
                             f"got {self.topology!r}")
        if self.residual_space not in RESIDUAL_SPACES:
            raise ValueError(f"residual_space must be one of {list(RESIDUAL_SPACES)}, got "
                             f"{self.residual_space!r}")
        if self.residual_space == "prediction" and self.residual != "lq_hold":
            raise ValueError("residual_space 'prediction' corrects lq_hold's prediction: it "
                             f"needs residual='lq_hold', got {self.residual!r}")
        scale = tuple(float(c) for c in self.prediction_scale)
        if len(scale) != 3 or not all(np.isfinite(c) and c > 0 for c in scale):
            raise ValueError(f"prediction_scale must be 3 finite values > 0, got "
                             f"{self.prediction_scale!r}")
        object.__setattr__(self, "prediction_scale", scale)

    @property
    def env_fields(self) -> tuple[str, ...]:
        """The env observation fields the actor reads, in order (the first
        ``len(env_fields)`` of the env's :func:`platoon_env.core.information.obs_fields`)."""
        return information.topology_fields(self.topology)

    @property
    def obs_dim(self) -> int:
        """The actor's input size: ``len(env_fields)`` (+ 3 for ``"v2v"``, + 3 for a
        prediction-space residual)."""
        return (len(self.env_fields) + (V2V_DIM if self.observation == "v2v" else 0)
                + (3 if self.residual_space == "prediction" else 0))

    @property
    def action_dim(self) -> int:
        """The actor's output size: 3 for a prediction-space residual, else 1."""
        return 3 if self.residual_space == "prediction" else 1

    @property
    def needs_platoon(self) -> bool:
        """The features or the law need the whole platoon's observations (B, N, D)."""
        return self.observation != "plain" or self.residual is not None

    def check_config(self, config: PlatoonConfig) -> None:
        """``ValueError`` unless ``config``'s observations hold :attr:`env_fields`: an
        agent trained with a topology runs only on a config of that topology."""
        if self.topology != "predecessor" and config.topology != self.topology:
            raise ValueError(
                f"the agent reads the fields of topology {self.topology!r} "
                f"({', '.join(information.EXTRA_FIELDS[self.topology])}); the config's "
                f"topology is {config.topology!r}")

    def read(self, obs: NDArray[Any]) -> NDArray[Any]:
        """The fields of env observations (..., D) that the actor reads, (...,
        len(env_fields)): all of them, or the first 12 for a predecessor-topology agent
        on a config with a topology (D = 16). ``ValueError`` for any other D."""
        o = np.asarray(obs)
        d, mine = o.shape[-1] if o.ndim else 0, len(self.env_fields)
        if d == mine:
            return o
        if self.topology == "predecessor" and d in _TOPOLOGY_DIMS:
            return o[..., :mine]
        raise ValueError(f"observations must have {mine} fields (topology "
                         f"{self.topology!r}), got shape {o.shape}")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if d["topology"] == "predecessor":
            del d["topology"]
        if d["residual_space"] == "input":
            del d["residual_space"], d["prediction_scale"]
        else:
            d["prediction_scale"] = list(d["prediction_scale"])
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> AgentSpec:
        return cls(**dict(d))


def feature_space(config: PlatoonConfig, spec: AgentSpec) -> Any:
    """The agent's observation Box: the env's Box (``observation_space(config)``) on
    the fields the agent reads, extended by 3 unbounded floats for ``"v2v"``."""
    spec.check_config(config)
    base = observation_space(config)
    n = len(spec.env_fields)
    if spec.observation == "plain" and n == base.shape[0]:
        return base
    from gymnasium import spaces

    inf = np.full(spec.obs_dim - n, np.inf, dtype=np.float32)
    return spaces.Box(np.concatenate([base.low[:n], -inf]),
                      np.concatenate([base.high[:n], inf]), dtype=np.float32)


class AgentIO:
    """An :class:`AgentSpec` bound to one scenario (its :class:`LQTables`).

    Observations passed in are the env's, (B, N, D) with D =
    ``platoon_env.core.information.obs_dim(config)``; ``ValueError`` for another shape, and
    at construction for a config whose topology the agent cannot read
    (:meth:`AgentSpec.check_config`)."""

    def __init__(self, spec: AgentSpec, config: PlatoonConfig) -> None:
        spec.check_config(config)
        self.spec = spec
        self.config = config
        self.n_followers = config.n_followers
        #: D, the width of the env's observations
        self.env_dim = information.obs_dim(config)
        self.tables = LQTables(config) if spec.needs_platoon else None

    def _check(self, obs: NDArray[Any]) -> NDArray[Any]:
        o = np.asarray(obs)
        if o.ndim != 3 or o.shape[1:] != (self.n_followers, self.env_dim):
            raise ValueError(
                f"obs must have shape (B, {self.n_followers}, {self.env_dim}), got {o.shape}")
        return o

    def features(self, obs: NDArray[Any]) -> F32:
        """The actor's observations (B, N, obs_dim) float32 for env obs (B, N, D): the
        fields the agent reads (:meth:`AgentSpec.read`), then the ``"v2v"`` plan's P_i
        from the 12 base fields."""
        o = self.spec.read(self._check(obs))
        prediction = self.spec.residual_space == "prediction"
        if self.spec.observation == "plain" and not prediction:
            return np.asarray(o, dtype=np.float32)
        assert self.tables is not None
        o64 = np.asarray(o, dtype=np.float64)
        parts = [o64]
        if self.spec.observation == "v2v":
            parts.append(lq_v2v_plan(self.tables, o64[..., :sim.OBS_DIM])[2])
        if prediction:
            parts.append(hold_effect(self.tables, o64[..., :sim.OBS_DIM]))
        return np.concatenate(parts, axis=-1).astype(np.float32)

    def base(self, obs: NDArray[Any]) -> F64:
        """The residual law's inputs (B, N) [m/s^2] from the 12 base fields of env obs
        (B, N, D) (0 for a plain agent)."""
        if self.spec.residual is None:
            return np.zeros(np.shape(obs)[:-1])
        assert self.tables is not None
        o = np.asarray(self._check(obs), dtype=np.float64)
        return law_inputs(self.spec.residual, self.tables, o[..., :sim.OBS_DIM])

    def inputs(self, obs: NDArray[Any], actions: NDArray[Any]) -> F64:
        """Physical inputs (B, N) [m/s^2] for env obs (B, N, D) and actor actions (B, N)
        ((B, N, 3) for a prediction-space residual; clipped to [-1, 1])."""
        a = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        sp = self.spec
        if sp.residual_space == "prediction":
            assert self.tables is not None
            o = np.asarray(self._check(obs), dtype=np.float64)[..., :sim.OBS_DIM]
            c = np.asarray(sp.prediction_scale) * a.reshape((*o.shape[:-1], 3))
            u = lq_corrected_inputs(self.tables, o, c)
            return np.asarray(np.clip(u, -sp.action_bound, sp.action_bound), dtype=np.float64)
        if sp.residual is None:
            return sp.action_bound * a
        u = self.base(obs) + sp.residual_scale * a.reshape(np.shape(obs)[:-1])
        return np.asarray(np.clip(u, -sp.action_bound, sp.action_bound), dtype=np.float64)
