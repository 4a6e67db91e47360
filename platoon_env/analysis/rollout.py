"""The joint-policy protocol and the one rollout loop.

A *joint policy* controls every follower of one platoon: ``reset(env)`` at the start
of an episode (after ``env.reset``), then ``act(obs) -> actions`` each step, with
``obs`` and ``actions`` the ParallelEnv's dicts keyed by agent name. Baselines
(``baselines``), trained agents (``platoon_env.rl``) and the best-response composites
all implement it; :func:`rollout` is the loop every evaluator (tables, NashConv,
reports, scripts, tests) runs. :func:`rollout_batch` is its batched twin for policies
that map the observations of many platoons to inputs at once (trained agents, the RL
laws): one :class:`platoon_env.envs.batch.PlatoonBatch` for all seeds, the same episodes.

Example::

    from platoon_env import paper_example
    from platoon_env.analysis.rollout import rollout
    from platoon_env.zoo.specs import make_policy

    cfg = paper_example()
    r = rollout(cfg, make_policy("nash_discrete", cfg))
    r.pi          # (N,) J_i of the episode
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from platoon_env.core import game, sim
from platoon_env.core.config import PlatoonConfig

if TYPE_CHECKING:
    from platoon_env.envs.parallel import PlatoonParallelEnv

__all__ = [
    "BatchRollout",
    "FunctionPolicy",
    "Policy",
    "Rollout",
    "is_policy",
    "policy_name",
    "rollout",
    "rollout_batch",
]

F64 = NDArray[np.float64]
Obs = Mapping[str, NDArray[np.float32]]
Actions = Mapping[str, Any]


@runtime_checkable
class Policy(Protocol):
    """A joint policy for all followers of one platoon (module docstring)."""

    def reset(self, env: PlatoonParallelEnv) -> None:
        """Prepare for an episode of ``env``, which has just been reset."""

    def act(self, obs: Obs) -> Actions:
        """Actions for every live agent, in the env's action convention."""


class FunctionPolicy:
    """A stateless :class:`Policy` from a function ``act(obs) -> actions``.

    Example: ``FunctionPolicy(lambda obs: {a: -o[3:4] for a, o in obs.items()}, "p")``.
    """

    def __init__(self, act: Callable[[Obs], Actions], name: str = "function") -> None:
        if not callable(act):
            raise TypeError(f"act must be callable, got {type(act).__name__}")
        self._act = act
        self.name = name

    def reset(self, env: PlatoonParallelEnv) -> None:
        """Nothing to prepare: the function sees only the observations."""

    def act(self, obs: Obs) -> Actions:
        return self._act(obs)


@dataclass(frozen=True)
class Rollout:
    """One episode of a joint policy in the env, sampled on the env grid.

    Attributes:
        config: the scenario.
        policy: the policy's name.
        seed: the env's reset seed (``None``: the config's initial state as given, or an
            explicit ``initial_state``).
        t: (K+1,) sample times [s].
        x: (K+1, N+1, 3) states [m, m/s, m/s^2], leader first.
        u: (K, N+1) applied inputs [m/s^2], leader first (held over each step).
        pi: (N,) J_i, the env's ``info["pi"]`` at the end of the episode.
        components: PI components (N,) each: ``effort``, ``terminal``,
            ``collision_cost``, ``penalty`` (the env's infos).
        min_gap: (N,) smallest sampled gap per follower [m].
        collided: (N,) bool, some gap < r_i at a sample.
        clipped: (K, N) bool, the env clipped that action.
        wall_time: seconds the rollout took (policy and env).

    With ``terminate_on_collision`` an episode can end before T: then the arrays hold
    the k + 1 < K + 1 samples that exist (:attr:`complete` is False).
    """

    config: PlatoonConfig
    policy: str
    seed: int | None
    t: F64
    x: F64
    u: F64
    pi: F64
    components: dict[str, F64]
    min_gap: F64
    collided: NDArray[np.bool_]
    clipped: NDArray[np.bool_]
    wall_time: float = 0.0

    @property
    def y(self) -> F64:
        """(K+1, N, 3) relative errors y_i = x_{i-1} - x_i - d_hat_i."""
        return game.errors(self.x, self.config.spacing)

    @property
    def complete(self) -> bool:
        """The episode ran to t = T."""
        return int(self.u.shape[0]) == self.config.n_steps


def is_policy(obj: Any) -> bool:
    """``obj`` is a policy object (``reset`` and ``act``); a policy *class* is not one but a
    factory ``config -> policy``, though it has both attributes."""
    return not isinstance(obj, type) and hasattr(obj, "act") and hasattr(obj, "reset")


def policy_of(entry: Any, config: PlatoonConfig, what: str = "policy") -> Any:
    """``entry`` itself when it is a policy (``reset``/``act``), ``entry(config)`` when it is
    a factory; anything else (a name, a path) is refused with a ``TypeError`` naming
    ``what``: this layer and those up to ``platoon_env.rl`` take policies, and
    :func:`platoon_env.zoo.as_factory` turns a name into a factory."""
    if is_policy(entry):
        return entry
    if callable(entry) and not isinstance(entry, str):
        return entry(config)
    raise TypeError(f"{what} = {entry!r} is neither a policy (reset/act) nor a factory "
                    "config -> policy; platoon_env.zoo.as_factory turns a baseline name or "
                    "a model path into a factory")


def policy_name(policy: Any, default: str = "policy") -> str:
    """The policy's ``name`` attribute, else ``default``."""
    return str(getattr(policy, "name", None) or default)


def rollout(
    config: PlatoonConfig,
    policy: Policy,
    seed: int | None = None,
    *,
    initial_state: Any = None,
    name: str | None = None,
) -> Rollout:
    """Roll ``policy`` out for one episode of ``config`` in a fresh ParallelEnv.

    Args:
        config: the scenario (its reward mode and action scale do not change J_i).
        policy: a :class:`Policy` (``reset(env)``, ``act(obs)``).
        seed: the env's ``reset(seed=...)``.
        initial_state: optional explicit (N+1, 3) start (``reset(options=...)``).
        name: label of the policy (default: its ``name`` attribute).
    """
    from platoon_env.envs.parallel import PlatoonParallelEnv  # the adapter sits above the core

    env = PlatoonParallelEnv(config)
    options = None if initial_state is None else {"initial_state": initial_state}
    t0 = time.perf_counter()
    obs, infos = env.reset(seed=seed, options=options)
    policy.reset(env)
    K, n = config.n_steps, config.n_followers
    x = np.empty((K + 1, n + 1, 3))
    u = np.empty((K, n + 1))
    clipped = np.zeros((K, n), dtype=bool)
    x[0] = env.sim_state.x[0]
    k = 0
    agents = env.possible_agents
    while env.agents:
        obs, _, _, _, infos = env.step(policy.act(obs))
        s = env.sim_state
        x[k + 1] = s.x[0]
        u[k] = s.u_prev[0]
        clipped[k] = [infos[a]["clipped"] for a in agents]
        k += 1
    wall = time.perf_counter() - t0
    if k < K:  # terminated on a collision: keep the samples that exist
        x, u, clipped = x[: k + 1], u[:k], clipped[:k]
    s = env.sim_state
    comps = {
        "effort": np.array(s.effort[0]),
        "terminal": np.array(s.terminal[0]),
        "collision_cost": np.array(s.collision_cost[0]),
        "penalty": np.array(s.penalty[0]),
    }
    return Rollout(
        config=config,
        policy=name or policy_name(policy),
        seed=seed,
        t=config.dt * np.arange(k + 1, dtype=np.float64),
        x=x,
        u=u,
        pi=np.array(sim.pi(s)[0]),
        components=comps,
        min_gap=np.array(s.min_gap[0]),
        collided=np.array(s.collided[0]),
        clipped=clipped,
        wall_time=wall,
    )


@dataclass(frozen=True)
class BatchRollout:
    """Episodes of S platoons run side by side by :func:`rollout_batch`.

    Attributes:
        config: the scenario.
        seeds: (S,) the reset seed of each platoon.
        x: (S, K+1, N+1, 3) states [m, m/s, m/s^2], leader first.
        u: (S, K, N+1) applied inputs [m/s^2], leader first.
        pi: (S, N) J_i of every episode.
        components: PI components (S, N) each: ``effort``, ``terminal``,
            ``collision_cost``, ``penalty``.
        min_gap: (S, N) smallest sampled gap [m].
        collided: (S, N) bool, some gap < r_i at a sample.
        clipped: (S, K, N) bool, the input was clipped to ``u_max``.
        steps: (S,) steps each episode ran (K unless it ended on a collision, after
            which its rows of ``x`` and ``u`` repeat the last state and hold 0).
    """

    config: PlatoonConfig
    seeds: NDArray[np.int64]
    x: F64
    u: F64
    pi: F64
    components: dict[str, F64]
    min_gap: F64
    collided: NDArray[np.bool_]
    clipped: NDArray[np.bool_]
    steps: NDArray[np.int64]


def rollout_batch(
    config: PlatoonConfig,
    inputs: Callable[[NDArray[np.float32]], NDArray[Any]],
    seeds: Sequence[int],
) -> BatchRollout:
    """One episode per seed of a batched policy, all platoons in one core step.

    Platoon b is exactly the ParallelEnv reset with seed ``seeds[b]``
    (:mod:`platoon_env.envs.batch` seeding), so the episodes are those of :func:`rollout`,
    except that here the inputs are not rounded to the float32 of an action dict.

    Args:
        config: the scenario (J_i is the env's PI; reward mode and action scale do not
            change it).
        inputs: observations (S, N, 12) float32 (:data:`platoon_env.core.sim.OBS_FIELDS`)
            -> physical inputs (S, N) [m/s^2], clipped here to ``config.u_max`` as the
            env clips them.
        seeds: the reset seed of each platoon.
    """
    from platoon_env.envs.batch import PlatoonBatch  # the engine sits above the protocol

    seed_list = [int(s) for s in seeds]
    S, K, n = len(seed_list), config.n_steps, config.n_followers
    batch = PlatoonBatch(config, S)
    batch.seed(seed_list, np.arange(S))
    batch.reset()
    assert batch.state is not None
    x = np.empty((S, K + 1, n + 1, 3))
    u = np.zeros((S, K, n + 1))
    clipped = np.zeros((S, K, n), dtype=bool)
    steps = np.full(S, K, dtype=np.int64)
    x[:, 0] = batch.state.x
    live = np.ones(S, dtype=bool)
    for k in range(K):
        obs = batch.observe()
        raw = np.asarray(inputs(obs), dtype=np.float64).reshape(S, n)
        # an ended episode applies no input: its steps after the end are never clipped
        clipped[live, k] = np.abs(raw[live]) > config.u_max
        cmd = np.clip(raw, -config.u_max, config.u_max)
        rows = None if live.all() else np.flatnonzero(live)
        res = batch.step(cmd, rows)
        u[live, k] = res.u[live]
        x[:, k + 1] = batch.state.x
        ended = live & (res.terminated | res.truncated)
        steps[ended & (k + 1 < K)] = k + 1
        live &= ~ended
        if not live.any():  # the rows left hold the frozen state, not np.empty's bytes
            x[:, k + 2:] = x[:, k + 1, None]
            break
    s = batch.state
    comps = {
        "effort": s.effort.copy(),
        "terminal": s.terminal.copy(),
        "collision_cost": s.collision_cost.copy(),
        "penalty": s.penalty.copy(),
    }
    return BatchRollout(
        config=config,
        seeds=np.asarray(seed_list, dtype=np.int64),
        x=x,
        u=u,
        pi=np.array(sim.pi(s)),
        components=comps,
        min_gap=s.min_gap.copy(),
        collided=s.collided.copy(),
        clipped=clipped,
        steps=steps,
    )
