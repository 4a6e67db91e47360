"""The JAX backend: the platoon game as a pure, jittable JAX environment (extra ``jax``).

``make_env(config=None, **overrides)`` returns a :class:`PlatoonJaxEnv` with JaxMARL's
``MultiAgentEnv`` interface (``reset(key)``, ``step(key, state, actions)`` with
auto-reset, ``step_env``, ``get_obs``, ``agents``, ``num_agents``,
``observation_space(agent)``, ``action_space(agent)``, ``agent_classes``). The physics
is :func:`platoon_env.core.step.step`, traced; the config's arrays come from
:func:`platoon_env.core.model.model_of` (:mod:`platoon_env.jax.params`), passed as a
pytree so that ``jax.jit`` and ``jax.vmap`` work over keys and over configs.
:mod:`platoon_env.jax.episodes` rolls out input tables (open-loop baselines) and JAX
policies for a batch of seeds. User guide: ``docs/jax.md``.

Precision: JAX computes in float32 unless the caller enables float64 with
``jax.config.update("jax_enable_x64", True)`` before building the env (this package never
sets it). With float64 the env reproduces the numpy env's float64 states, rewards and PIs
to rounding (<= 1e-9 relative). In float32 (the fast default) the positions (tens of
metres) carry about 1e-7 relative rounding a step, and the gaps and errors
y = x_{i-1} - x_i - d (differences of positions) inherit it in absolute terms: on
``paper_random`` under ``nash_discrete`` (8 seeds, K = 100 steps) the states differ from
float64 by up to about 1e-4 m and the final J_i by up to about 1e-4 relative
(``docs/jax.md``). Enable float64 for evaluation against the numpy env's figures; float32
is accurate enough to train on.

Seeds: a JAX key and a numpy seed draw different starts and noise; the distributions
are the same (the tests compare their statistics).
"""

from platoon_env.jax.env import INFO_KEYS, Box, EnvState, PlatoonJaxEnv, make_env, pi_of
from platoon_env.jax.params import EnvParams, Static, make_params, stack_params, static_of

__all__ = [
    "INFO_KEYS",
    "Box",
    "EnvParams",
    "EnvState",
    "PlatoonJaxEnv",
    "Static",
    "make_env",
    "make_params",
    "pi_of",
    "stack_params",
    "static_of",
]
