"""B platoons on the core with per-platoon seeding and autoreset: the engine under every
batched adapter (no RL API).

:class:`PlatoonBatch` runs B platoons as one :class:`platoon_env.core.sim.SimState` of shape
(B, N+1, 3) and advances them with a single :func:`platoon_env.core.sim.step` call: no
second copy of the physics, no Python loop over vehicles or platoons in a step (the only
per-platoon Python work is drawing initial states, once an episode).

Seeding: ``seed(s, rows)`` gives platoon b the generator
``gymnasium.utils.seeding.np_random(s + b)``, the one a ``PlatoonParallelEnv`` reset
with seed s + b owns; later resets draw from it. So platoon b is exactly the
independent env seeded s + b, episode after episode.

Autoreset, written once (:meth:`PlatoonBatch.autoreset_step`) for both conventions:

* ``AutoresetMode.NEXT_STEP`` (Gymnasium's default,
  :class:`platoon_env.envs.vector.PlatoonVectorEnv`): the step after a platoon's
  episode ended ignores its inputs, resets it and returns its first observation with
  reward 0 and both flags False;
* ``AutoresetMode.SAME_STEP`` (SB3, :class:`platoon_env.rl.vec_env.PlatoonSB3VecEnv`):
  a platoon whose episode ends in this step is reset at once; the returned observation
  is the next episode's first, the final one is in :attr:`Transition.final_obs`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from numpy.typing import NDArray

from platoon_env.core import information, initial_states, sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.model import Model, model_of

__all__ = [
    "PlatoonBatch", "Seeds", "Transition", "check_count", "check_initial_states", "check_seed",
]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
Bools = NDArray[np.bool_]
Rows = NDArray[np.intp]
#: An int s (platoon b gets s + b), one seed (or None) per platoon, or None.
Seeds = int | Sequence[int | None] | None


def check_count(name: str, value: Any) -> int:
    """``value`` as an int >= 1, else ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def check_seed(seed: Any, name: str = "seed") -> int | None:
    """``seed`` as ``gymnasium.utils.seeding.np_random`` takes it: ``None`` or an int >= 0
    (numpy integers included, as a Python int; bool refused). ``TypeError`` naming
    ``name`` and the value for anything else, ``ValueError`` for a negative int, so that a
    bad seed is refused before anything changes instead of failing every later reset (or
    being truncated, for a float)."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(
            f"{name} must be None or an integer >= 0, got {seed!r} ({type(seed).__name__})"
        )
    if seed < 0:
        raise ValueError(f"{name} must be None or an integer >= 0, got {seed!r}")
    return int(seed)


def check_initial_states(
    config: PlatoonConfig, x0: Any, n_b: int, valid: set[bytes] | None = None
) -> F64:
    """Explicit initial states -> (n_b, N+1, 3) float64: one (N+1, 3) start for every
    platoon, or one per platoon, (n_b, N+1, 3).

    Each start is checked by ``PlatoonConfig``'s own check of ``initial_state`` (real
    entries, finite, strictly ordered front to back, every gap above the safe distance
    r_i), so an explicit start is refused exactly where a config would refuse it;
    ``ValueError`` otherwise, naming the platoon. ``valid``: a set of starts already
    checked (their float64 bytes), skipped and extended, so that resetting again and
    again from one pool of starts checks each start once.
    """
    n1 = config.n_vehicles
    try:
        arr = np.asarray(x0)
    except (TypeError, ValueError) as exc:  # ragged sequences
        raise ValueError(
            f"initial_state must be an array of shape ({n1}, 3) or (n_reset={n_b}, {n1}, 3), "
            f"got {x0!r:.80}"
        ) from exc
    if arr.shape == (n1, 3):
        one = _check_start(config, x0, None, valid)
        return np.broadcast_to(one, (n_b, n1, 3)).copy()
    if arr.shape != (n_b, n1, 3):
        raise ValueError(
            f"initial_state must have shape ({n1}, 3) or (n_reset={n_b}, {n1}, 3), "
            f"got {arr.shape}"
        )
    if arr.dtype.kind not in "iuf":  # the whole array's dtype: refused naming no platoon
        _check_start(config, arr[0], None, None)
    out = np.empty((n_b, n1, 3))
    for b in range(n_b):
        out[b] = _check_start(config, arr[b], b, valid)
    return out


def _check_start(config: PlatoonConfig, x0: Any, b: int | None, valid: set[bytes] | None) -> F64:
    arr = np.asarray(x0)
    if valid is not None and arr.dtype == np.float64:
        key = arr.tobytes()
        if key in valid:
            return arr
    try:
        out = config.replace(initial_state=x0).x0  # the config's own check
    except ValueError as exc:
        if b is None:
            raise
        raise ValueError(
            f"initial_state[{b}] must be finite, real, strictly ordered and outside the "
            f"safe distances, as PlatoonConfig.initial_state; platoon {b}'s is not: {exc}"
        ) from None
    if valid is not None:
        if len(valid) >= _MAX_VALID_STARTS:
            valid.clear()
        valid.add(out.tobytes())
    return out


#: How many checked starts a :class:`PlatoonBatch` remembers (a pool of starts for
#: training is smaller; beyond it the memory is simply cleared).
_MAX_VALID_STARTS = 4096


def _put_rows(state: Any, rows: Rows, fresh: Any) -> Any:
    """``state`` with the platoons ``rows`` replaced by ``fresh`` (leading axis len(rows)).
    Copy-on-write: the core may carry arrays over from one state to the next, so an
    array of an earlier state is never written to. Each copy keeps its array's memory
    layout (``order="K"``: a core state's ``x`` stays the view of contiguous component
    rows that the next step reads without strides)."""
    fields: list[Any] = []
    for old, new in zip(state, fresh, strict=True):
        arr = old.copy(order="K")
        arr[rows] = new
        fields.append(arr)
    return type(state)._make(fields)  # a SimState or an InfoState


#: ``Transition.reset_rows`` of a step that reset no platoon (read-only, shared).
_NO_ROWS: Rows = np.zeros(0, dtype=np.intp)
_NO_ROWS.setflags(write=False)


class Transition(NamedTuple):
    """What :meth:`PlatoonBatch.autoreset_step` returns (B platoons, N followers)."""

    obs: F32  # (B, N, 12) observations to return (a reset platoon's first one)
    reward: F64  # (B, N)
    terminated: Bools  # (B,)
    truncated: Bools  # (B,)
    reset_rows: Rows  # platoons reset during this call
    final_state: sim.SimState | None  # SAME_STEP: the state at the episode end (all B)
    final_obs: F32 | None  # SAME_STEP: (len(reset_rows), N, 12) last observations
    #: SAME_STEP: the information infos (:meth:`PlatoonBatch.info_columns`, rows
    #: ``reset_rows``) of the episodes' last step; {} with perfect information
    final_info: dict[str, Any] | None


class PlatoonBatch:
    """B platoons on the core, one random generator per platoon.

    Attributes:
        config, model: the scenario and its derived arrays (shared by every platoon).
        num_platoons: B.
        state: the current :class:`platoon_env.core.sim.SimState`, leading axis B (``None``
            until the first :meth:`reset`).
        rngs: one generator per platoon (``None`` until seeded or first reset).
    """

    def __init__(self, config: PlatoonConfig, num_platoons: int) -> None:
        self.config = config
        self.model: Model = model_of(config)
        self.num_platoons = check_count("num_platoons", num_platoons)
        self.state: sim.SimState | None = None
        self.rngs: list[np.random.Generator | None] = [None] * self.num_platoons
        self._valid_starts: set[bytes] = set()  # explicit starts already checked
        #: what the followers know (V2V buffers, sensor noise; platoon_env.core.information)
        #: when the config's information is imperfect, else None (perfect information)
        self.info: information.InfoState | None = None
        #: (state, its observation fields, its perfect-information observations or
        #: None) from the last full step, used (once) by :meth:`observe` while that
        #: state is current (sim.step_observe; the fields are None when the
        #: observations were made with the step)
        self._fields: tuple[sim.SimState, F64 | None, F32 | None] | None = None
        self._buffer: F64 | None = None  # the fields' buffer, reused step after step

    def seed(self, seeds: Seeds, idx: Rows) -> None:
        """Give the platoons ``idx`` new generators: seed int s -> platoon b gets
        ``np_random(s + b)``; a sequence gives platoon b ``seeds[b]`` (full length B);
        ``None`` keeps existing generators and creates fresh random ones where missing.
        Every seed is checked (:func:`check_seed`) before any generator changes."""
        if seeds is None:
            missing = [b for b in idx.tolist() if self.rngs[b] is None]
            for b, ss in zip(missing, np.random.SeedSequence().spawn(len(missing)),
                             strict=True):
                self.rngs[b] = np.random.Generator(np.random.PCG64(ss))
            return
        per = self.check_seeds(seeds)
        fresh = [b for b in idx.tolist() if per[b] is None and self.rngs[b] is None]
        spawned = iter(np.random.SeedSequence().spawn(len(fresh)))
        for b in idx.tolist():
            s = per[b]
            if s is not None:
                self.rngs[b] = seeding.np_random(s)[0]
            elif self.rngs[b] is None:
                self.rngs[b] = np.random.Generator(np.random.PCG64(next(spawned)))

    def check_seeds(self, seeds: Seeds) -> list[int | None]:
        """:meth:`seed`'s seeds -> one checked seed (or None) per platoon; ``TypeError`` /
        ``ValueError`` naming the seed (and platoon) otherwise. Changes nothing."""
        B = self.num_platoons
        if seeds is None:
            return [None] * B
        if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
            s = check_seed(seeds)
            assert s is not None
            return [s + b for b in range(B)]
        if isinstance(seeds, Sequence) and not isinstance(seeds, (str, bytes)):
            per = list(seeds)
            if len(per) != B:
                raise ValueError(
                    f"a list of seeds must have one entry per platoon ({B}), got {len(per)}"
                )
            return [check_seed(s, f"seed of platoon {b}") for b, s in enumerate(per)]
        raise TypeError(f"seed must be an int, a list of ints or None, got {seeds!r}")

    def check_initial_states(self, x0: Any, n_reset: int) -> F64:
        """:func:`check_initial_states` for ``n_reset`` platoons, remembering the starts
        it has checked (a start checked once is not checked again)."""
        return check_initial_states(self.config, x0, n_reset, self._valid_starts)

    def reset(self, idx: Rows | None = None, initial_state: Any = None) -> None:
        """Start a new episode in the platoons ``idx`` (all if None), drawing their
        initial states from their generators, or taking ``initial_state`` ((N+1, 3) for
        every platoon reset, or one (N+1, 3) per platoon reset), checked as a config's
        ``initial_state`` is (:func:`check_initial_states`) before anything changes."""
        B = self.num_platoons
        rows = np.arange(B) if idx is None else np.asarray(idx, dtype=np.intp)
        all_rows = rows.size == B and bool(np.all(rows == np.arange(B)))
        if initial_state is not None:
            x0 = self.check_initial_states(initial_state, rows.size)
        else:
            rngs = [self.rngs[b] for b in rows.tolist()]
            if any(r is None for r in rngs):
                self.seed(None, rows)
                rngs = [self.rngs[b] for b in rows.tolist()]
            x0 = initial_states.sample_initial_states_per_platoon(self.config, rngs)  # type: ignore[arg-type]
        new = sim.init(self.model, x0)
        new_info = None
        if self.config.imperfect_information:
            # after the initial states, from the same generators (as the ParallelEnv)
            new_info = information.init(
                self.model, x0, information.draw_per_platoon(
                    self.model, self._rngs(rows), step=False))
        if all_rows or self.state is None:
            if not all_rows:
                raise RuntimeError("reset a subset of platoons before resetting them all")
            self.state = new
            self.info = new_info
            return
        self.state = _put_rows(self.state, rows, new)
        if new_info is not None:
            self.info = _put_rows(self.info, rows, new_info)

    def _rngs(self, rows: Rows) -> list[np.random.Generator]:
        if any(self.rngs[b] is None for b in rows.tolist()):
            self.seed(None, rows)
        return [self.rngs[b] for b in rows.tolist()]  # type: ignore[misc]

    def _step_info(self, result: sim.StepResult, rows: Rows | None) -> None:
        """Advance the information state of the platoons stepped (``rows``, or all)."""
        if self.info is None:
            return
        s = result.state
        if rows is None:
            draws = information.draw_per_platoon(
                self.model, self._rngs(np.arange(self.num_platoons)))
            self.info = information.step(self.model, self.info, s.x, s.u_prev, s.k, draws)
            return
        draws = information.draw_per_platoon(self.model, self._rngs(rows))
        old = information.InfoState._make(f[rows] for f in self.info)
        new = information.step(self.model, old, s.x[rows], s.u_prev[rows], s.k[rows], draws)
        self.info = _put_rows(self.info, rows, new)

    def step(self, u: F64, rows: Rows | None = None) -> sim.StepResult:
        """One core step of every platoon (or of the platoons ``rows`` only; the others
        keep their state, reward 0, flags False) under inputs u (B, N) [m/s^2]."""
        assert self.state is not None
        if rows is None:
            # perfect information: the observations too, block by block with the step
            # (the float64 fields are then kept only for a shaped reward's potential)
            obs = (np.empty((self.num_platoons, self.config.n_followers, sim.OBS_DIM),
                            dtype=np.float32) if self.info is None else None)
            if obs is None or self.config.reward_mode == "shaped":
                if self._buffer is None:
                    self._buffer = sim.fields_buffer(self.model, self.num_platoons)
            result, fields = sim.step_observe(self.model, self.state, u, out=self._buffer,
                                              observations=obs)
            self.state = result.state
            self._fields = (result.state, fields, obs)
            self._step_info(result, None)
            return result
        res = sim.step(self.model, sim.SimState._make(f[rows] for f in self.state), u[rows])
        self.state = _put_rows(self.state, rows, res.state)
        self._step_info(sim.StepResult(self.state, res.reward, res.terminated,
                                       res.truncated, res.u), rows)
        B = self.num_platoons
        reward = np.zeros((B, self.config.n_followers))
        reward[rows] = res.reward
        terminated = np.zeros(B, dtype=bool)
        terminated[rows] = res.terminated
        truncated = np.zeros(B, dtype=bool)
        truncated[rows] = res.truncated
        u_all = self.state.u_prev.copy()
        return sim.StepResult(self.state, reward, terminated, truncated, u_all)

    def observe(self) -> F32:
        """(B, N, D) float32 per-follower observations (D = 12; with a topology 16:
        ``platoon_env.core.sim.obs_fields(config)``), what the followers measured and
        received (:mod:`platoon_env.core.information`)."""
        assert self.state is not None
        cached, self._fields = self._fields, None
        if cached is not None and cached[0] is self.state:  # fields of this very state
            if cached[2] is not None:  # made with the step (never returned before)
                return cached[2]
            assert cached[1] is not None
            return sim.observation(self.model, self.state, cached[1], self.info)
        return sim.observe(self.model, self.state, self.info)

    def info_columns(self) -> dict[str, Any]:
        """The information infos (:func:`platoon_env.core.information.info_columns`) of
        every platoon, or {} with perfect information."""
        if self.info is None or self.state is None:
            return {}
        return information.info_columns(self.model, self.info, self.state.k)

    @property
    def ended(self) -> Bools:
        """(B,) the platoons whose episode has ended and that await a reset (only ever
        True between steps under ``AutoresetMode.NEXT_STEP``)."""
        if self.state is None:
            raise RuntimeError("the batch has not been reset")
        return self.state.done

    def autoreset_step(self, u: F64, mode: AutoresetMode) -> Transition:
        """One env step of every platoon under inputs u (B, N) [m/s^2], with autoreset
        (module docstring). Under ``NEXT_STEP`` the rows of ``u`` of :attr:`ended`
        platoons are ignored."""
        if self.state is None:
            raise RuntimeError("step() called before reset()")
        B = self.num_platoons
        no_rows = _NO_ROWS
        if mode is AutoresetMode.NEXT_STEP:
            ended = self.state.done
            if not np.count_nonzero(ended):  # (a fraction of the time of .any())
                result = self.step(u)
                return Transition(self.observe(), result.reward, result.terminated,
                                  result.truncated, no_rows, None, None, None)
            rows = np.flatnonzero(ended)
            if rows.size == B:  # every platoon ended together (fixed horizon): no step
                reward = np.zeros((B, self.config.n_followers))
                terminated = np.zeros(B, dtype=bool)
                truncated = np.zeros(B, dtype=bool)
            else:  # step the others (a platoon that ended is never stepped again)
                result = self.step(u, np.flatnonzero(~ended))
                reward, terminated, truncated = (
                    result.reward, result.terminated, result.truncated
                )
            self.reset(rows)
            return Transition(self.observe(), reward, terminated, truncated, rows, None, None,
                              None)
        if mode is not AutoresetMode.SAME_STEP:
            raise ValueError(f"mode must be NEXT_STEP or SAME_STEP, got {mode!r}")
        result = self.step(u)
        obs = self.observe()
        ended = result.terminated | result.truncated
        if not ended.any():
            return Transition(obs, result.reward, result.terminated, result.truncated,
                              no_rows, None, None, None)
        rows = np.flatnonzero(ended)
        final_obs = obs[rows]
        final_info = {key: v[rows] for key, v in self.info_columns().items()}
        self.reset(rows)
        fresh = self.observe()
        if rows.size == B:
            obs = fresh
        else:
            obs[rows] = fresh[rows]
        return Transition(obs, result.reward, result.terminated, result.truncated, rows,
                          result.state, final_obs, final_info)
