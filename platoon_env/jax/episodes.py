"""Batched, jitted episodes in the JAX env: open-loop input tables (the open-loop
baselines' plans, e.g. ``nash_discrete``) and JAX policies ``(policy_params, obs) ->
actions``, for a batch of keys under ``vmap``.

:func:`rollout` returns per-vehicle PIs, returns and (optionally) the trajectories and
inputs as arrays, in the layout of :class:`platoon_env.analysis.rollout.Rollout` with a
leading batch axis, so that the numpy best response and NashConv
(:func:`platoon_env.analysis.best_response.best_response`) take them as they are.
:func:`baseline_tables` gives an open-loop baseline's input tables and starts, from
:func:`platoon_env.rl.br_vec_env.baseline_pool` (the numpy side's own).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from platoon_env.core.config import PlatoonConfig
from platoon_env.jax import imperfect as jinfo
from platoon_env.jax.env import EnvState, PlatoonJaxEnv, pi_of
from platoon_env.jax.params import EnvParams

__all__ = ["JaxPolicy", "RolloutResult", "baseline_tables", "rollout"]

Array = jax.Array
#: a JAX policy: (policy_params, observations (N, D) float32) -> actions (N,) in the
#: config's action convention
JaxPolicy = Callable[[Any, Array], Array]


class RolloutResult(NamedTuple):
    """B episodes (leading axis B); trajectories only with ``trajectories=True``."""

    pi: Array  # (B, N) J_i at the episode's end (the env's final info["pi"])
    returns: Array  # (B, N) undiscounted sum of the rewards
    collided: Array  # (B, N) bool
    min_gap: Array  # (B, N) [m]
    steps: Array  # (B,) steps taken (K unless terminated on a collision)
    x: Array | None  # (B, K+1, N+1, 3) states, leader first (frozen after the end)
    u: Array | None  # (B, K, N+1) applied inputs, leader first


def baseline_tables(config: PlatoonConfig, baseline: Any, seeds: Sequence[int]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Starts (P, N+1, 3) and input tables (P, K, N+1) [m/s^2], leader first, of a
    baseline (a policy or a factory config -> policy) for the numpy env's ``seeds``:
    an open-loop plan's ``predicted_inputs``, else the inputs of its numpy rollout
    (:func:`platoon_env.rl.br_vec_env.baseline_pool`)."""
    from platoon_env.rl.br_vec_env import baseline_pool

    x0, u = baseline_pool(config, baseline, seeds)
    return x0, u


def _episode(env: PlatoonJaxEnv, policy: JaxPolicy | None, precise: bool,
             trajectories: bool, key: Array, x0: Array | None, table: Array | None,
             policy_params: Any, params: EnvParams) -> RolloutResult:
    s = env.static
    K, n = s.n_steps, s.n_followers
    k_reset, k_steps = jax.random.split(key)
    _, st = env.reset(k_reset, params, initial_state=x0)
    dtype = st.x.dtype

    def actions(st: EnvState, row: Array | None) -> Array:
        if row is None:
            assert policy is not None
            return jnp.asarray(policy(policy_params, env.observations_of(st, params)))
        a = row[-n:] / s.action_scale  # a baseline's to_actions: u / scale
        return a if precise else a.astype(jnp.float32)

    def body(carry: tuple[EnvState, Array], inp: tuple[Array, Array | None]
             ) -> tuple[tuple[EnvState, Array], tuple[Array, Array]]:
        st, ret = carry
        k_step, row = inp
        draws = jinfo.key_draws(s, k_step, dtype)
        new, r = env.transition(st, actions(st, row), draws, params)
        # an ended episode (terminate_on_collision) stays as it ended
        new = jax.tree.map(lambda o, nw: jnp.where(st.done, o, nw), st, new)
        ret = ret + jnp.where(st.done, 0.0, r)
        return (new, ret), (new.x, new.u_prev)

    inputs = (jax.random.split(k_steps, K), table)
    (st, ret), (xs, us) = jax.lax.scan(body, (st, jnp.zeros(n, dtype)), inputs, length=K)
    x0_ = env.reset(k_reset, params, initial_state=x0)[1].x
    return RolloutResult(
        pi=pi_of(st), returns=ret, collided=st.collided, min_gap=st.min_gap, steps=st.k,
        x=jnp.concatenate([x0_[None], xs]) if trajectories else None,
        u=us if trajectories else None,
    )


@functools.lru_cache(maxsize=64)
def _compiled(env: PlatoonJaxEnv, policy: JaxPolicy | None, precise: bool,
              trajectories: bool, batched_x0: bool, batched_table: int | None,
              batched_params: bool) -> Callable[..., RolloutResult]:
    run = functools.partial(_episode, env, policy, precise, trajectories)
    axes = (0, 0 if batched_x0 else None, batched_table, None, 0 if batched_params else None)
    return jax.jit(jax.vmap(run, in_axes=axes))


def rollout(env: PlatoonJaxEnv, policy: JaxPolicy | Any, keys: Array, *,
            policy_params: Any = None, initial_states: Any = None,
            params: EnvParams | None = None, precise: bool = False,
            trajectories: bool = False) -> RolloutResult:
    """One episode per key (``keys`` (B, 2), e.g. ``jax.random.split(key, B)``), jitted
    and vmapped; compiled once per env, policy and layout.

    Args:
        env: the JAX env.
        policy: a :data:`JaxPolicy` (called with ``policy_params`` and the (N, D) float32
            observations), or an input table [m/s^2]: (K, N) or (K, N+1) (leader first,
            as :func:`baseline_tables` gives; the leader's column is ignored: the env
            applies its own), shared by every episode, or (B, K, ...) one per episode. A
            table is sent as a numpy baseline sends it: u / scale in float32 (float64
            with ``precise``), then clipped and scaled by the env.
        initial_states: None (drawn from the keys), or (N+1, 3) / (B, N+1, 3) starts.
        params: the env's params, or a batch of them (leading axis B; :func:`stack_params`).
        trajectories: also return the states and inputs.
    """
    p = env.params if params is None else params
    batched_params = jnp.ndim(p.pa) == 2
    if callable(policy):
        table, fn, t_axis = None, policy, None
    else:
        table = jnp.asarray(policy)
        fn, t_axis = None, (0 if table.ndim == 3 else None)
    x0 = None if initial_states is None else jnp.asarray(initial_states)
    batched_x0 = x0 is not None and x0.ndim == 3
    run = _compiled(env, fn, precise, trajectories, batched_x0, t_axis, batched_params)
    return run(keys, x0, table, policy_params, p)
