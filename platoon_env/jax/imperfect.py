"""Imperfect information on JAX arrays: the glue that runs
:mod:`platoon_env.core.information`'s own functions (``init``, ``step``,
``observe_fields``, ``info_columns``, on one platoon; ``vmap`` for batches) on a JAX env.

:func:`info_params` gives those functions a config's constants from the env's
:class:`~platoon_env.jax.params.Static` (sizes, flags, the link indices: compile-time) and
:class:`~platoon_env.jax.params.EnvParams` (sigma, p, the remote spacings, the
free-response table: traced, so one compiled function serves a batch of configs).

The draws are JAX's (:func:`key_draws`: ``jax.random.uniform`` for the losses,
``jax.random.normal`` for the sensor noise, from the step's key), so a JAX env and a
numpy env seeded alike realise different noise; both draw from the same distributions.
:func:`platoon_env.jax.env.PlatoonJaxEnv.transition` takes the draws as an argument, so a
caller can replay the numpy env's own (what the parity tests do).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from platoon_env.core.information import Draws
from platoon_env.jax.params import EnvParams, Static

__all__ = ["JaxInfoParams", "info_params", "key_draws"]

Array = jax.Array


class JaxInfoParams(NamedTuple):
    """A config's information constants as :class:`platoon_env.core.information.InfoParams`
    reads them (:func:`info_params`)."""

    delay: int  # d [steps]
    loss: Array  # () p
    sigma: Array  # (3,) [m, m/s, m/s^2]
    source: np.ndarray  # (N,) int, the remote vehicle of each follower
    remote_spacing: Array  # (N,) D_i [m]
    same_link: np.ndarray  # (N,) bool
    n_links: int
    n_channels: int
    noisy: bool
    lossy: bool
    n_followers: int
    n_steps: int
    horizon: float
    dt: float
    free_coeffs: Array  # (K+1, 3, N+1) c0, c1, c2 of e^{(T-t_k)A_i}

    def free_rows(self, k: Array) -> Array:
        """(..., 3, N+1) the free-response entries at the steps k (...,)."""
        return self.free_coeffs[k]


def info_params(static: Static, params: EnvParams) -> JaxInfoParams:
    """The information constants of a config's two parts."""
    s = static
    return JaxInfoParams(
        delay=s.delay, loss=params.packet_loss, sigma=params.sensor_noise,
        source=np.asarray(s.source, dtype=np.int32), remote_spacing=params.remote_spacing,
        same_link=np.asarray(s.same_link, dtype=bool), n_links=s.n_links,
        n_channels=s.n_channels, noisy=s.noisy, lossy=s.lossy, n_followers=s.n_followers,
        n_steps=s.n_steps, horizon=s.horizon, dt=s.dt, free_coeffs=params.free_coeffs,
    )


def key_draws(static: Static, key: Array, dtype: jnp.dtype) -> Draws:
    """The draws of one platoon's step from ``key``: (N, L) uniforms and (N, 3) standard
    normals (zeros for what the config does not use, so that every step's draws have the
    same structure under ``jit`` and ``scan``)."""
    n, L = static.n_followers, static.n_links
    k_loss, k_noise = jax.random.split(key)
    loss = (jax.random.uniform(k_loss, (n, L), dtype) if static.lossy
            else jnp.zeros((n, L), dtype))
    noise = (jax.random.normal(k_noise, (n, 3), dtype) if static.noisy
             else jnp.zeros((n, 3), dtype))
    return Draws(loss, noise)

