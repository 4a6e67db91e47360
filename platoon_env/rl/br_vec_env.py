"""A batched best-response VecEnv for fast training (SB3 ``VecEnv``), and the learner's
observation and action convention (:class:`BRSpec`).

:class:`~platoon_env.rl.br_training.BestResponseEnv` runs the baseline's ``act`` and a
ParallelEnv step per env step, in Python. For training, this VecEnv uses that J_i
depends only on vehicles 0..i and that vehicles 1..i-1 never observe vehicle i: the
inputs the baseline's vehicles *realise* are computed once per initial state (one
rollout of the baseline in the ParallelEnv, for a pool of seeded initial states), and
every training episode replays them for all vehicles but the learner, in one batched
core step for all sub-envs. For the learner's J_i this is exactly the game of
``BestResponseEnv`` (vehicles behind it replay instead of reacting to it, which does
not enter J_i); only the initial states are limited to the pool.

**The learner** (:class:`BRSpec`) sees, by ``observation``:

* ``"plain"``: its env floats (12; 16 under an information topology, whose 4 fields
  follow the 12 as in :func:`platoon_env.core.information.obs_fields`);
* ``"baseline"``: those plus u_base, the baseline's own input for it at this step (here:
  on the baseline's own path, the pool's input table; the Gymnasium env asks the
  baseline in the current state; the same for the open-loop plans ``paper_nash`` and
  ``nash_discrete``, not for a feedback baseline);
* ``"strategy"``: those plus P_i(k) = sum_{m>=k} G_{i-1}[m] u_{i-1}[m] (3 floats), the
  effect on y_i(T) of its predecessor's remaining inputs under the baseline. A best
  response is a reply to the others' *strategies*, which a deviator knows: for the
  open-loop plans of ``paper_nash`` / ``nash_discrete`` this is their input table.

Its action a in [-1, 1] becomes u = action_bound * a, or with ``residual_scale``
u = u_base + residual_scale * a (clipped to +-action_bound): the learner starts at the
baseline's own action and learns a bounded deviation.

Sub-env b is platoon b; reward and info as ``BestResponseEnv`` (with ``shaping="lq"``
or ``"none"``). Episodes draw pool entries in a seeded random order.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from platoon_env.core import sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.information import EXTRA_FIELDS, topology_fields
from platoon_env.core.model import model_of
from platoon_env.envs.batch import PlatoonBatch
from platoon_env.envs.spaces import observation_space
from platoon_env.rl.shaping import LQPotential

__all__ = ["BR_OBSERVATIONS", "BRSpec", "BestResponseVecEnv", "baseline_pool",
           "feature_box", "predecessor_effect"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

#: The learner's observation kinds and their sizes under the predecessor topology (a
#: topology adds its 4 fields, :attr:`BRSpec.obs_dim`).
BR_OBSERVATIONS = {"plain": sim.OBS_DIM, "baseline": sim.OBS_DIM + 1,
                   "strategy": sim.OBS_DIM + 4}


@dataclass(frozen=True)
class BRSpec:
    """The best-response learner's observation and action (module docstring).

    ``topology``: the information topology of the env observations it reads (the
    best-response envs set it to their config's, so the learner sees every field)."""

    action_bound: float
    observation: str = "strategy"
    residual_scale: float | None = 0.5
    topology: str = "predecessor"

    def __post_init__(self) -> None:
        if not float(self.action_bound) > 0:
            raise ValueError(f"action_bound must be > 0, got {self.action_bound!r}")
        if self.observation not in BR_OBSERVATIONS:
            raise ValueError(f"observation must be one of {sorted(BR_OBSERVATIONS)}, got "
                             f"{self.observation!r}")
        if self.residual_scale is not None and not float(self.residual_scale) > 0:
            raise ValueError(f"residual_scale must be None or > 0, got "
                             f"{self.residual_scale!r}")
        if self.topology not in EXTRA_FIELDS:
            raise ValueError(f"topology must be one of {list(EXTRA_FIELDS)}, got "
                             f"{self.topology!r}")

    @property
    def env_dim(self) -> int:
        """D, the width of the env observations it reads (12, or 16 with a topology)."""
        return len(topology_fields(self.topology))

    @property
    def obs_dim(self) -> int:
        return BR_OBSERVATIONS[self.observation] + self.env_dim - sim.OBS_DIM

    def features(self, obs: NDArray[Any], u_base: NDArray[Any], effect: NDArray[Any]) -> F32:
        """(M, obs_dim) float32 from the env obs (M, D), u_base (M,) [m/s^2] and the
        predecessor effect (M, 3)."""
        o = np.asarray(obs, dtype=np.float64).reshape(-1, self.env_dim)
        parts = [o]
        if self.observation != "plain":
            parts.append(np.asarray(u_base, dtype=np.float64).reshape(-1, 1))
        if self.observation == "strategy":
            parts.append(np.asarray(effect, dtype=np.float64).reshape(-1, 3))
        return np.concatenate(parts, axis=1).astype(np.float32)

    def inputs(self, actions: NDArray[Any], u_base: NDArray[Any]) -> F64:
        """The learner's inputs (M,) [m/s^2] for actor actions (M,) and u_base (M,)."""
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(-1), -1.0, 1.0)
        b = float(self.action_bound)
        if self.residual_scale is None:
            return b * a
        u = np.asarray(u_base, dtype=np.float64).reshape(-1) + float(self.residual_scale) * a
        return np.asarray(np.clip(u, -b, b), dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """The fields (``topology`` left out when ``"predecessor"``, as before
        topologies)."""
        d = dataclasses.asdict(self)
        if d["topology"] == "predecessor":
            del d["topology"]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> BRSpec:
        return cls(**dict(d))


def predecessor_effect(config: PlatoonConfig, vehicle: int, u: F64) -> F64:
    """P_i(k) = sum_{m>=k} G_{i-1}[m] u_{i-1}[m] for k = 0..K, (P, K+1, 3), from the
    realised inputs u (P, K, N+1) (leader first) of P episodes."""
    m = model_of(config)
    K = m.n_steps
    G = m.G[m.gidx[vehicle - 1]]  # (K, 3) of the predecessor's lag
    contrib = G[None] * np.asarray(u, dtype=float)[:, :, vehicle - 1, None]  # (P, K, 3)
    out = np.zeros((contrib.shape[0], K + 1, 3))
    out[:, :K] = np.cumsum(contrib[:, ::-1], axis=1)[:, ::-1]
    return out


def baseline_pool(
    config: PlatoonConfig, baseline: Any, seeds: Sequence[int]
) -> tuple[F64, F64]:
    """Initial states (P, N+1, 3) and the baseline's realised inputs (P, K, N+1) for
    every seed: an open-loop plan's input table, else a rollout in the ParallelEnv."""
    from platoon_env.analysis.rollout import policy_of, rollout
    from platoon_env.envs.parallel import PlatoonParallelEnv

    policy = policy_of(baseline, config, "baseline")
    open_loop = (hasattr(policy, "predicted_inputs") and getattr(policy, "resolve_every", 0)
                 is None and not getattr(policy, "feedback", True))
    x0s, us = [], []
    for s in seeds:
        if open_loop:
            # an open-loop plan sends exactly its input table: no rollout needed
            env = PlatoonParallelEnv(config)
            env.reset(seed=int(s))
            policy.reset(env)
            x0s.append(env.sim_state.x[0].copy())
            us.append(np.asarray(policy.predicted_inputs(), dtype=float))
            continue
        r = rollout(config, policy, int(s))
        if r.u.shape[0] != config.n_steps:
            raise RuntimeError(f"the baseline's episode with seed {s} ended early")
        x0s.append(r.x[0])
        us.append(r.u)
    return np.stack(x0s), np.stack(us)


class BestResponseVecEnv(VecEnv):
    """``num_envs`` platoons; in each, follower ``vehicle`` is the learner (module
    docstring). ``pool_seeds`` are the seeds of the initial states it trains on."""

    def __init__(
        self,
        config: PlatoonConfig,
        vehicle: int,
        baseline: Any,
        num_envs: int,
        pool_seeds: Iterable[int],
        spec: BRSpec | None = None,
        shaping: str = "lq",
    ) -> None:
        if shaping not in ("lq", "none"):
            raise ValueError(f"shaping must be 'lq' or 'none', got {shaping!r}")
        self.config = config.replace(reward_mode="terminal", action_scale="absolute")
        n = self.config.n_followers
        if isinstance(vehicle, bool) or int(vehicle) != vehicle or not 1 <= vehicle <= n:
            raise ValueError(f"vehicle must be an integer in 1..{n}, got {vehicle!r}")
        self.vehicle = int(vehicle)
        spec = spec if spec is not None else BRSpec(5.0, "plain", None)
        #: the learner's observation and action (``spec`` is the VecEnv's env spec)
        self.learner_spec = dataclasses.replace(
            spec, action_bound=float(min(spec.action_bound, config.u_max)),
            topology=config.topology)
        seeds = [int(s) for s in pool_seeds]
        self.pool_x0, self.pool_u = baseline_pool(self.config, baseline, seeds)
        self.pool_effect = predecessor_effect(self.config, self.vehicle, self.pool_u)
        self.batch = PlatoonBatch(self.config, num_envs)
        self.potential = LQPotential(self.config) if shaping == "lq" else None
        self._idx = np.full(num_envs, self.vehicle - 1)
        #: (num_envs,) the pool entry each sub-env plays
        self.entries = np.zeros(num_envs, dtype=np.intp)
        self._order_rng = np.random.default_rng(0)
        self._phi = np.zeros(num_envs)
        self._actions: F64 | None = None
        self.render_mode = None
        super().__init__(num_envs, feature_box(self.config, self.learner_spec), _unit_box())

    # ------------------------------------------------------------------ helpers
    def _draw(self, rows: NDArray[np.intp]) -> None:
        self.entries[rows] = self._order_rng.integers(len(self.pool_x0), size=rows.size)
        self.batch.reset(rows, self.pool_x0[self.entries[rows]])

    def _step_index(self) -> NDArray[np.intp]:
        assert self.batch.state is not None
        return np.asarray(np.minimum(self.batch.state.k, self.config.n_steps), dtype=np.intp)

    def u_base(self) -> F64:
        """(num_envs,) the baseline's input for the learner at the current step."""
        k = np.minimum(self._step_index(), self.config.n_steps - 1)
        return np.asarray(self.pool_u[self.entries, k, self.vehicle], dtype=np.float64)

    def _raw_obs(self) -> F32:
        return self.batch.observe()[:, self.vehicle - 1]

    def _features(self, raw: F32) -> F32:
        k = self._step_index()
        return self.learner_spec.features(raw, self.u_base(), self.pool_effect[self.entries, k])

    def _pot(self, raw: F32, rows: NDArray[np.intp] | None = None) -> F64:
        if self.potential is None:
            return np.zeros(len(raw))
        rows = np.arange(self.num_envs) if rows is None else rows
        effect = None
        if self.learner_spec.observation == "strategy":
            # the deviator knows the predecessor's strategy: Phi is its exact cost-to-go
            effect = self.pool_effect[self.entries[rows], self._step_index()[rows]]
        return self.potential(raw, self._idx[rows], effect)

    # ------------------------------------------------------------------ VecEnv API
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        self._order_rng = np.random.default_rng(seed)
        return [seed] * self.num_envs

    def reset(self) -> F32:
        self.batch.state = None
        self.entries[:] = self._order_rng.integers(len(self.pool_x0), size=self.num_envs)
        self.batch.reset(None, self.pool_x0[self.entries])
        raw = self._raw_obs()
        self._phi = self._pot(raw)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._features(raw)

    def step_async(self, actions: NDArray[Any]) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs)

    def step_wait(self) -> Any:
        assert self._actions is not None and self.batch.state is not None
        s = self.batch.state
        k = np.minimum(s.k, self.config.n_steps - 1)
        u = self.pool_u[self.entries, k, 1:].copy()  # (B, N) the baseline's inputs
        u[:, self.vehicle - 1] = self.learner_spec.inputs(self._actions, self.u_base())
        result = self.batch.step(u)
        i = self.vehicle - 1
        raw = self._raw_obs()
        feats = self._features(raw)
        ended = result.terminated | result.truncated
        phi = self._pot(raw)
        reward = result.reward[:, i] + np.where(ended, 0.0, phi) - self._phi
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if ended.any():
            rows = np.flatnonzero(ended)
            pi = sim.pi(result.state)[:, i]
            for b in rows.tolist():
                infos[b] = {
                    "terminal_observation": feats[b].copy(),
                    "TimeLimit.truncated": bool(result.truncated[b] and not result.terminated[b]),
                    "pi": float(pi[b]),
                }
            self._draw(rows)
            fresh_raw = self._raw_obs()
            fresh = self._features(fresh_raw)
            feats = feats.copy()
            feats[rows] = fresh[rows]
            phi[rows] = self._pot(fresh_raw[rows], rows)
        self._phi = phi
        return feats, reward, ended.copy(), infos

    def close(self) -> None:
        self.batch.state = None

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None,
                   **kwargs: Any) -> list[Any]:
        out = getattr(self, method_name)(*args, **kwargs)
        return [out] * len(list(self._get_indices(indices)))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))


def _unit_box() -> Any:
    from gymnasium import spaces

    return spaces.Box(np.full(1, -1.0, dtype=np.float32), np.full(1, 1.0, dtype=np.float32),
                      dtype=np.float32)


def feature_box(config: PlatoonConfig, spec: BRSpec) -> Any:
    """The learner's observation Box: the env's, extended by unbounded extras."""
    from gymnasium import spaces

    base = observation_space(config)
    if base.shape != (spec.env_dim,):
        raise ValueError(f"the learner reads {spec.env_dim} env fields (topology "
                         f"{spec.topology!r}); the config's observations have "
                         f"{base.shape[0]} (topology {config.topology!r})")
    extra = spec.obs_dim - spec.env_dim
    inf = np.full(extra, np.inf, dtype=np.float32)
    return spaces.Box(np.concatenate([base.low, -inf]), np.concatenate([base.high, inf]),
                      dtype=np.float32)
