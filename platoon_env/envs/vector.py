"""The Gymnasium ``VectorEnv`` of B platoons: :class:`PlatoonVectorEnv`, an adapter on
:class:`platoon_env.envs.batch.PlatoonBatch` (one :func:`platoon_env.core.sim.step` call per env
step for all B platoons; no second copy of the physics).

One sub-env = one platoon seen by one centralised agent, exactly
:class:`platoon_env.envs.centralized.CentralizedPlatoonEnv`: joint action (N,), observation
(N * 12,), reward = sum of the followers' rewards. ``num_envs`` = B. Next-step autoreset
(``metadata["autoreset_mode"] = AutoresetMode.NEXT_STEP``, written once in
:meth:`platoon_env.envs.batch.PlatoonBatch.autoreset_step`): the step after a platoon's
episode ended ignores its action, resets it and returns its first observation with
reward 0 and both flags False. Reaching T is a termination (``terminated=True``,
``truncated=False``: T is part of the game), as in every env of the package. Infos are
dicts of (B, N) arrays, each with a (B,) boolean ``_key`` mask, as
``gym.make_vec(..., "sync")`` produces.
``gym.make_vec("platoon_env:Platoon-v0", num_envs=B)`` builds it.

Seeding: ``reset(seed=s)`` gives platoon b its own generator
``gymnasium.utils.seeding.np_random(s + b)``, the one a ``CentralizedPlatoonEnv`` (or
sub-env b of ``gym.make_vec(..., "sync")``) reset with seed s + b owns; later resets
draw from it. So platoon b of a batch is exactly the independent env seeded s + b,
episode after episode.

The SB3 ``VecEnv`` (one sub-env per follower) is
:class:`platoon_env.rl.vec_env.PlatoonSB3VecEnv` (importing this module needs neither
stable-baselines3 nor torch).

Examples:
    >>> import gymnasium as gym, platoon_env
    >>> envs = gym.make_vec("platoon_env:Platoon-v0", num_envs=8)
    >>> obs, infos = envs.reset(seed=0)
    >>> obs.shape, infos["pi"].shape
    ((8, 48), (8, 4))
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from platoon_env.core import sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.envs.batch import PlatoonBatch, Seeds
from platoon_env.envs.centralized import INFO_KEYS, joint_reward
from platoon_env.envs.render import declared_modes
from platoon_env.envs.spaces import (
    ActionMap,
    adapter_config,
    joint_action_space,
    joint_observation_space,
)

__all__ = ["PlatoonVectorEnv", "vector_env"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
Bools = NDArray[np.bool_]


#: Each info key with its mask's name ("_key"), in INFO_KEYS order, formed once.
_MASKED_KEYS = tuple((key, "_" + key) for key in INFO_KEYS)


def _cleared(flags: Bools, rows: NDArray[np.intp]) -> Bools:
    """A copy of ``flags`` (B, N) with the rows ``rows`` False (copy on write: the infos
    handed out hold the old array)."""
    out = flags.copy()
    out[rows] = False
    return out


class PlatoonVectorEnv(VectorEnv[F32, F32, NDArray[Any]]):
    """B platoons, each one sub-env equal to
    :class:`~platoon_env.envs.centralized.CentralizedPlatoonEnv`.

    ## Action Space
    ``Box(-b, b, (B, N), float32)`` (b = 1 with ``action_scale="normalized"``, the
    default, else u_max): row b holds u_1..u_N of platoon b. Out-of-range actions are
    clipped (``infos["clipped"]``); another shape, or an entry that is not a real number
    (bool, complex, str, ``None``), raises ``ValueError`` naming the agent and platoon, as
    does a non-finite entry of a platoon that is not about to be reset (whose actions are
    ignored). A refused step leaves the env as it was.

    ## Observation Space
    ``Box((B, N * 12), float32)``: row b concatenates platoon b's N per-follower
    observations (:data:`platoon_env.core.sim.OBS_FIELDS`) in vehicle order.

    ## Rewards
    (B,) float64: per platoon the sum over followers of their rewards, exactly
    CentralizedPlatoonEnv's (:func:`platoon_env.envs.centralized.joint_reward`; return =
    -sum_i J_i).

    ## Starting State / Episode End
    As the ParallelEnv, per platoon; see the module docstring for seeding and next-step
    autoreset. ``reset(options=...)`` takes ``reset_mask`` ((B,) bool: reset only those
    platoons, as SyncVectorEnv does) and ``initial_state`` ((N+1, 3), or one (N+1, 3)
    per platoon reset; each checked as ``PlatoonConfig.initial_state`` is; ``None`` is
    the same as leaving it out). A refused reset leaves the env as it was.

    ## Info
    Dict of (B, N) arrays ``pi``, ``effort``, ``terminal``, ``collision_cost``,
    ``min_gap`` (float64), ``collided``, ``clipped`` (bool), each with a (B,) mask
    ``_key``: all True after ``step``, the reset mask after ``reset``. With imperfect
    information (:mod:`platoon_env.core.information`) also ``sensor_noise`` (B, N, 3),
    ``v2v_received`` (B, N, C), ``v2v_age``, ``v2v_lost``, ``v2v_lost_total``
    (B, N, L), as the ParallelEnv's per-agent infos. Every array of the infos is
    read-only (writing to one raises ``ValueError``; ``.copy()`` gives a writable one)
    and keeps its values after later steps: the env hands out the state's own arrays,
    which it never writes to, instead of copying them each step.

    ## Arguments
    ``PlatoonVectorEnv(num_envs=1, config=None, scenario="paper_random",
    render_mode=None, **overrides)``: as CentralizedPlatoonEnv, plus the number of
    platoons. ``render_mode="rgb_array"`` renders one frame per platoon.
    """

    metadata: dict[str, Any] = {
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": declared_modes(["rgb_array"]),
        "render_fps": 20,
    }

    def __init__(
        self,
        num_envs: int = 1,
        config: PlatoonConfig | None = None,
        scenario: str = "paper_random",
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        config = adapter_config(config, scenario, overrides)
        if render_mode is not None and render_mode not in ["rgb_array"]:
            raise ValueError(
                "render_mode must be one of ['rgb_array'] or None, "
                f"got {render_mode!r}"
            )
        self.config = config
        self.render_mode = render_mode
        self.batch = PlatoonBatch(config, num_envs)
        self.num_envs = self.batch.num_platoons
        n = config.n_followers
        self.single_observation_space = joint_observation_space(config)
        self.single_action_space = joint_action_space(config)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.action_map = ActionMap.of(config)
        #: (B, N) the clipped actions of the last step; handed out (read-only) in the
        #: infos, so never written to: a reset replaces it
        self._clipped = np.zeros((self.num_envs, n), dtype=bool)
        self._action_shape = (self.num_envs, n)
        self._all_rows = np.ones(self.num_envs, dtype=bool)  # the masks of a step
        self._all_rows.flags.writeable = False

    # -------------------------------------------------------------- API
    def reset(
        self, *, seed: Seeds = None, options: Mapping[str, Any] | None = None
    ) -> tuple[F32, dict[str, Any]]:
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        initial_state = opts.pop("initial_state", None)
        if opts:
            warnings.warn(
                f"ignoring unknown reset options {sorted(opts)}; known: "
                "['initial_state', 'reset_mask']",
                stacklevel=2,
            )
        B = self.num_envs
        if mask is None:
            rows = np.arange(B)
            mask = np.ones(B, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (B,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be a ({B},) bool array with a True entry, "
                    f"got {mask!r}"
                )
            rows = np.flatnonzero(mask)
        if initial_state is not None:  # checked before anything changes
            initial_state = self.batch.check_initial_states(initial_state, rows.size)
        self.batch.check_seeds(seed)  # refused before anything changes
        int_seed = isinstance(seed, (int, np.integer)) and not isinstance(seed, bool)
        super().reset(seed=int(seed) if int_seed else None)  # type: ignore[arg-type]
        self.batch.seed(seed, rows)
        self.batch.reset(rows, initial_state)
        self._clipped = _cleared(self._clipped, rows)
        obs = self.batch.observe().reshape(B, -1)
        return obs, self._infos(mask)

    def step(
        self, actions: Any
    ) -> tuple[F32, F64, Bools, Bools, dict[str, Any]]:
        state = self.batch.state
        if state is None:
            raise RuntimeError("step() called before reset()")
        a = self.action_map.array(actions, self._action_shape)  # real entries only, exactly (B, N)
        u, clipped = self.action_map.inputs(a, state.done)  # done: the platoons to reset
        t = self.batch.autoreset_step(u, AutoresetMode.NEXT_STEP)
        self._clipped = _cleared(clipped, t.reset_rows) if t.reset_rows.size else clipped
        obs = t.obs.reshape(self.num_envs, -1)
        return obs, joint_reward(t.reward), t.terminated, t.truncated, self._infos(None)

    def _infos(self, mask: Bools | None) -> dict[str, Any]:
        """Dict of (B, N) arrays, each with its (B,) mask; every array read-only (a
        caller's edit raises instead of reaching the state). The columns are the
        state's own arrays, marked read-only here: the core never writes to an array
        once it is part of a state (a step makes new ones, a partial reset copies on
        write: batch._put_rows), so they keep the values of this step; no copy is made.
        The masks of a step are one cached all-True array; those of a reset one
        read-only copy of its mask."""
        s = self.batch.state
        assert s is not None
        values = [sim.pi(s), s.effort, s.terminal, s.collision_cost,  # in the order
                  s.min_gap, s.collided, self._clipped]  # of INFO_KEYS
        keys = _MASKED_KEYS
        # imperfect information: what was measured, received and lost (B, N, ...)
        extra = self.batch.info_columns()
        if extra:
            keys = keys + tuple((key, "_" + key) for key in extra)
            values += extra.values()
        if mask is None:
            rows = self._all_rows
        else:
            rows = mask.copy()
            rows.flags.writeable = False
        infos: dict[str, Any] = {}
        for (key, mask_key), value in zip(keys, values, strict=True):
            value.setflags(write=False)
            infos[key] = value
            infos[mask_key] = rows
        return infos

    def render(self) -> tuple[Any, ...] | None:
        if self.render_mode is None:
            return None
        s = self.batch.state
        if s is None:
            raise RuntimeError("render() called before reset()")
        from platoon_env.envs import render as _render

        t = s.k * self.config.dt
        return tuple(_render.frame(self.config, s.x[b], float(t[b])) for b in range(self.num_envs))

    @property
    def sim_state(self) -> sim.SimState:
        """The (B, ...) core state (read-only view for evaluators)."""
        if self.batch.state is None:
            raise RuntimeError("the env has not been reset")
        return self.batch.state


def vector_env(num_envs: int = 1, **kwargs: Any) -> PlatoonVectorEnv:
    """Gymnasium ``vector_entry_point``: ``PlatoonVectorEnv(num_envs, **kwargs)``."""
    return PlatoonVectorEnv(num_envs=num_envs, **kwargs)
