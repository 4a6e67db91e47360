"""Agent ids, spaces and the action map: the one helper every adapter shares.

The PettingZoo ParallelEnv (:mod:`platoon_env.envs.parallel`), the Gymnasium views
(:mod:`platoon_env.envs.centralized`, :mod:`platoon_env.envs.vector`) and the SB3 VecEnvs
(:mod:`platoon_env.rl.vec_env`, :mod:`platoon_env.rl.br_vec_env`) build their spaces here and
turn actions into physical inputs with :class:`ActionMap`, so that every API validates,
clips and scales an action the same way:

    u = scale * clip(a, -bound, bound)   [m/s^2]

with ``bound = 1, scale = u_max`` for ``action_scale="normalized"`` and
``bound = u_max, scale = 1`` for ``"absolute"``. Finite out-of-range actions are clipped
(and flagged); everything else raises ``ValueError`` naming the agent: non-finite
actions, non-real ones (bool, complex, str, ``None``, objects) and misshapen ones (an
agent's action is a real number or a ``(1,)`` array, ``(1, 1)`` is refused). Nothing
else is coerced.

Every Box is float32 with float32 bound arrays, as the observations are, and every call
returns a new object (an env caches one per agent, so that seeding one agent's space
leaves the others' alone). Every follower's observation space has the same bounds, and so
has every follower's action space, so that one policy can serve them all (parameter
sharing: RLlib's policy mapping, SuperSuit's vector envs, Tianshou's ``PettingZooEnv``).
An env holds its per-agent spaces in an :class:`AgentSpaces` mapping, which builds an
agent's Box on first use: building 2N Boxes up front dominated the construction of a
large platoon.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from platoon_env.core import sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import make_config

__all__ = [
    "ActionMap",
    "AgentSpaces",
    "action_space",
    "adapter_config",
    "agent_action_spaces",
    "agent_name",
    "agent_observation_spaces",
    "input_bounds",
    "joint_action_space",
    "joint_observation_space",
    "observation_space",
    "observation_spaces",
    "state_space",
]

F64 = NDArray[np.float64]
Bools = NDArray[np.bool_]


def agent_name(i: int) -> str:
    """Agent id of follower i (1..N), named after its index in the paper."""
    return f"vehicle_{i}"


def adapter_config(
    config: PlatoonConfig | None, scenario: str, overrides: dict[str, Any]
) -> PlatoonConfig:
    """The config of a centralised or batched adapter: ``config`` (or the preset
    ``scenario``) with ``overrides``, actions normalised to [-1, 1] unless overridden."""
    overrides.setdefault("action_scale", "normalized")
    if config is None:
        return make_config(scenario, **overrides)
    if not isinstance(config, PlatoonConfig):
        raise TypeError(f"config must be a PlatoonConfig, got {type(config).__name__}")
    return config.replace(**overrides)


def _box(low: Any, high: Any) -> spaces.Box:
    return spaces.Box(
        np.asarray(low, dtype=np.float32), np.asarray(high, dtype=np.float32),
        dtype=np.float32,
    )


def input_bounds(config: PlatoonConfig) -> F64:
    """(N+1,) bound of |u_j| [m/s^2] per vehicle, leader first: max |u_0| over the
    leader's input sequence (0 for the constant-velocity leader), then u_max for every
    follower (every adapter clips the followers' inputs to u_max)."""
    leader = 0.0 if config.leader_accel is None else float(np.max(np.abs(config.leader_accel)))
    return np.array([leader] + [config.u_max] * config.n_followers)


def observation_space(config: PlatoonConfig, vehicle: int | None = None) -> spaces.Box:
    """Box of a follower's observation, fields in
    :data:`platoon_env.core.sim.OBS_FIELDS`: the same bounds for every follower
    ``vehicle`` (1..N, or ``None``), so that one policy can be shared by all of them
    (a new object on every call).

    The bounds cover every follower's observation and are never degenerate (low < high
    on every field, as Gymnasium's checker asks):

    - ``time_to_go`` in [0, 1];
    - ``predecessor_input`` within the largest input bound of any vehicle
      (``max(input_bounds(config))``: u_max, or the leader's largest |u_0| if that is
      larger), the bound of every follower's predecessor;
    - ``omega``, ``mu``, ``tau`` in [0, inf): the config only requires them to be
      positive, and a field that is constant for one vehicle must not pin the space of
      another;
    - the errors, their free-response predictions and the safety margin unbounded.

    The layout follows the config's information topology
    (``platoon_env.core.sim.obs_fields(config)``): its appended fields are unbounded but
    for the remote vehicle's input, within the same input bound as ``predecessor_input``.
    """
    n = config.n_followers
    if vehicle is None or (isinstance(vehicle, (int, np.integer)) and not isinstance(
            vehicle, bool) and 1 <= vehicle <= n):
        low, high = _observation_bounds(config)
        return _box(low, high)
    raise ValueError(f"vehicle must be in 1..{n} or None, got {vehicle!r}")


def observation_spaces(config: PlatoonConfig) -> list[spaces.Box]:
    """``[observation_space(config, i) for i in 1..N]``: equal Boxes, a new object per
    follower, with the bounds computed once."""
    low, high = _observation_bounds(config)
    return [_box(low, high) for _ in range(config.n_followers)]


@functools.lru_cache(maxsize=32)
def _observation_bounds(config: PlatoonConfig) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(low, high), (D,) float32 read-only: the bounds of every follower's observation
    (:func:`observation_space`), built once per config."""
    bound = np.float32(np.max(input_bounds(config)))  # > 0: u_max > 0 is validated
    dim = sim.obs_dim(config)
    low = np.full(dim, -np.inf, dtype=np.float32)
    high = np.full(dim, np.inf, dtype=np.float32)
    low[7], high[7] = 0.0, 1.0  # time to go
    low[8], high[8] = -bound, bound  # u_{i-1}
    low[9:12] = 0.0  # omega, mu, tau > 0
    if dim > sim.OBS_DIM:  # a topology's fields: the input of vehicle j = source(i)
        low[15], high[15] = -bound, bound
    low.setflags(write=False)
    high.setflags(write=False)
    return low, high


class AgentSpaces(Mapping[str, spaces.Box]):
    """A read-only mapping agent id -> its Box, each built on first access and then
    cached: the same object on every lookup (PettingZoo's ``parallel_api_test`` checks
    identity), one object per agent (seeding one leaves the others alone), and no Box
    built for an agent nobody asks about.

    Arguments:
        agents: the agent ids, in order.
        build: agent index (0-based) -> a new Box for that agent.
    """

    def __init__(self, agents: Sequence[str], build: Callable[[int], spaces.Box]) -> None:
        self._index = {a: i for i, a in enumerate(agents)}
        self._build = build
        self._built: dict[str, spaces.Box] = {}

    def __getitem__(self, agent: str) -> spaces.Box:
        box = self._built.get(agent)
        if box is None:
            box = self._built[agent] = self._build(self._index[agent])
        return box

    def __iter__(self) -> Iterator[str]:
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)

    def __contains__(self, agent: object) -> bool:
        return agent in self._index

    def __repr__(self) -> str:
        return f"AgentSpaces({len(self)} agents, {len(self._built)} built)"


def agent_observation_spaces(config: PlatoonConfig, agents: Sequence[str]) -> AgentSpaces:
    """Every agent of ``agents`` -> its own ``observation_space(config)`` (equal bounds,
    distinct objects), built on first access (:class:`AgentSpaces`)."""
    low, high = _observation_bounds(config)  # the bounds, computed once here
    return AgentSpaces(agents, functools.partial(_shared_box, low, high))


def _shared_box(low: NDArray[np.float32], high: NDArray[np.float32], k: int) -> spaces.Box:
    # a module-level function under functools.partial (not a lambda), so an env pickles
    return _box(low, high)


def _agent_action_box(config: PlatoonConfig, k: int) -> spaces.Box:
    return action_space(config)


def agent_action_spaces(config: PlatoonConfig, agents: Sequence[str]) -> AgentSpaces:
    """Every agent of ``agents`` -> its own ``action_space(config)``, built on first
    access (:class:`AgentSpaces`)."""
    return AgentSpaces(agents, functools.partial(_agent_action_box, config))


def action_space(config: PlatoonConfig) -> spaces.Box:
    """Box of one follower's action, ``(1,)``: [-1, 1] normalised, else [-u_max, u_max]
    (a new object on every call)."""
    bound = 1.0 if config.action_scale == "normalized" else config.u_max
    return _box(np.full(1, -bound), np.full(1, bound))


def state_space(config: PlatoonConfig) -> spaces.Box:
    """Box of the global state (:func:`platoon_env.core.sim.global_state`), ``1 + 4 (N+1)``:
    time to go in [0, 1], p_0 - p_0 = 0, every previous input within its vehicle's
    bound (:func:`input_bounds`); positions, velocities and accelerations unbounded."""
    n1 = config.n_vehicles
    low = np.full((n1, 4), -np.inf, dtype=np.float32)
    high = np.full((n1, 4), np.inf, dtype=np.float32)
    low[0, 0] = high[0, 0] = 0.0
    high[:, 3] = input_bounds(config).astype(np.float32)
    low[:, 3] = -high[:, 3]
    return _box(np.concatenate([[0.0], low.ravel()]), np.concatenate([[1.0], high.ravel()]))


def joint_observation_space(config: PlatoonConfig) -> spaces.Box:
    """Box ``(N * D,)`` of the N followers' observations concatenated in vehicle order
    (the centralised views): every follower's slice is ``observation_space(config)``."""
    low, high = _observation_bounds(config)
    n = config.n_followers
    return _box(np.tile(low, n), np.tile(high, n))


def joint_action_space(config: PlatoonConfig) -> spaces.Box:
    """Box ``(N,)`` of u_1..u_N in the config's action convention."""
    return ActionMap.of(config).space(config.n_followers)


#: numpy dtype kinds of real numbers: signed and unsigned integers, floats (not bool "b",
#: complex "c", strings, objects)
_REAL_KINDS = frozenset("iuf")


def _not_real(where: str, value: Any) -> str:
    return (
        f"action of {where} is not numeric: got {value!r} ({type(value).__name__}); an "
        "action is a real number (int or float), never a bool, complex, str or None"
    )


def _not_finite(agent: str, value: Any, where: str = "") -> str:
    return f"action of {agent} must be finite, got {value!r}{where}"


def _check_real(arr: NDArray[Any], raw: Any, where: Callable[[int], str]) -> None:
    """``ValueError`` naming ``where(m)`` for the first entry m of ``arr`` (the array
    ``np.asarray(raw)``) that is not a real number. A sequence that numpy turned into a
    numeric array is checked entry by entry too (``[True, 0.5]`` becomes floats)."""
    if arr.dtype.kind in _REAL_KINDS and isinstance(raw, np.ndarray):
        return
    if arr.dtype.kind in _REAL_KINDS:
        try:
            entries = np.asarray(raw, dtype=object).reshape(-1)
        except (TypeError, ValueError):
            entries = arr.reshape(-1)
    elif arr.dtype.kind == "O":
        entries = arr.reshape(-1)
    else:  # bool, complex, str, datetime, ...: every entry is of that type
        raise ValueError(_not_real(where(0), arr.reshape(-1)[0] if arr.ndim else raw))
    for m, v in enumerate(entries):
        if isinstance(v, (bool, np.bool_)) or not isinstance(
                v, (int, float, np.integer, np.floating)):
            raise ValueError(_not_real(where(m), v))


class ActionMap:
    """Actions -> validated, clipped physical inputs u = scale * clip(a, -bound, bound).

    Arguments:
        bound: |action| <= bound (1 for normalised actions, else u_max).
        scale: [m/s^2] per unit of action (u_max for normalised actions, else 1).
        agents: the agent id of each action column, for error messages and
            :meth:`from_dict` (default: none; columns are then numbered).

    :meth:`of` builds the map of a config's ``action_scale`` for all its followers.
    """

    def __init__(self, bound: float, scale: float = 1.0, agents: Sequence[str] = ()) -> None:
        if not float(bound) > 0 or not float(scale) > 0:
            raise ValueError(f"bound and scale must be > 0, got {bound!r}, {scale!r}")
        self.bound = float(bound)
        self.scale = float(scale)
        #: the bound is a float32 number: float32 actions are clipped in float32 (the
        #: same values as clipping their exact float64 casts)
        self._bound32 = float(np.float32(self.bound)) == self.bound
        self.agents = tuple(agents)
        self._index = {a: i for i, a in enumerate(self.agents)}

    @classmethod
    def of(cls, config: PlatoonConfig) -> ActionMap:
        """The map of ``config.action_scale`` for followers 1..N."""
        agents = [agent_name(i) for i in range(1, config.n_followers + 1)]
        if config.action_scale == "normalized":
            return cls(1.0, config.u_max, agents)
        return cls(config.u_max, 1.0, agents)

    def space(self, n: int) -> spaces.Box:
        """Box ``(n,)`` of [-bound, bound]."""
        return _box(np.full(n, -self.bound), np.full(n, self.bound))

    def _name(self, i: int) -> str:
        return self.agents[i] if i < len(self.agents) else f"column {i}"

    def _where(self, m: int, size: int) -> str:
        """Agent (and platoon, for more than one row) of flat entry m of an action array
        whose entries run agent by agent, platoon after platoon."""
        n = max(len(self.agents), 1)
        where = f" (platoon {m // n})" if size > n else ""
        return f"{self._name(m % n)}{where}"

    def scalar(self, agent: str, action: Any, finite: bool = False) -> float:
        """One agent's action -> float: a real number (int or float, numpy included) or
        an array of shape (1,) of one.

        Raises ``ValueError`` naming ``agent`` for anything else: another shape (``(1, 1)``
        included), a bool, a complex number, a string, ``None`` or another object
        (nothing is coerced), and with ``finite=True`` for a non-finite value (else
        :meth:`inputs` checks finiteness).
        """
        kind = type(action)
        if kind is float or kind is int:  # the fast, usual cases (bool is not int here)
            out = float(action)
        elif kind is np.ndarray and action.shape == (1,) and action.dtype.kind in _REAL_KINDS:
            out = float(action[0])
        else:
            out = self._slow_scalar(agent, action)
        if finite and not math.isfinite(out):
            raise ValueError(_not_finite(agent, action))
        return out

    def _slow_scalar(self, agent: str, action: Any) -> float:
        if isinstance(action, (str, bytes)) or action is None:
            raise ValueError(_not_real(agent, action))
        try:
            arr = np.asarray(action)
        except (TypeError, ValueError) as exc:  # ragged sequences
            raise ValueError(
                f"action of {agent} must have shape (1,) or be a scalar, got {action!r:.80}"
            ) from exc
        if arr.shape not in ((), (1,)):
            raise ValueError(
                f"action of {agent} must have shape (1,) or be a scalar, got shape {arr.shape}"
            )
        _check_real(arr, action, lambda m: agent)
        return float(arr.reshape(()))

    def array(self, actions: Any, shape: tuple[int, ...], hint: str = ""
              ) -> NDArray[np.floating[Any]]:
        """An action array of exactly ``shape`` -> a float array (entries agent by agent,
        platoon after platoon: ``(N,)`` one platoon, ``(B, N)`` or ``(B N, 1)`` B of them):
        a float32 or float64 array as it is (not copied), any other real dtype cast to
        float64 (:meth:`inputs` makes the float64 inputs).

        Raises ``ValueError`` for another shape (``hint`` is added to the message), and,
        naming the agent (and platoon), for an entry that is not a real number (bool,
        complex, string, ``None``, objects): nothing is coerced. Finiteness is checked by
        :meth:`inputs`.
        """
        if (type(actions) is np.ndarray and actions.dtype.kind in _REAL_KINDS
                and actions.shape == shape):  # the fast, usual case
            if actions.dtype == np.float32 or actions.dtype == np.float64:
                return actions
            return actions.astype(np.float64)
        try:
            arr = np.asarray(actions)
        except (TypeError, ValueError) as exc:  # ragged sequences
            raise ValueError(
                f"actions must be an array of shape {shape}{hint}, got {actions!r:.80}"
            ) from exc
        if arr.shape != shape:
            raise ValueError(f"actions must have shape {shape}{hint}, got {arr.shape}")
        _check_real(arr, actions, lambda m: self._where(m, arr.size))
        return arr.astype(np.float64)

    def inputs(self, a: NDArray[np.floating[Any]], skip: Bools | None = None
               ) -> tuple[F64, Bools]:
        """Actions a (B, n) (float32 or float64) -> (u (B, n) float64 [m/s^2], clipped
        (B, n)): u = scale min(max(a, -bound), bound), clipped = the entries that clipping
        changed (for finite a: |a| > bound).

        Raises ``ValueError`` naming the agent (and platoon, for B > 1) for a non-finite
        action; rows where ``skip`` (B,) is True (platoons about to be reset, whose
        actions are ignored) may hold anything and come back as 0.
        """
        # the sum of the actions is finite only if every action is (a read pass, no
        # array written); an overflowing sum of finite actions takes the full check
        if not math.isfinite(np.add.reduce(a, axis=None)):
            finite = np.isfinite(a)
            bad = ~finite if skip is None else ~finite & ~skip[:, None]
            if bad.any():
                b, i = np.argwhere(bad)[0]
                where = f" (platoon {b})" if a.shape[0] > 1 else ""
                raise ValueError(_not_finite(f"{self._name(int(i))}", a[b, i], where))
            a = np.where(finite, a, 0.0)
        bound = self.bound
        # clip selects a or a bound: with float32 actions and a float32 bound that is
        # exact in float32; otherwise in float64 (float32 a cast exactly first)
        exact32 = a.dtype == np.float32 and self._bound32
        c = np.clip(a, -bound, bound) if exact32 else np.clip(a, -bound, bound, dtype=np.float64)
        clipped = c != a
        if self.scale != 1.0:  # a product with 1.0 is exact: skipping it saves a pass
            return np.multiply(c, self.scale, dtype=np.float64), clipped
        return c.astype(np.float64, copy=False), clipped

    def actions(self, u: F64) -> F64:
        """Physical inputs u [m/s^2] -> actions (scale undone, not clipped)."""
        return np.asarray(u, dtype=float) / self.scale

    def from_dict(self, actions: Mapping[str, Any]) -> F64:
        """An actions dict keyed by :attr:`agents` -> the (n,) action array.

        Raises ``TypeError`` for a non-dict, ``KeyError`` for missing or unknown agents
        and ``ValueError`` naming the agent for an action :meth:`scalar` refuses (values
        are not checked for finiteness here: :meth:`inputs` does that).
        """
        return np.array(self._values(actions))

    def _values(self, actions: Mapping[str, Any]) -> list[float]:
        """:meth:`from_dict`'s checks and values, as a list."""
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict keyed by agent, got {type(actions).__name__}")
        index = self._index
        if len(actions) != len(index) or not all(k in index for k in actions):
            keys = set(actions)
            missing = [a for a in self.agents if a not in keys]
            unknown = sorted(map(str, keys - set(self.agents)))
            raise KeyError(
                f"actions must have exactly one entry per agent {list(self.agents)}; "
                f"missing {missing}, unknown {unknown}"
            )
        a = [0.0] * len(index)
        for agent, value in actions.items():
            a[index[agent]] = self.scalar(agent, value)
        return a

    def inputs_of(self, actions: Mapping[str, Any]) -> tuple[list[float], list[bool]]:
        """``inputs(from_dict(actions)[None])`` for one platoon, on Python floats: the
        same checks and errors, identical values (u = scale * min(max(a, -bound), bound)),
        as lists (u (n,) [m/s^2], clipped (n,))."""
        a = self._values(actions)
        bound = self.bound
        low = -bound
        scale = self.scale
        u, clipped = [], []
        for x in a:
            if not math.isfinite(x):  # the error of inputs(), word for word
                self.inputs(np.array(a)[None])
            c = x if x >= low else low  # np.maximum, then np.minimum
            u.append((c if c <= bound else bound) * scale)
            clipped.append(abs(x) > bound)
        return u, clipped
