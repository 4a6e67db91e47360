"""Analytic policy gradients through the jitted env: gradient play toward a Nash
equilibrium, for one parameter-shared actor over a distribution of games.

The env is differentiable (:func:`platoon_env.core.step.step` traced in JAX), so the
gradient of each vehicle's PI J_i with respect to the actor's parameters theta is exact,
not estimated from returns as in PPO (:mod:`platoon_env.jax.ppo`). A game is not an
optimisation: each vehicle i minimises its own J_i over its own inputs only. With
theta_i the copy of the shared parameters that drives vehicle i, the update follows the
*own gradient* (simultaneous gradient play)::

    g(theta) = sum_i  d J_i / d theta_i  |_(theta_i = theta)

whose fixed points are the policies from which no single vehicle can lower its own PI by
changing its copy of the parameters: a Nash equilibrium within the actor's class. Plain
``grad(sum_i J_i)`` would instead seek the team optimum (vehicle i would also move to
lower its followers' J_j).

**The own gradient in two passes.** Predecessor following makes J_i depend on the
inputs of vehicles 0..i only. In pass p (p = 0, 1), the inputs of the vehicles whose
index has the other parity enter the env through ``stop_gradient``, and the pass
differentiates the sum of J_i over the vehicles of parity p. A live vehicle i's
predecessor i-1 is then a constant trajectory (its inputs are stopped, and its own
state depends on nothing else of theta), so the pass gives exactly
sum_(i of parity p) dJ_i/dtheta_i; the two passes together give g, for any N, at
twice the cost of one backward pass; it equals the diagonal of the full Jacobian over
per-vehicle copies of theta, without that Jacobian's N-fold cost. The V2V message P_i
(:func:`platoon_env.rl.laws.lq_v2v_plan`) is computed from the predecessors'
observations and enters the actor through ``stop_gradient`` as well: it is what the
others send, not something vehicle i controls.

**Objective.** Each pass minimises the mean over a batch of games and starts of
log J_i: a vehicle's best response is the same for J_i and for log J_i in a given game,
and the logarithm weighs games whose PIs differ by orders of magnitude (a braking leader
against a constant-speed one) alike.

**The agent** is the structured one of the SB3 recipe (:mod:`platoon_env.rl.agent_spec`):
u = clip(lq_hold(o) + residual_scale * clip(a, -1, 1), +-action_bound), a the output of
a tanh MLP on the normalised features, here by default the V2V observation (the
vehicle's 12 floats and the predecessor's planned effect P_i). It starts at the
``lq_hold`` law (the last layer is initialised at gain 0.01), which the agent can
compute from its own observation. The observation normaliser is fixed: the mean and
variance of the features under ``lq_hold`` on the training distribution.

**The games** are drawn once per run into a pool per platoon size
(:class:`platoon_env.rl.distribution.ConfigDistribution`; ``scenario`` names a single
scenario instead) and batched under ``vmap`` over their arrays
(:func:`platoon_env.jax.params.stack_params`, the law tables likewise); each iteration
draws ``batch`` games with replacement and one start each. Adam (optax) with global-norm
clipping and a cosine decay of the learning rate.

:func:`export` writes the actor in the numpy-inference format
(:func:`platoon_env.jax.ppo.write_actor`) that :func:`platoon_env.rl.numpy_actor.load_agent`
and :func:`platoon_env.zoo.make_policy` run in the numpy env.

Example:
    >>> from platoon_env.jax.apg import APGConfig, train, export
    >>> out = train(APGConfig(iterations=200))                 # doctest: +SKIP
    >>> export(out, "runs/apg/agent.npz")                      # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from platoon_env.core import sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.scenarios import SCENARIOS, make_config
from platoon_env.jax.env import PlatoonJaxEnv, make_env, pi_of
from platoon_env.jax.imperfect import key_draws
from platoon_env.jax.params import JaxLawTables, Static, law_tables, stack_params
from platoon_env.jax.ppo import ObsNorm, _init_mlp, _jsonable, _mlp, write_actor
from platoon_env.rl.distribution import ConfigDistribution
from platoon_env.rl.laws import hold_effect, lq_corrected_inputs, lq_hold_inputs, lq_v2v_plan

__all__ = ["GENERALIST", "APGConfig", "APGOutput", "export", "features", "own_gradient",
           "pool_of", "train"]

Array = jax.Array
Layers = list[dict[str, Array]]

#: ``APGConfig.scenario`` of the generalist: games drawn from the training distribution.
GENERALIST = "generalist"

_BASE = sim.OBS_DIM
_LOG_EPS = 1e-3  # J_i in log(J_i + eps): a floor far below any PI of the distribution
_NORM_EPS = 1e-6


@dataclass(frozen=True)
class APGConfig:
    """Everything that defines an APG run (saved in the run record and the export).

    Attributes:
        scenario: :data:`GENERALIST` (games of the training distribution) or a scenario
            preset (its own config and start distribution only).
        sizes: ``((N, weight), ...)``: the platoon sizes of the generalist's pools and the
            weight of each one's gradient.
        iterations: Adam steps.
        batch: games per iteration for N = 4 (``batch * 4 // N`` for another N, at
            least 4), one start each.
        pool: games drawn per platoon size (64 for N > 12).
        learning_rate: Adam's initial step, decayed to 0 by a cosine.
        max_grad_norm: global-norm clip of each gradient.
        hidden: the actor MLP's hidden sizes (tanh).
        action_bound, residual_scale: the agent's (:class:`platoon_env.rl.agent_spec.AgentSpec`).
        residual_space: ``"input"`` (u = lq_hold + residual_scale a) or ``"prediction"``
            (the actor corrects ``lq_hold``'s predecessor effect by prediction_scale * a,
            a in [-1, 1]^3, and the LQ plan turns it into the input;
            :func:`platoon_env.rl.laws.lq_corrected_inputs`).
        prediction_scale: the correction's range per component [m, m/s, m/s^2].
        observation: ``"v2v"`` (12 floats and P_i) or ``"plain"`` (12 floats); a
            prediction-space agent also reads ``lq_hold``'s effect H u_{i-1} (3 floats).
        eval_every: iterations between progress rows (and at the end).
        seed: the run's numpy and JAX seed.
    """

    scenario: str = GENERALIST
    sizes: tuple[tuple[int, float], ...] = ((4, 1.0), (12, 1.0), (50, 1.0))
    iterations: int = 1600
    batch: int = 256
    pool: int = 512
    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    hidden: tuple[int, ...] = (64, 64)
    action_bound: float = 8.0
    residual_scale: float = 8.0
    residual_space: str = "prediction"
    prediction_scale: tuple[float, float, float] = (100.0, 10.0, 1.0)
    observation: str = "v2v"
    eval_every: int = 50
    seed: int = 0
    distribution: ConfigDistribution = field(default_factory=ConfigDistribution)

    def __post_init__(self) -> None:
        if self.scenario != GENERALIST and self.scenario not in SCENARIOS:
            raise ValueError(f"scenario must be {GENERALIST!r} or one of "
                             f"{', '.join(SCENARIOS)}, got {self.scenario!r}")
        sizes = tuple((int(n), float(w)) for n, w in self.sizes)
        if not sizes or any(n < 1 or not w > 0 for n, w in sizes):
            raise ValueError(f"sizes must be (N >= 1, weight > 0) pairs, got {self.sizes!r}")
        object.__setattr__(self, "sizes", sizes)
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        # the agent's own fields (observation, residual space, prediction scale) are
        # checked, and the scale normalised, by the AgentSpec they make
        object.__setattr__(self, "prediction_scale", self.agent_spec().prediction_scale)
        for name in ("iterations", "batch", "pool", "eval_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("learning_rate", "max_grad_norm", "action_bound", "residual_scale"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)!r}")

    def agent_spec(self) -> Any:
        from platoon_env.rl.agent_spec import AgentSpec

        return AgentSpec(float(self.action_bound), self.observation, "lq_hold",
                         float(self.residual_scale), "predecessor", self.residual_space,
                         self.prediction_scale)

    @property
    def obs_dim(self) -> int:
        return self.agent_spec().obs_dim

    @property
    def action_dim(self) -> int:
        return self.agent_spec().action_dim

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["sizes"] = [list(s) for s in self.sizes]
        d["hidden"] = list(self.hidden)
        return d


class APGOutput(NamedTuple):
    """What :func:`train` returns (numpy arrays)."""

    config: APGConfig
    actor: Layers  # the final actor's layers
    obs_norm: ObsNorm
    history: list[dict[str, Any]]  # iteration, wall_s, loss per size
    seconds: float  # wall time of the whole run, compile included


# ---------------------------------------------------------------------- games
def _tables_map(f: Callable[..., Array], *tables: JaxLawTables) -> JaxLawTables:
    """``f`` over the arrays of law tables (``jax.tree.map`` would also map K, an int)."""
    arrays = {name: f(*(getattr(t, name) for t in tables))
              for name in JaxLawTables._fields if name != "n_steps"}
    return JaxLawTables(n_steps=tables[0].n_steps, **arrays)


#: ``vmap`` axes of stacked law tables: every array on its leading axis, K not mapped.
_TABLE_AXES: Any = JaxLawTables(*[None if f == "n_steps" else 0  # type: ignore[arg-type]
                                  for f in JaxLawTables._fields])


class _Pool(NamedTuple):
    """Games of one platoon size as stacked arrays (leading axis: the game)."""

    env: PlatoonJaxEnv  # the first game's env (its Static serves all)
    static: Static
    params: Any  # EnvParams (P, ...)
    tables: JaxLawTables  # (P, ...)
    noise: Array  # (P, 3) start noise std


def _pool(ac: APGConfig, n: int, rng: np.random.Generator) -> _Pool:
    if ac.scenario == GENERALIST:
        dist = dataclasses.replace(ac.distribution, n_followers=n)
        size = ac.pool if n <= 12 else min(ac.pool, 64)
        games = [dist.sample(rng) for _ in range(size)]
        configs = [c for c, _ in games]
        noise = np.stack([z for _, z in games])
    else:
        c = make_config(ac.scenario)
        configs = [c.replace(init_noise=(0.0, 0.0, 0.0))]
        noise = np.asarray(c.init_noise, float).reshape(1, 3)
    return pool_of(configs, noise)


def pool_of(configs: Sequence[PlatoonConfig], noise: Any) -> _Pool:
    """Games ``configs`` (sharing their :class:`Static`; ``init_noise`` 0) with the start
    noise std ``noise`` (G, 3) of each, as one pool."""
    static, params = stack_params(configs)
    ts = [law_tables(c, jnp.float32) for c in configs]
    tables = _tables_map(lambda *xs: jnp.stack(xs), *ts)
    return _Pool(make_env(configs[0]), static, params, tables, jnp.asarray(noise, jnp.float32))


def _draw(pool: _Pool, key: Array, size: int) -> tuple[Any, JaxLawTables, Array]:
    """``size`` games of the pool (with replacement) and a start of each."""
    k_game, k_start = jax.random.split(key)
    idx = jax.random.randint(k_game, (size,), 0, pool.noise.shape[0])
    params = jax.tree.map(lambda a: a[idx], pool.params)
    tables = _tables_map(lambda a: a[idx], pool.tables)
    z = jax.random.normal(k_start, (size, pool.static.n_followers, 3), jnp.float32)
    return params, tables, params.x0.at[:, 1:].add(z * pool.noise[idx][:, None, :])


# ---------------------------------------------------------------------- the agent
def features(ac: APGConfig, tables: JaxLawTables, obs: Array) -> Array:
    """The actor's features (N, D) of one platoon's observations (N, 12) in
    :class:`platoon_env.rl.agent_spec.AgentIO`'s order: the 12 floats, for ``"v2v"`` the
    V2V effect P_i, which enters through ``stop_gradient`` (module docstring), and for a
    prediction-space agent ``lq_hold``'s effect H u_{i-1}."""
    o = obs[..., :_BASE]
    parts = [o]
    if ac.observation == "v2v":
        parts.append(jax.lax.stop_gradient(lq_v2v_plan(tables, o)[2]))
    if ac.residual_space == "prediction":
        parts.append(hold_effect(tables, o))
    return jnp.concatenate(parts, axis=-1) if len(parts) > 1 else o


def _inputs(ac: APGConfig, actor: Layers, norm: ObsNorm, tables: JaxLawTables,
            obs: Array) -> Array:
    a = jnp.clip(_mlp(actor, norm(features(ac, tables, obs))), -1.0, 1.0)
    o = obs[..., :_BASE]
    if ac.residual_space == "prediction":
        u = lq_corrected_inputs(tables, o, jnp.asarray(ac.prediction_scale, a.dtype) * a)
    else:
        u = lq_hold_inputs(tables, o) + ac.residual_scale * a[..., 0]
    return jnp.clip(u, -ac.action_bound, ac.action_bound)


def _episode(ac: APGConfig, pool: _Pool, actor: Layers, norm: ObsNorm, params: Any,
             tables: JaxLawTables, x0: Array, live: Array) -> tuple[Array, Array]:
    """J_i (N,) of one game from the start x0 and its observations (K, N, 12); the
    inputs of the vehicles not ``live`` enter through ``stop_gradient``."""
    env = pool.env
    draws = key_draws(pool.static, jax.random.key(0), x0.dtype)  # no imperfect information

    def body(state: Any, _: None) -> tuple[Any, Array]:
        obs = env.obs_fields_of(state, params)
        u = _inputs(ac, actor, norm, tables, obs)
        u = jnp.where(live, u, jax.lax.stop_gradient(u))
        return env.transition(state, u / pool.static.action_scale, draws, params)[0], obs

    final, obs = jax.lax.scan(body, env.reset_to(x0, None, params), None,
                              length=pool.static.n_steps)
    return pi_of(final), obs


def own_gradient(ac: APGConfig, pool: _Pool, actor: Layers, norm: ObsNorm, params: Any,
                 tables: JaxLawTables, x0: Array) -> tuple[Array, Layers]:
    """The mean log J (over games and vehicles) and its own gradient g (module
    docstring) for a batch of games (``params``, ``tables``, starts ``x0`` (B, N+1, 3))."""
    n = pool.static.n_followers
    parity = jnp.arange(n) % 2

    def loss(a: Layers) -> Array:
        total = jnp.zeros((), jnp.float32)
        for p in (0, 1):
            live = parity == p
            J = jax.vmap(lambda pr, tb, x, live=live: _episode(ac, pool, a, norm, pr, tb, x,
                                                               live)[0],
                         in_axes=(0, _TABLE_AXES, 0))(params, tables, x0)
            total = total + jnp.sum(jnp.where(live, jnp.log(J + _LOG_EPS), 0.0))
        return total / (x0.shape[0] * n)

    value, grad = jax.value_and_grad(loss)(actor)
    return value, grad


def _normaliser(ac: APGConfig, pool: _Pool, actor: Layers, key: Array) -> ObsNorm:
    """Mean and variance of the features under the initial actor (``lq_hold`` up to
    the 0.01-gain last layer) on 256 games of the pool."""
    dim = ac.obs_dim
    unit = ObsNorm(jnp.zeros(dim, jnp.float32), jnp.ones(dim, jnp.float32))
    params, tables, x0 = _draw(pool, key, 256)
    live = jnp.ones(pool.static.n_followers, bool)
    _, obs = jax.jit(jax.vmap(lambda pr, tb, x: _episode(ac, pool, actor, unit, pr, tb, x,
                                                         live),
                              in_axes=(0, _TABLE_AXES, 0)))(params, tables, x0)
    f = jax.vmap(lambda tb, o: features(ac, tb, o), in_axes=(_TABLE_AXES, 0))(
        tables, obs).reshape(-1, dim)
    return ObsNorm(f.mean(axis=0), f.var(axis=0) + _NORM_EPS)


# ---------------------------------------------------------------------- training
def train(ac: APGConfig | None = None,
          progress: Callable[[dict[str, Any]], None] | None = None) -> APGOutput:
    """Run APG gradient play (module docstring); ``progress`` gets each progress row."""
    ac = ac or APGConfig()
    t0 = time.perf_counter()
    rng = np.random.default_rng(ac.seed)
    sizes = ac.sizes if ac.scenario == GENERALIST else (
        (make_config(ac.scenario).n_followers, 1.0),)
    pools = {n: _pool(ac, n, rng) for n, _ in sizes}
    weights = dict(sizes)
    key = jax.random.key(ac.seed)
    key, k_init, k_norm = jax.random.split(key, 3)
    actor: Layers = _init_mlp(k_init, [ac.obs_dim, *ac.hidden, ac.action_dim], 0.01)
    first = min(pools)
    norm = _normaliser(ac, pools[first], actor, k_norm)
    opt = optax.chain(optax.clip_by_global_norm(ac.max_grad_norm),
                      optax.adam(optax.cosine_decay_schedule(ac.learning_rate,
                                                             ac.iterations)))
    state = opt.init(actor)

    def size_step(n: int) -> Callable[[Layers, Array], tuple[Array, Layers]]:
        pool, b = pools[n], max(4, ac.batch * 4 // n)

        def step(a: Layers, k: Array) -> tuple[Array, Layers]:
            params, tables, x0 = _draw(pool, k, b)
            return own_gradient(ac, pool, a, norm, params, tables, x0)

        return jax.jit(step)

    steps = {n: size_step(n) for n in pools}

    @jax.jit
    def apply(a: Layers, s: Any, grads: Sequence[Layers]) -> tuple[Layers, Any]:
        g = jax.tree.map(lambda *xs: sum(xs), *grads)
        upd, s = opt.update(g, s, a)
        return optax.apply_updates(a, upd), s

    history: list[dict[str, Any]] = []
    for it in range(ac.iterations):
        key, *ks = jax.random.split(key, len(steps) + 1)
        losses, grads = {}, []
        for (n, step), k in zip(steps.items(), ks, strict=True):
            value, g = step(actor, k)
            losses[n] = value
            grads.append(jax.tree.map(lambda x, w=weights[n]: x * w, g))
        actor, state = apply(actor, state, grads)
        if (it + 1) % ac.eval_every == 0 or it + 1 == ac.iterations or it == 0:
            row = {"iteration": it + 1, "wall_s": time.perf_counter() - t0,
                   "loss": {str(n): float(v) for n, v in losses.items()}}
            history.append(row)
            if progress is not None:
                progress(row)
    actor = jax.tree.map(np.asarray, actor)
    return APGOutput(ac, actor, ObsNorm(*jax.tree.map(np.asarray, tuple(norm))),
                     history, time.perf_counter() - t0)


# ---------------------------------------------------------------------- export
def export(out: APGOutput, path: str | os.PathLike[str], *,
           extra: Mapping[str, Any] | None = None) -> Path:
    """Write the actor as a numpy export ``<stem>.npz`` (module docstring)."""
    ac = out.config
    reference = (make_config("paper_random") if ac.scenario == GENERALIST
                 else make_config(ac.scenario))
    meta = {
        "algo": "APG",
        "trainer": "platoon_env.jax.apg",
        "action_bound": float(ac.action_bound),
        "agent": ac.agent_spec().to_dict(),
        "config": json.loads(json.dumps(reference.to_dict(), default=_jsonable)),
        "train_config": json.loads(json.dumps(ac.to_dict(), default=_jsonable)),
        **dict(extra or {}),
    }
    return write_actor(path, out.actor, out.obs_norm, meta, exporter="platoon_env.jax.apg")
