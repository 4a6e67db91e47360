"""Imperfect information on JAX arrays: :mod:`platoon_env.core.information` for one
platoon (``vmap`` for batches), the same equations in the same order, parity-tested
against it on shared draws.

The draws are JAX's (:func:`draw`: ``jax.random.uniform`` for the losses,
``jax.random.normal`` for the sensor noise, from the step's key), so a JAX env and a
numpy env seeded alike realise different noise; both draw from the same distributions.
:func:`platoon_env.jax.env.PlatoonJaxEnv.transition` takes the draws as an argument, so a
caller can replay the numpy env's own (what the parity tests do).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from platoon_env.jax.params import EnvParams, Static

__all__ = ["Draws", "InfoState", "draw", "init", "observe", "step"]

Array = jax.Array


class InfoState(NamedTuple):
    """What one platoon's followers know beyond their own state (as
    :class:`platoon_env.core.information.InfoState`, without the batch axis)."""

    inflight: Array  # (d, N, C) messages sent at steps k-d+1 .. k, oldest first
    received: Array  # (N, C) held message: u_{i-1}, then (topologies) p_j, v_j, a_j, u_j
    sent_at: Array  # (N, L) int, step at which the held message of each link was sent
    lost: Array  # (N, L) bool, the message due on this step was lost
    n_lost: Array  # (N, L) int, messages lost so far this episode
    noise: Array  # (N, 3) sensor noise of the current measurement [m, m/s, m/s^2]


class Draws(NamedTuple):
    """The random numbers of one step (or reset) of one platoon."""

    loss: Array  # (N, L) uniforms in [0, 1): lost if < p
    noise: Array  # (N, 3) standard normals


def draw(static: Static, key: Array, dtype: jnp.dtype) -> Draws:
    """The draws of a step from ``key`` (zeros for what the config does not use)."""
    n, L = static.n_followers, static.n_links
    k_loss, k_noise = jax.random.split(key)
    loss = (jax.random.uniform(k_loss, (n, L), dtype) if static.lossy
            else jnp.zeros((n, L), dtype))
    noise = (jax.random.normal(k_noise, (n, 3), dtype) if static.noisy
             else jnp.zeros((n, 3), dtype))
    return Draws(loss, noise)


def _messages(static: Static, x: Array, u_prev: Array) -> Array:
    """(N, C): the message each follower listens to, as sent now."""
    m = u_prev[:-1, None]
    if static.n_channels > 1:
        src = jnp.asarray(static.source)
        m = jnp.concatenate([m, x[src, :], u_prev[src, None]], axis=-1)
    return m


def _noise(static: Static, params: EnvParams, draws: Draws) -> Array:
    if not static.noisy:
        return jnp.zeros_like(draws.noise)
    return draws.noise * params.sensor_noise


def init(static: Static, params: EnvParams, x: Array, draws: Draws) -> InfoState:
    """The information state at a reset from the start x (N+1, 3)."""
    n, L = static.n_followers, static.n_links
    m0 = _messages(static, x, jnp.zeros(x.shape[0], x.dtype))
    zeros = jnp.zeros((n, L), jnp.int32)
    return InfoState(
        inflight=jnp.repeat(m0[None], static.delay, axis=0),  # placeholders, never delivered
        received=m0, sent_at=zeros, lost=jnp.zeros((n, L), bool), n_lost=zeros,
        noise=_noise(static, params, draws),
    )


def step(static: Static, params: EnvParams, info: InfoState, x: Array, u_prev: Array,
         k: Array, draws: Draws) -> InfoState:
    """The information state after a step to the state x (N+1, 3) at step k, the inputs
    of that step being u_prev (N+1,)."""
    n, L, d = static.n_followers, static.n_links, static.delay
    m = _messages(static, x, u_prev)
    if d == 0:
        arrival, inflight = m, info.inflight
    else:
        arrival = info.inflight[0]
        inflight = jnp.concatenate([info.inflight[1:], m[None]], axis=0)
    sent = k - d  # when the arriving message was sent
    due = jnp.broadcast_to(sent >= 1, (n, L))
    if static.lossy:
        lost = draws.loss < params.packet_loss
        if L > 1:  # vehicle 1's two links are one reception
            lost = lost.at[:, 1].set(jnp.where(jnp.asarray(static.same_link), lost[:, 0],
                                               lost[:, 1]))
        lost = lost & due
    else:
        lost = jnp.zeros((n, L), bool)
    got = due & ~lost
    link_of_channel = jnp.asarray([0] + [1] * (static.n_channels - 1))
    received = jnp.where(got[:, link_of_channel], arrival, info.received)
    sent_at = jnp.where(got, sent.astype(info.sent_at.dtype), info.sent_at)
    return InfoState(inflight, received, sent_at, lost,
                     info.n_lost + lost.astype(info.n_lost.dtype),
                     _noise(static, params, draws))


def observe(static: Static, params: EnvParams, x: Array, k: Array, info: InfoState,
            F: Array) -> Array:
    """The observation fields (N, D) from the perfect-information fields F (N, 12):
    noise on the measured fields and those derived from them, the received predecessor
    input, the topology's fields appended (:func:`platoon_env.core.information.observe_into`)."""
    if static.noisy:
        K = static.n_steps
        n_p, n_v, n_a = info.noise[:, 0], info.noise[:, 1], info.noise[:, 2]
        kk = jnp.minimum(k, K)
        s = jnp.where(kk >= K, 0.0, static.horizon - static.dt * kk).astype(F.dtype)
        c = params.free_coeffs[kk][:, :-1]  # (3, N): e^{sA} entries of vehicles 0..N-1
        F = F.at[:, 0].add(n_p)
        F = F.at[:, 1].add(n_v)
        F = F.at[:, 2].add(n_a)
        F = F.at[:, 3].add(n_p + s * n_v + c[0] * n_a)
        F = F.at[:, 4].add(n_v + c[1] * n_a)
        F = F.at[:, 5].add(c[2] * n_a)
        F = F.at[:, 6].add(n_p)
    r = info.received
    F = F.at[:, 8].set(r[:, 0])
    if static.n_links > 1:
        xi = x[1:, :]
        extra = jnp.stack([r[:, 1] - xi[:, 0] - params.remote_spacing, r[:, 2] - xi[:, 1],
                           r[:, 3] - xi[:, 2], r[:, 4]], axis=-1)
        F = jnp.concatenate([F, extra], axis=-1)
    return F


def info_columns(info: InfoState, k: Array) -> dict[str, Array]:
    """The per-follower info arrays of :func:`platoon_env.core.information.info_columns`."""
    return {
        "sensor_noise": info.noise, "v2v_received": info.received,
        "v2v_age": k - info.sent_at, "v2v_lost": info.lost, "v2v_lost_total": info.n_lost,
    }
