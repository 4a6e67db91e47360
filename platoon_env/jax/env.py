"""The platoon game as a pure JAX environment with JaxMARL's ``MultiAgentEnv`` interface.

The physics is :func:`platoon_env.core.step.step` itself, traced with ``jax.numpy``
arrays; the episode's bookkeeping (PI accumulators, gaps, collisions, termination), the
observation and the information model are those of the numpy
:class:`~platoon_env.envs.parallel.PlatoonParallelEnv`, for one platoon (``jax.vmap``
for batches). See :mod:`platoon_env.jax` for the API and the float32/float64 note.
"""

from __future__ import annotations

from typing import Any, NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np

from platoon_env.core import game, information
from platoon_env.core import step as ref
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.information import obs_fields as _obs_fields
from platoon_env.core.scenarios import paper_example
from platoon_env.envs.parallel import RL_DEFAULTS
from platoon_env.envs.spaces import agent_name, observation_spaces
from platoon_env.jax import imperfect as jinfo
from platoon_env.jax.params import EnvParams, Static, make_params, static_of, step_model

__all__ = ["Box", "EnvState", "PlatoonJaxEnv", "make_env"]

Array = jax.Array

#: Rejection-sampling tries for a start (as :func:`platoon_env.core.initial_states`); a
#: jitted sampler cannot raise, so after this many the last draw is kept (see ``reset``).
MAX_INIT_TRIES = 1000

#: Keys of the infos dict, per follower (N,) each but ``t``, as the ParallelEnv's
#: per-agent info keys.
INFO_KEYS = ("effort", "terminal", "collision_cost", "penalty", "pi", "shaping_offset",
             "gap", "min_gap", "collision", "collided", "clipped", "u", "t")


class Box(NamedTuple):
    """A box space with JaxMARL's interface (``shape``, ``low``, ``high``, ``dtype``,
    ``sample(key)``, ``contains(x)``). Infinite bounds sample standard normals."""

    low: np.ndarray
    high: np.ndarray
    shape: tuple[int, ...]
    dtype: Any

    def sample(self, key: Array) -> Array:
        low, high = jnp.asarray(self.low), jnp.asarray(self.high)
        finite = jnp.isfinite(low) & jnp.isfinite(high)
        u = jax.random.uniform(key, self.shape, self.dtype)
        z = jax.random.normal(key, self.shape, self.dtype)
        lo, hi = jnp.where(finite, low, 0.0), jnp.where(finite, high, 1.0)
        return jnp.where(finite, lo + u * (hi - lo), z).astype(self.dtype)

    def contains(self, x: Any) -> Array:
        x = jnp.asarray(x)
        return jnp.logical_and(jnp.all(x >= self.low), jnp.all(x <= self.high))


class EnvState(NamedTuple):
    """One platoon's state (a pytree; leading batch axes under ``vmap``)."""

    x: Array  # (N+1, 3) [m, m/s, m/s^2], leader first
    k: Array  # () int32, steps taken
    u_prev: Array  # (N+1,) inputs of the previous step [m/s^2] (0 before the first)
    effort: Array  # (N,) accumulated PI components (sim.SimState's)
    terminal: Array  # (N,)
    collision_cost: Array  # (N,)
    penalty: Array  # (N,)
    shaping_offset: Array  # (N,) -Phi(0)
    min_gap: Array  # (N,) [m]
    in_collision: Array  # (N,) bool, gap < r_i now
    collided: Array  # (N,) bool, ever
    clipped: Array  # (N,) bool, the last action was clipped
    done: Array  # () bool, the episode has ended (terminated)
    info: information.InfoState  # the information state (used only with imperfect information)


class PlatoonJaxEnv:
    """N followers behind a leader (the game of :class:`PlatoonParallelEnv`), pure JAX.

    JaxMARL's ``MultiAgentEnv`` interface: ``reset(key) -> (obs, state)``,
    ``step(key, state, actions) -> (obs, state, rewards, dones, infos)`` (auto-reset
    when ``dones["__all__"]``), ``step_env`` (no reset), ``get_obs``, ``agents``,
    ``num_agents``, ``observation_space(agent)``, ``action_space(agent)``,
    ``agent_classes``. Every method takes an optional ``params``
    (:class:`~platoon_env.jax.params.EnvParams`, default the env's own), gymnax-style, so
    one jitted function serves a batch of configs sharing the env's :class:`Static`
    part. ``obs``, ``rewards``, ``dones`` are dicts keyed by the agent names
    (``vehicle_1`` .. ``vehicle_N``); an action is the agent's ``(1,)`` or ``()`` array
    in the config's action convention (clipped to the box, ``infos["clipped"]``);
    ``infos`` is a dict of (N,) arrays (:data:`INFO_KEYS`, plus the information
    model's columns with imperfect information).
    """

    def __init__(self, config: PlatoonConfig) -> None:
        self.config = config
        self.static: Static = static_of(config)
        self.params: EnvParams = make_params(config)
        n = config.n_followers
        self.agents = [agent_name(i) for i in range(1, n + 1)]
        self.possible_agents = list(self.agents)
        self.num_agents = n
        #: JaxMARL's groups of agents that share a policy: all followers
        self.agent_classes = {"followers": list(self.agents)}
        self.obs_fields = _obs_fields(config)
        self.observation_spaces = {
            a: Box(np.asarray(b.low), np.asarray(b.high), tuple(b.shape), jnp.float32)
            for a, b in zip(self.agents, observation_spaces(config), strict=True)}
        b = self.static.action_bound
        act = Box(np.full(1, -b, np.float32), np.full(1, b, np.float32), (1,), jnp.float32)
        self.action_spaces = dict.fromkeys(self.agents, act)

    # ------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> Box:
        return self.action_spaces[agent]

    @property
    def name(self) -> str:
        return "platoon_v0"

    @property
    def dtype(self) -> Any:
        """The float type of the state (float64 with ``jax_enable_x64``, else float32)."""
        return jnp.asarray(0.0).dtype

    # ------------------------------------------------------------ reset
    def sample_initial_state(self, key: Array, params: EnvParams | None = None) -> Array:
        """A start (N+1, 3) from the config's distribution: ``x0`` plus N(0, init_noise^2)
        per follower component, redrawn until every gap exceeds r_i (the numpy
        sampler's distribution; a key maps to a different draw than a numpy seed).
        After :data:`MAX_INIT_TRIES` rejected draws the last one is returned."""
        p = self.params if params is None else params
        if not self.static.random_init:
            return p.x0
        n = self.static.n_followers

        def draw(k: Array) -> tuple[Array, Array]:
            cand = p.x0.at[1:].add(jax.random.normal(k, (n, 3), p.x0.dtype) * p.init_noise)
            return cand, jnp.all(_gaps(cand) > p.safe)

        def cond(c: tuple[Array, Array, Array, Array]) -> Array:
            return jnp.logical_and(~c[2], c[3] < MAX_INIT_TRIES)

        def body(c: tuple[Array, Array, Array, Array]) -> tuple[Array, Array, Array, Array]:
            key, _, _, i = c
            key, sub = jax.random.split(key)
            cand, ok = draw(sub)
            return key, cand, ok, i + 1

        init = (key, p.x0, jnp.asarray(False), jnp.asarray(0))
        return jax.lax.while_loop(cond, body, init)[1]

    def reset(self, key: Array, params: EnvParams | None = None,
              initial_state: Array | None = None) -> tuple[dict[str, Array], EnvState]:
        """A new episode: the start drawn from ``key`` (or ``initial_state`` (N+1, 3),
        not validated: a traced function cannot raise), the first sensor noise too."""
        p = self.params if params is None else params
        k_init, k_info = jax.random.split(key)
        x0 = self.sample_initial_state(k_init, p) if initial_state is None else initial_state
        draws = jinfo.key_draws(self.static, k_info, self.dtype)
        state = self.reset_to(x0, draws, p)
        return self.get_obs(state, p), state

    def reset_to(self, x0: Array, draws: information.Draws | None = None,
                 params: EnvParams | None = None) -> EnvState:
        """The state at a reset to the start x0 (N+1, 3), with the information draws
        ``draws`` (the first measurement's noise; zeros if None)."""
        p = self.params if params is None else params
        s = self.static
        x0 = jnp.asarray(x0, self.dtype)
        n = s.n_followers
        if draws is None:
            draws = information.Draws(jnp.zeros((n, s.n_links), x0.dtype),
                                      jnp.zeros((n, 3), x0.dtype))
        k = jnp.asarray(0, jnp.int32)
        zeros = jnp.zeros(n, x0.dtype)
        if s.reward_mode == "shaped":
            offset = -ref.potential(step_model(s, p), ref.State(x0, k))
        else:
            offset = zeros
        gap = _gaps(x0)
        coll = gap < p.safe
        return EnvState(
            x=x0, k=k, u_prev=jnp.zeros(n + 1, x0.dtype), effort=zeros, terminal=zeros,
            collision_cost=zeros, penalty=zeros, shaping_offset=offset, min_gap=gap,
            in_collision=coll, collided=coll, clipped=jnp.zeros(n, bool),
            done=jnp.asarray(False), info=information.init(jinfo.info_params(s, p), x0, draws),
        )

    # ------------------------------------------------------------ step
    def actions_array(self, actions: dict[str, Any]) -> Array:
        """The actions dict as an (N,) array, agents in order."""
        return jnp.stack([jnp.reshape(jnp.asarray(actions[a]), ()) for a in self.agents])

    def transition(self, state: EnvState, actions: Array, draws: information.Draws,
                   params: EnvParams | None = None) -> tuple[EnvState, Array]:
        """One step under the actions (N,) with the information draws ``draws``: the next
        state and the rewards (N,). Pure; no reset."""
        p = self.params if params is None else params
        s = self.static
        K = s.n_steps
        a = jnp.asarray(actions).astype(state.x.dtype)
        c = jnp.clip(a, -s.action_bound, s.action_bound)
        u = c * s.action_scale if s.action_scale != 1.0 else c
        model = step_model(s, p)
        here = ref.State(state.x, state.k)
        u_leader = p.leader_u[jnp.minimum(state.k, K - 1)]
        nxt, inc = ref.step(model, here, u, u_leader)
        reward = ref.reward(model, here, nxt, inc)
        gap = _gaps(nxt.x)
        in_coll = gap < p.safe
        terminated = nxt.k >= K
        if s.terminate_on_collision:
            terminated = terminated | jnp.any(in_coll)
        u_all = jnp.concatenate([u_leader[None], u])
        info = state.info
        if s.imperfect:
            info = information.step(jinfo.info_params(s, p), info, nxt.x, u_all, nxt.k, draws)
        new = EnvState(
            x=nxt.x, k=nxt.k, u_prev=u_all, effort=state.effort + inc.effort,
            terminal=state.terminal + inc.terminal,
            collision_cost=state.collision_cost + inc.collision,
            penalty=state.penalty + inc.penalty, shaping_offset=state.shaping_offset,
            min_gap=jnp.minimum(state.min_gap, gap), in_collision=in_coll,
            collided=state.collided | in_coll, clipped=c != a, done=terminated, info=info,
        )
        return new, reward

    def step_env(self, key: Array, state: EnvState, actions: dict[str, Any],
                 params: EnvParams | None = None
                 ) -> tuple[dict[str, Array], EnvState, dict[str, Array], dict[str, Array],
                            dict[str, Array]]:
        """One step without auto-reset (JaxMARL's ``step_env``)."""
        p = self.params if params is None else params
        draws = jinfo.key_draws(self.static, key, state.x.dtype)
        new, reward = self.transition(state, self.actions_array(actions), draws, p)
        rewards = {a: reward[i] for i, a in enumerate(self.agents)}
        dones: dict[str, Array] = dict.fromkeys(self.agents, new.done)
        dones["__all__"] = new.done
        return self.get_obs(new, p), new, rewards, dones, self.get_infos(new, p)

    def step(self, key: Array, state: EnvState, actions: dict[str, Any],
             params: EnvParams | None = None, reset_state: EnvState | None = None
             ) -> tuple[dict[str, Array], EnvState, dict[str, Array], dict[str, Array],
                        dict[str, Array]]:
        """One step; at the episode's end the returned obs and state are those of a new
        episode (from ``reset_state`` if given, else drawn from the key), while the
        rewards, dones and infos are the finished step's (JaxMARL's convention)."""
        p = self.params if params is None else params
        key, key_reset = jax.random.split(key)
        obs_st, st, rewards, dones, infos = self.step_env(key, state, actions, p)
        if reset_state is None:
            obs_re, st_re = self.reset(key_reset, p)
        else:
            st_re, obs_re = reset_state, self.get_obs(reset_state, p)
        done = dones["__all__"]
        st = jax.tree.map(lambda r, s: jax.lax.select(done, r, s), st_re, st)
        obs = jax.tree.map(lambda r, s: jax.lax.select(done, r, s), obs_re, obs_st)
        return obs, st, rewards, dones, infos

    # ------------------------------------------------------------ observation
    def obs_fields_of(self, state: EnvState, params: EnvParams | None = None) -> Array:
        """The observation fields (N, D) in the state's float type, before the float32
        cast (:attr:`obs_fields` names them)."""
        p = self.params if params is None else params
        s = self.static
        model = step_model(s, p)
        here = ref.State(state.x, state.k)
        y = cast(Array, game.errors(state.x, p.spacing))  # type: ignore[arg-type]
        f = ref.free_errors(model, here)
        dtype = state.x.dtype
        margin = (state.x[:-1, 0] - state.x[1:, 0]) - p.safe
        ttg = jnp.broadcast_to(1.0 - state.k.astype(dtype) / s.n_steps, margin.shape)
        F = jnp.stack([y[:, 0], y[:, 1], y[:, 2], f[:, 0], f[:, 1], f[:, 2], margin, ttg,
                       state.u_prev[:-1], p.omega, p.mu, p.tau[1:]], axis=-1)
        if s.imperfect:
            F = information.observe_fields(jinfo.info_params(s, p), state.x, state.k,
                                           state.info, F)
        return F

    def observations_of(self, state: EnvState, params: EnvParams | None = None) -> Array:
        """The observations (N, D) float32 (the agents' in order)."""
        return self.obs_fields_of(state, params).astype(jnp.float32)

    def get_obs(self, state: EnvState, params: EnvParams | None = None) -> dict[str, Array]:
        obs = self.observations_of(state, params)
        return {a: obs[i] for i, a in enumerate(self.agents)}

    def get_infos(self, state: EnvState, params: EnvParams | None = None) -> dict[str, Any]:
        """The ParallelEnv's infos as (N,) arrays (``t`` a scalar)."""
        out: dict[str, Any] = {
            "effort": state.effort, "terminal": state.terminal,
            "collision_cost": state.collision_cost, "penalty": state.penalty,
            "pi": pi_of(state), "shaping_offset": state.shaping_offset,
            "gap": _gaps(state.x),
            "min_gap": state.min_gap, "collision": state.in_collision,
            "collided": state.collided, "clipped": state.clipped, "u": state.u_prev[1:],
            "t": state.k * self.static.dt,
        }
        if self.static.imperfect:
            p = self.params if params is None else params
            out.update(information.info_columns(jinfo.info_params(self.static, p), state.info,
                                                state.k))
        return out


def _gaps(x: Array) -> Array:
    """Bumper gaps p_{i-1} - p_i (..., N) (:func:`platoon_env.core.game.gaps`)."""
    return cast(Array, game.gaps(x))  # type: ignore[arg-type]


def pi_of(state: EnvState) -> Array:
    """J_i accumulated so far (N,) (:func:`platoon_env.core.game.pi_total`)."""
    return game.pi_total(state.effort, state.terminal, state.collision_cost,  # type: ignore[type-var]
                         state.penalty)


def make_env(config: PlatoonConfig | None = None, **overrides: Any) -> PlatoonJaxEnv:
    """The JAX env of ``config`` (keyword ``overrides`` replace its fields); without a
    config the registered env's defaults (the paper example with
    :data:`~platoon_env.envs.parallel.RL_DEFAULTS`), as
    :func:`platoon_env.envs.parallel.parallel_env`.

    Raises:
        TypeError: ``config`` is not a PlatoonConfig.
    """
    if config is None:
        config = paper_example(**{**RL_DEFAULTS, **overrides})
    elif overrides:
        config = config.replace(**overrides)
    if not isinstance(config, PlatoonConfig):
        raise TypeError(f"config must be a PlatoonConfig, got {type(config).__name__}")
    return PlatoonJaxEnv(config)
