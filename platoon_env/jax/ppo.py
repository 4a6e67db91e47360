"""A PureJaxRL-style PPO for the platoon game: the whole training loop in one ``jax.jit``.

Parameter-shared IPPO: one actor and one critic, both on the agent's own observation,
drive every follower of every platoon (as the SB3 recipe's 128 sub-envs share one
model, :mod:`platoon_env.rl.training`). :func:`train` compiles one program: a
``lax.scan`` over updates, each a ``lax.scan`` over ``rollout_len`` env steps of
``num_envs`` platoons under ``vmap``, GAE, then ``n_epochs`` passes of minibatch
Adam steps (optax, gradient clipping, linear learning-rate decay), and every
``eval_every`` updates a deterministic evaluation on held-out starts (mean per-vehicle
J_i against ``nash_discrete``'s on the same starts), which keeps the best actor.

Two variants (:data:`VARIANTS`):

* ``"structured"``: the SB3 recipe's structure. The actor's action a in [-1, 1] is a
  residual on the ``lq_hold`` law computed from the agent's own observation,
  u = clip(lq_hold(o) + residual_scale a, +-bound) (:class:`platoon_env.rl.agent_spec.AgentIO`),
  and the terminal-mode reward gets the LQ cost-to-go potential of
  :mod:`platoon_env.rl.shaping`, r' = r + Phi(s') - Phi(s) (Phi = 0 at the end).
* ``"plain"``: no law and no shaping, u = bound a, the env's terminal-mode reward.

The law and the potential are :mod:`platoon_env.rl.laws`' own functions
(:func:`~platoon_env.rl.laws.lq_hold_inputs`, :func:`~platoon_env.rl.laws.lq_potential`)
run in ``jax.numpy`` on the numpy-built tables as float32 arrays
(:func:`platoon_env.jax.params.law_tables`). Observations and rewards are normalised as
SB3's ``VecNormalize`` does (:class:`RunningNorm`: running mean and variance of every
returned observation, clip 10; rewards divided by the running std of the discounted
return, clip 10); the actor's statistics at an evaluation are the fixed normaliser the
numpy agent applies (``obs_norm`` of the bundle JSON).

:func:`export` writes the best (or final) actor in the numpy-inference format of
:mod:`platoon_env.rl.numpy_actor` (``<stem>.npz``, no zip beside it), so that
``platoon_env.rl.numpy_actor.load_agent(path)`` and
``platoon_env.zoo.make_policy(path, config)`` run it in the numpy env.

Example:
    >>> from platoon_env.jax.ppo import PPOConfig, train, export
    >>> out = train(PPOConfig(total_timesteps=200_000))       # doctest: +SKIP
    >>> export(out, "runs/jax/agent.npz")                      # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import json
import math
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
from platoon_env.core.scenarios import make_config
from platoon_env.jax import imperfect as jinfo
from platoon_env.jax.env import EnvState, PlatoonJaxEnv, make_env
from platoon_env.jax.episodes import rollout
from platoon_env.jax.params import JaxLawTables, law_tables
from platoon_env.rl.laws import lq_hold_inputs, lq_potential

__all__ = [
    "VARIANTS",
    "PPOConfig",
    "TrainOutput",
    "actor_actions",
    "export",
    "train",
]

Array = jax.Array
Params = dict[str, Any]

VARIANTS = ("structured", "plain")

#: Held-out seeds of the evaluation during training (the SB3 recipe's,
#: :data:`platoon_env.rl.training.DEFAULT_EVAL_SEEDS`).
EVAL_SEEDS = tuple(range(20_000, 20_020))

_TTG = sim.OBS_FIELDS.index("time_to_go")
_PRED = sim.OBS_FIELDS.index("pred_gap_error")
_U_PREV = sim.OBS_FIELDS.index("predecessor_input")
_OBS_CLIP = 10.0
_OBS_EPS = 1e-8
_REW_CLIP = 10.0


@dataclass
class PPOConfig:
    """Everything that defines a JAX training run (saved in the run record).

    Attributes:
        variant: ``"structured"`` or ``"plain"`` (:data:`VARIANTS`).
        scenario, scenario_overrides: the game (:func:`platoon_env.core.scenarios.make_config`).
        total_timesteps: agent timesteps, one per follower and env step (SB3's count).
        num_envs: platoons stepped together (samples per env step: num_envs * N).
        rollout_len: env steps per update (default: one episode, K).
        n_epochs, n_minibatches: passes over each rollout and minibatches per pass.
        learning_rate: Adam's, decayed linearly to 0 (``lr_schedule="linear"``).
        gamma, gae_lambda, clip_eps, vf_coef, ent_coef, max_grad_norm: PPO's.
        hidden: the MLP's hidden sizes (tanh), actor and critic alike.
        log_std_init: the Gaussian's initial log standard deviation (a learned vector).
        norm_obs, norm_reward: VecNormalize's (:class:`RunningNorm`).
        action_bound, residual_scale: the agent's (:class:`platoon_env.rl.agent_spec.AgentSpec`).
        eval_every: updates between evaluations (0: only at the start and the end).
        eval_seeds: numpy-env seeds whose starts the evaluation runs from.
        seed: the run's key, ``jax.random.key(seed, impl="rbg")``.
    """

    variant: str = "structured"
    scenario: str = "paper_random"
    scenario_overrides: dict[str, Any] = field(default_factory=dict)
    total_timesteps: int = 2_000_000
    num_envs: int = 32
    rollout_len: int | None = None
    n_epochs: int = 4
    n_minibatches: int = 4
    learning_rate: float = 3e-4
    lr_schedule: str = "linear"
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    log_std_init: float = -2.5
    action_bound: float = 3.0
    residual_scale: float = 0.5
    norm_obs: bool = True
    norm_reward: bool = True
    eval_every: int = 10
    eval_seeds: Sequence[int] = EVAL_SEEDS
    seed: int = 0

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.lr_schedule not in ("linear", "constant"):
            raise ValueError(f"lr_schedule must be 'linear' or 'constant', got "
                             f"{self.lr_schedule!r}")
        for name in ("total_timesteps", "num_envs", "n_epochs", "n_minibatches"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.rollout_len is not None and int(self.rollout_len) < 1:
            raise ValueError(f"rollout_len must be >= 1, got {self.rollout_len!r}")
        if int(self.eval_every) < 0:
            raise ValueError(f"eval_every must be >= 0, got {self.eval_every!r}")
        if not float(self.action_bound) > 0 or not float(self.residual_scale) > 0:
            raise ValueError("action_bound and residual_scale must be > 0")
        self.hidden = tuple(int(h) for h in self.hidden)
        self.eval_seeds = [int(s) for s in self.eval_seeds]
        if not self.eval_seeds:
            raise ValueError("eval_seeds must not be empty")
        samples = self.num_envs * self.scenario_config().n_followers * self.steps_per_update
        if samples % self.n_minibatches:
            raise ValueError(f"n_minibatches ({self.n_minibatches}) must divide the "
                             f"samples of an update ({samples})")

    def scenario_config(self) -> PlatoonConfig:
        """The scenario as evaluated (unmodified preset + overrides)."""
        return make_config(self.scenario, **self.scenario_overrides)

    def bound(self) -> float:
        return float(min(self.action_bound, self.scenario_config().u_max))

    def training_config(self) -> PlatoonConfig:
        """The scenario as trained on: actions normalised to the agent's bound,
        terminal-mode rewards (the recipe's :meth:`TrainConfig.training_config`)."""
        return self.scenario_config().replace(action_scale="normalized", u_max=self.bound(),
                                              reward_mode="terminal")

    @property
    def residual(self) -> str | None:
        return "lq_hold" if self.variant == "structured" else None

    @property
    def steps_per_update(self) -> int:
        return int(self.rollout_len or self.scenario_config().n_steps)

    @property
    def timesteps_per_update(self) -> int:
        return self.num_envs * self.scenario_config().n_followers * self.steps_per_update

    @property
    def n_updates(self) -> int:
        return max(1, math.ceil(self.total_timesteps / self.timesteps_per_update))

    def agent_spec(self) -> Any:
        from platoon_env.rl.agent_spec import AgentSpec

        return AgentSpec(self.bound(), "plain", self.residual, float(self.residual_scale),
                         self.scenario_config().topology)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        d["eval_seeds"] = list(self.eval_seeds)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PPOConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown settings {sorted(unknown)}; known: {sorted(names)}")
        return cls(**dict(d))


# ---------------------------------------------------------------------- networks
def _init_mlp(key: Array, sizes: Sequence[int], out_gain: float) -> list[dict[str, Array]]:
    layers = []
    keys = jax.random.split(key, len(sizes) - 1)
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        gain = out_gain if i == len(sizes) - 2 else math.sqrt(2.0)
        w = jax.nn.initializers.orthogonal(gain)(keys[i], (a, b), jnp.float32)
        layers.append({"w": w, "b": jnp.zeros(b, jnp.float32)})
    return layers


def _mlp(layers: Sequence[Mapping[str, Array]], x: Array) -> Array:
    for i, layer in enumerate(layers):
        x = x @ layer["w"] + layer["b"]
        if i < len(layers) - 1:
            x = jnp.tanh(x)
    return x


def init_params(key: Array, obs_dim: int, hidden: Sequence[int], log_std_init: float
                ) -> Params:
    """Actor (mean, log std) and critic, SB3's initialisation (orthogonal, gains sqrt 2,
    0.01 for the action, 1 for the value)."""
    ka, kc = jax.random.split(key)
    return {
        "actor": _init_mlp(ka, [obs_dim, *hidden, 1], 0.01),
        "log_std": jnp.full((1,), log_std_init, jnp.float32),
        "critic": _init_mlp(kc, [obs_dim, *hidden, 1], 1.0),
    }


class ObsNorm(NamedTuple):
    """A fixed observation normaliser, clip((o - mean) / sqrt(var + eps), +-10), as
    :class:`platoon_env.rl.sb3_policy.ObsNormalizer`."""

    mean: Array  # (D,)
    var: Array  # (D,)

    def __call__(self, obs: Array) -> Array:
        z = (obs - self.mean) / jnp.sqrt(self.var + _OBS_EPS)
        return jnp.clip(z, -_OBS_CLIP, _OBS_CLIP)


class RunningNorm(NamedTuple):
    """SB3's ``VecNormalize`` statistics: running mean and variance of every observation
    the env returns (``RunningMeanStd``, count 1e-4 at the start) and of the discounted
    return ``ret`` accumulated forward per agent, whose standard deviation scales the
    rewards."""

    obs_mean: Array  # (D,)
    obs_var: Array  # (D,)
    obs_count: Array  # ()
    ret_var: Array  # ()
    ret_mean: Array  # ()
    ret_count: Array  # ()
    ret: Array  # (E, N) the running discounted return of each agent

    def obs_norm(self, on: bool) -> ObsNorm:
        if not on:
            return ObsNorm(jnp.zeros_like(self.obs_mean), jnp.ones_like(self.obs_var) - _OBS_EPS)
        return ObsNorm(self.obs_mean, self.obs_var)


def _rms_update(mean: Array, var: Array, count: Array, x: Array
                ) -> tuple[Array, Array, Array]:
    """``RunningMeanStd.update`` with the batch x (B, ...) (Chan et al.'s parallel
    update, population variance)."""
    b_mean, b_var, b_n = x.mean(axis=0), x.var(axis=0), jnp.asarray(x.shape[0], jnp.float32)
    delta = b_mean - mean
    tot = count + b_n
    new_mean = mean + delta * b_n / tot
    m2 = var * count + b_var * b_n + delta ** 2 * count * b_n / tot
    return new_mean, m2 / tot, tot


def actor_actions(params: Params, norm: ObsNorm, obs: Array) -> Array:
    """The deterministic actions a in [-1, 1] (...,) for env observations (..., D)."""
    return jnp.clip(_mlp(params["actor"], norm(obs))[..., 0], -1.0, 1.0)


class _Agent:
    """The variant's action convention and reward on one platoon's observations (N, D)."""

    def __init__(self, pc: PPOConfig, tables: JaxLawTables) -> None:
        self.structured = pc.variant == "structured"
        self.bound = pc.bound()
        self.scale = float(pc.residual_scale)
        self.tables = tables

    def inputs(self, obs: Array, a: Array) -> Array:
        """Physical inputs (..., N) [m/s^2] for obs (..., N, D) and actions (..., N)."""
        a = jnp.clip(a, -1.0, 1.0)
        if not self.structured:
            return self.bound * a
        u = lq_hold_inputs(self.tables, obs) + self.scale * a
        return jnp.clip(u, -self.bound, self.bound)

    def potential(self, obs: Array) -> Array:
        if not self.structured:
            return jnp.zeros(obs.shape[:-1], obs.dtype)
        return lq_potential(self.tables, obs, jnp.arange(obs.shape[-2]))


# ---------------------------------------------------------------------- training
class Transition(NamedTuple):
    z: Array  # (T, E, N, D) normalised observations (as the actor saw them)
    action: Array  # (T, E, N) the sampled (unclipped) actions
    reward: Array  # (T, E, N) shaped, normalised (what GAE sees)
    raw_reward: Array  # (T, E, N) shaped
    done: Array  # (T, E) the step ended the episode


class TrainOutput(NamedTuple):
    """What :func:`train` returns (numpy arrays; ``history`` one row per evaluation)."""

    config: PPOConfig
    params: Params  # the final parameters
    best_params: Params  # the best actor of the evaluations
    obs_norm: ObsNorm  # the final normaliser
    best_norm: ObsNorm  # the best actor's
    history: list[dict[str, Any]]  # timesteps, wall_s, J_mean, gap
    losses: np.ndarray  # (U, 3) per update: policy loss, value loss, mean rollout return
    nash_J: float  # nash_discrete's mean per-vehicle J on the eval starts
    seconds: float  # wall time of the whole run, compile included


def nash_tables(config: PlatoonConfig, seeds: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Starts (P, N+1, 3) of the numpy env's ``seeds`` and ``nash_discrete``'s input
    tables (P, K, N+1) [m/s^2] from them (its ``predicted_inputs``, the plan it sends).
    :func:`platoon_env.jax.episodes.baseline_tables` without its import of SB3."""
    from platoon_env.baselines import make_baseline
    from platoon_env.envs.parallel import PlatoonParallelEnv

    policy: Any = make_baseline("nash_discrete", config)
    env = PlatoonParallelEnv(config)
    x0s: list[np.ndarray] = []
    us: list[np.ndarray] = []
    for s in seeds:
        env.reset(seed=int(s))
        policy.reset(env)
        x0s.append(env.sim_state.x[0].copy())
        us.append(np.asarray(policy.predicted_inputs(), dtype=np.float64))
    return np.stack(x0s), np.stack(us)


def nash_reference(config: PlatoonConfig, seeds: Sequence[int]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`nash_tables`' starts and tables, and the per-vehicle J_i (P, N) of the
    plans run closed in the numpy env from the same seeds (one batched rollout,
    :func:`platoon_env.analysis.rollout.rollout_batch`, each platoon reading its row
    of the table at the step its ``time_to_go`` gives)."""
    from platoon_env.analysis.rollout import rollout_batch

    x0, u = nash_tables(config, seeds)
    K = config.n_steps

    def inputs(obs: np.ndarray) -> np.ndarray:
        k = np.clip(np.rint((1.0 - obs[:, 0, _TTG].astype(float)) * K), 0, K - 1).astype(int)
        return u[np.arange(len(k)), k, 1:]

    return x0, u, np.asarray(rollout_batch(config, inputs, list(seeds)).pi)


def _key(seed: int) -> Array:
    # "rbg": XLA's RngBitGenerator draws the bits (it compiles in a fraction of
    # threefry's time on CPU, and the program draws in many places) while split stays
    # threefry: JAX documents "unsafe_rbg"'s cheap split as not promising independent
    # streams, and the program splits once per env step for the exploration noise.
    return jax.random.key(seed, impl="rbg")


def _eval_setup(pc: PPOConfig) -> tuple[PlatoonJaxEnv, Array, float]:
    """The evaluation env (the scenario as evaluated), the starts of the eval seeds
    and nash_discrete's mean per-vehicle J on them. The reference runs in the numpy
    env (:func:`nash_reference`): a JAX table rollout would compile a program of its own
    at every start of a run."""
    cfg = pc.scenario_config()
    env = make_env(cfg)
    x0, _, J = nash_reference(cfg, pc.eval_seeds)
    return env, jnp.asarray(x0, env.dtype), float(J.mean())


def make_train(pc: PPOConfig, progress: Callable[[dict[str, Any]], None] | None = None
               ) -> tuple[Callable[[Array], dict[str, Any]], float]:
    """The jittable training function ``key -> outputs`` of a run and nash_discrete's
    reference J; :func:`train` jits and runs it. ``progress`` is called (from inside
    the program, ``jax.debug.callback``) with each evaluation's row."""
    cfg = pc.training_config()
    env = make_env(cfg)
    static = env.static
    n = static.n_followers
    E, T = int(pc.num_envs), pc.steps_per_update
    U = pc.n_updates
    agent = _Agent(pc, law_tables(cfg, jnp.float32))
    D = int(env.static.obs_dim)
    eval_env, eval_x0, nash_J = _eval_setup(pc)
    eval_scale = float(eval_env.static.action_scale)
    samples = E * n * T
    mb = samples // pc.n_minibatches

    def eval_policy(p: tuple[Params, ObsNorm], obs: Array) -> Array:
        return agent.inputs(obs, actor_actions(p[0], p[1], obs)) / eval_scale

    dtype = env.dtype

    def lr(count: Array) -> Array:
        if pc.lr_schedule == "constant":
            return jnp.asarray(pc.learning_rate)
        # SB3's progress_remaining: 1 - timesteps collected so far / total, read after
        # the update's rollout (so the first update already runs at 1 - 1/U)
        j = count // (pc.n_epochs * pc.n_minibatches) + 1
        frac = jnp.maximum(1.0 - j * pc.timesteps_per_update / pc.total_timesteps, 0.0)
        return pc.learning_rate * frac

    tx = optax.chain(optax.clip_by_global_norm(pc.max_grad_norm),
                     optax.adam(learning_rate=lr, eps=1e-5))

    def reset_one(key: Array) -> EnvState:
        return env.reset(key)[1]

    def env_step(st: EnvState, obs: Array, a: Array, key: Array, st_re: EnvState
                 ) -> tuple[EnvState, Array, Array, Array]:
        """One platoon: (next state, next obs, shaped reward (N,), done); at the end of
        an episode the next state is ``st_re``."""
        u = agent.inputs(obs, a)
        draws = jinfo.key_draws(static, key, dtype)
        new, r = env.transition(st, u / static.action_scale, draws)
        obs_new = env.observations_of(new)
        phi_new = jnp.where(new.done, 0.0, agent.potential(obs_new))
        r = r.astype(jnp.float32) + phi_new - agent.potential(obs)
        done = new.done
        new = jax.tree.map(lambda a_, b_: jnp.where(done, a_, b_), st_re, new)
        return new, jnp.where(done, env.observations_of(st_re), obs_new), r, done

    def normalise_obs(nz: RunningNorm, obs: Array) -> tuple[RunningNorm, Array]:
        """VecNormalize: the statistics take the returned observations (the next
        episode's first at an end) and then normalise them."""
        if pc.norm_obs:
            m, v, c = _rms_update(nz.obs_mean, nz.obs_var, nz.obs_count,
                                  obs.reshape(-1, obs.shape[-1]))
            nz = nz._replace(obs_mean=m, obs_var=v, obs_count=c)
        return nz, nz.obs_norm(pc.norm_obs)(obs)

    def normalise_reward(nz: RunningNorm, reward: Array, done: Array
                         ) -> tuple[RunningNorm, Array]:
        """VecNormalize: rewards (E, N) divided by the running std of the forward
        discounted return, then clipped; the return restarts at an episode's end."""
        if not pc.norm_reward:
            return nz, reward
        ret = nz.ret * pc.gamma + reward
        m, v, c = _rms_update(nz.ret_mean, nz.ret_var, nz.ret_count, ret.reshape(-1))
        r = jnp.clip(reward / jnp.sqrt(v + _OBS_EPS), -_REW_CLIP, _REW_CLIP)
        return nz._replace(ret_mean=m, ret_var=v, ret_count=c,
                           ret=jnp.where(done[:, None], 0.0, ret)), r

    def rollout_phase(params: Params, nz: RunningNorm, st: EnvState, key: Array
                      ) -> tuple[EnvState, RunningNorm, Array, Transition]:
        """T steps of the E platoons. Platoons whose episode has ended start from one
        start drawn for this rollout; one that ends twice within a rollout (only with
        rollout_len > K or terminate_on_collision) restarts from the same start.
        Transitions hold the observations normalised as they were returned (SB3's
        rollout buffer) and the normalised rewards."""
        k_re, key = jax.random.split(key)
        re = jax.vmap(reset_one)(jax.random.split(k_re, 2 * E))
        fresh = jax.tree.map(lambda x: x[:E], re)
        st_re = jax.tree.map(lambda x: x[E:], re)
        started = st.done
        st = jax.tree.map(lambda a_, b_: jnp.where(
            st.done.reshape((E,) + (1,) * (a_.ndim - 1)), a_, b_), fresh, st)
        obs = jax.vmap(env.observations_of)(st)
        # the first rollout's starts enter the statistics (VecNormalize.reset); later
        # starts were counted when the step that ended the episode returned them
        nz_reset, z_reset = normalise_obs(nz, obs)
        nz = jax.tree.map(lambda a_, b_: jnp.where(started.all(), a_, b_), nz_reset, nz)
        z = nz.obs_norm(pc.norm_obs)(obs)
        z = jnp.where(started.all(), z_reset, z)
        log_std = params["log_std"][0]

        def body(c: tuple[EnvState, Array, Array, RunningNorm, Array], _: Any
                 ) -> tuple[tuple[EnvState, Array, Array, RunningNorm, Array], Transition]:
            st, obs, z, nz, key = c
            key, k_a, k_e = jax.random.split(key, 3)
            mean = _mlp(params["actor"], z)[..., 0]
            a = mean + jnp.exp(log_std) * jax.random.normal(k_a, mean.shape)
            st2, obs2, r, done = jax.vmap(env_step)(st, obs, a, jax.random.split(k_e, E),
                                                    st_re)
            nz, z2 = normalise_obs(nz, obs2)
            nz, r_n = normalise_reward(nz, r, done)
            return (st2, obs2, z2, nz, key), Transition(z, a, r_n, r, done)

        (st, _, z_last, nz, _), traj = jax.lax.scan(body, (st, obs, z, nz, key), None,
                                                    length=T)
        return st, nz, z_last, traj


    def gae(reward: Array, value: Array, done: Array, last_value: Array
            ) -> tuple[Array, Array]:
        def body(c: tuple[Array, Array], t: tuple[Array, Array, Array]
                 ) -> tuple[tuple[Array, Array], Array]:
            adv, next_v = c
            r, v, d = t
            nd = 1.0 - d[:, None].astype(jnp.float32)
            delta = r + pc.gamma * next_v * nd - v
            adv = delta + pc.gamma * pc.gae_lambda * nd * adv
            return (adv, v), adv

        _, adv = jax.lax.scan(body, (jnp.zeros_like(last_value), last_value),
                              (reward, value, done), reverse=True)
        return adv, adv + value

    def loss_fn(params: Params, batch: tuple[Array, ...]) -> tuple[Array, tuple[Array, Array]]:
        z, a, logp_old, adv, ret = batch
        mean, log_std = _mlp(params["actor"], z)[..., 0], params["log_std"][0]
        logp = _log_prob(a, mean, log_std)
        ratio = jnp.exp(logp - logp_old)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - pc.clip_eps, 1 + pc.clip_eps) * adv)
        vf = jnp.mean((ret - _mlp(params["critic"], z)[..., 0]) ** 2)
        entropy = log_std + 0.5 * math.log(2 * math.pi * math.e)
        total = pg.mean() + pc.vf_coef * vf - pc.ent_coef * entropy
        return total, (pg.mean(), vf)

    def evaluate(params: Params, norm: ObsNorm) -> Array:
        # the keys are split inside the program: an eager split compiles one of its own
        eval_keys = jax.random.split(_key(1), len(pc.eval_seeds))
        res = rollout(eval_env, eval_policy, eval_keys, policy_params=(params, norm),
                      initial_states=eval_x0)
        return jnp.mean(res.pi)

    def report(i: Array, J: Array, evaluated: Array) -> None:
        if progress is not None and bool(evaluated):
            progress({"timesteps": int(i) * pc.timesteps_per_update,
                      "J_mean": float(J), "gap": float(J) / nash_J - 1.0})

    def train_update(c: Carry, i: Array) -> tuple[Carry, Array]:
        params, opt, nz, st, key = c[:5]
        key, k_roll, k_perm = jax.random.split(key, 3)
        st, nz, z_last, traj = rollout_phase(params, nz, st, k_roll)
        z = traj.z
        mean = _mlp(params["actor"], z)[..., 0]
        logp = _log_prob(traj.action, mean, params["log_std"][0])
        value = _mlp(params["critic"], z)[..., 0]
        last_v = _mlp(params["critic"], z_last)[..., 0]
        adv, ret = gae(traj.reward, value, traj.done, last_v)
        flat = (z.reshape(samples, D), traj.action.reshape(samples),
                logp.reshape(samples), adv.reshape(samples), ret.reshape(samples))

        def epoch(c: tuple[Params, Any], k: Array) -> tuple[tuple[Params, Any], Array]:
            perm = jax.random.permutation(k, samples)
            batches = jax.tree.map(
                lambda x: x[perm].reshape(pc.n_minibatches, mb, *x.shape[1:]), flat)

            def step(c: tuple[Params, Any], b: tuple[Array, ...]
                     ) -> tuple[tuple[Params, Any], Array]:
                params, opt = c
                (_, (pg, vf)), g = jax.value_and_grad(loss_fn, has_aux=True)(params, b)
                upd, opt = tx.update(g, opt, params)
                return (optax.apply_updates(params, upd), opt), jnp.stack([pg, vf])

            c, l_ = jax.lax.scan(step, c, batches)
            return c, l_.mean(axis=0)

        (params, opt), l_ = jax.lax.scan(epoch, (params, opt),
                                         jax.random.split(k_perm, pc.n_epochs))
        ep_ret = traj.raw_reward.sum(axis=0).mean()  # the mean shaped return of a rollout
        return (params, opt, nz, st, key, *c[5:]), jnp.concatenate(
            [l_.mean(axis=0), ep_ret[None]])

    def train_fn(key: Array) -> dict[str, Any]:
        k_init, key = jax.random.split(key)
        params = init_params(k_init, D, pc.hidden, pc.log_std_init)
        opt = tx.init(params)
        f32 = jnp.float32
        nz = RunningNorm(jnp.zeros(D, f32), jnp.ones(D, f32), jnp.asarray(1e-4, f32),
                         jnp.asarray(1.0, f32), jnp.asarray(0.0, f32), jnp.asarray(1e-4, f32),
                         jnp.zeros((E, n), f32))
        # a finished episode: the first rollout starts every platoon afresh
        st = jax.vmap(lambda _: env.reset_to(env.params.x0)._replace(
            done=jnp.asarray(True)))(jnp.arange(E))
        every = pc.eval_every if pc.eval_every > 0 else U

        def it(c: Carry, i: Array) -> tuple[Carry, tuple[Array, Array]]:
            params, nz, best, best_norm, best_J = c[0], c[2], c[5], c[6], c[7]
            norm = nz.obs_norm(pc.norm_obs)
            evaluated = (i % every == 0) | (i == U)
            J = jax.lax.cond(evaluated, lambda: evaluate(params, norm),
                             lambda: jnp.asarray(jnp.inf, jnp.float32))
            if progress is not None:
                jax.debug.callback(report, i, J, evaluated, ordered=True)
            better = J < best_J
            best = jax.tree.map(lambda b, p: jnp.where(better, p, b), best, params)
            best_norm = jax.tree.map(lambda b, p: jnp.where(better, p, b), best_norm, norm)
            c = (*c[:5], best, best_norm, jnp.minimum(J, best_J))
            c, losses = jax.lax.cond(i < U, lambda: train_update(c, i),
                                     lambda: (c, jnp.zeros(3, jnp.float32)))
            return c, (losses, J)

        init: Carry = (params, opt, nz, st, key, params, nz.obs_norm(pc.norm_obs),
                       jnp.asarray(jnp.inf, jnp.float32))
        scanned: Any = jax.lax.scan(it, init, jnp.arange(U + 1))
        c, (losses, Js) = scanned
        return {"params": c[0], "best_params": c[5], "best_norm": c[6],
                "norm": c[2].obs_norm(pc.norm_obs), "best_J": c[7], "Js": Js,
                "losses": losses[:-1]}


    return train_fn, nash_J


Carry = tuple[Any, ...]


def _log_prob(a: Array, mean: Array, log_std: Array) -> Array:
    return (-0.5 * ((a - mean) / jnp.exp(log_std)) ** 2 - log_std
            - 0.5 * math.log(2 * math.pi))


def train(pc: PPOConfig | None = None, progress: Callable[[dict[str, Any]], None] | None = None
          ) -> TrainOutput:
    """Run a training: one compiled program (module docstring).

    Args:
        pc: the run's settings (default :class:`PPOConfig`()).
        progress: called with each evaluation's row (``timesteps``, ``wall_s`` since
            this call, compile included, ``J_mean``, ``gap`` to nash_discrete), as it
            happens.
    """
    pc = pc or PPOConfig()
    t0 = time.perf_counter()

    def stamp(row: dict[str, Any]) -> None:
        row["wall_s"] = time.perf_counter() - t0
        rows.append(row)
        if progress is not None:
            progress(row)

    rows: list[dict[str, Any]] = []
    fn, nash_J = make_train(pc, stamp)
    out = jax.jit(fn)(_key(pc.seed))
    out = jax.tree.map(np.asarray, out)
    seconds = time.perf_counter() - t0
    return TrainOutput(pc, out["params"], out["best_params"], ObsNorm(*out["norm"]),
                       ObsNorm(*out["best_norm"]), rows, np.asarray(out["losses"]), nash_J,
                       seconds)


# ---------------------------------------------------------------------- export
def write_actor(path: str | os.PathLike[str], layers: Sequence[Mapping[str, Any]],
                norm: ObsNorm, meta: Mapping[str, Any], *, exporter: str,
                info: Mapping[str, Any] | None = None) -> Path:
    """Write a tanh MLP actor (``layers`` of {"w", "b"}, the last one linear, its output
    a in [-1, 1]) and its fixed normaliser as a numpy export ``<stem>.npz``
    (:func:`platoon_env.rl.numpy_actor.write_export`); ``meta`` is the bundle JSON (the
    agent spec, the config, the trainer's settings), to which the format version, the
    name and the normaliser are added."""
    from platoon_env.rl.numpy_actor import MLPActor, write_export

    acts = ["tanh"] * (len(layers) - 1) + ["identity"]
    out = int(np.shape(layers[-1]["b"])[0])
    actor = MLPActor([np.asarray(lay["w"]).T for lay in layers],
                     [np.asarray(lay["b"]) for lay in layers], acts,
                     np.full(out, -1.0, np.float32), np.full(out, 1.0, np.float32))
    p = Path(path)
    if p.suffix != ".npz":
        p = p.with_name(p.name + ".npz")
    bundle = {
        "format_version": 2,
        "algo": meta.get("algo", "PPO"),
        "trainer": meta.get("trainer", exporter),
        "name": p.stem,
    }
    obs_norm = {"mean": np.asarray(norm.mean, np.float64).tolist(),
                "var": np.asarray(norm.var, np.float64).tolist(),
                "clip": _OBS_CLIP, "epsilon": _OBS_EPS}
    for k, v in meta.items():  # the normaliser right after the agent spec, as it reads
        if k not in ("algo", "trainer"):
            bundle[k] = v
        if k == "agent":
            bundle["obs_norm"] = obs_norm
    bundle.setdefault("obs_norm", obs_norm)
    return write_export(p, actor, bundle, source_sha256="",
                        info={"exporter": exporter, "jax": jax.__version__, **dict(info or {})})


def export(out: TrainOutput, path: str | os.PathLike[str], *, best: bool = True,
           extra: Mapping[str, Any] | None = None) -> Path:
    """Write the actor (the best of the evaluations, or the final one) as a numpy
    export ``<stem>.npz`` (:func:`write_actor`), with the bundle JSON a numpy agent needs
    (agent spec, observation normaliser, config)."""
    pc = out.config
    params = out.best_params if best else out.params
    norm = out.best_norm if best else out.obs_norm
    meta = {
        "algo": "PPO",
        "trainer": "platoon_env.jax.ppo",
        "action_bound": pc.bound(),
        "agent": pc.agent_spec().to_dict(),
        "config": json.loads(json.dumps(pc.scenario_config().to_dict(), default=_jsonable)),
        "train_config": pc.to_dict(),
        **dict(extra or {}),
    }
    return write_actor(path, params["actor"], norm, meta, exporter="platoon_env.jax.ppo",
                       info={"weights": "best" if best else "final"})


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
