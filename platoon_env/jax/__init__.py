"""The JAX backend: the platoon game as a pure, jittable JAX environment (extra ``jax``).

``make_env(config=None, **overrides)`` returns a :class:`PlatoonJaxEnv` with JaxMARL's
``MultiAgentEnv`` interface (``reset(key)``, ``step(key, state, actions)`` with
auto-reset, ``step_env``, ``get_obs``, ``agents``, ``num_agents``,
``observation_space(agent)``, ``action_space(agent)``, ``agent_classes``). The physics
is :func:`platoon_env.core.step.step`, traced; the config's arrays come from
:func:`platoon_env.core.model.model_of` (:mod:`platoon_env.jax.params`), passed as a
pytree so that ``jax.jit`` and ``jax.vmap`` work over keys and over configs.
:mod:`platoon_env.jax.rollout` rolls out input tables (open-loop baselines) and JAX
policies for a batch of seeds. User guide: ``docs/jax.md``.

Precision: JAX computes in float32 unless the caller enables float64 with
``jax.config.update("jax_enable_x64", True)`` before building the env (this package never
sets it). With float64 the env reproduces the numpy env's float64 states, rewards and PIs
to rounding (<= 1e-9 relative). In float32 (the fast default) a state's positions
(tens to hundreds of metres) carry about 1e-7 relative rounding a step, and the errors
y = x_{i-1} - x_i - d (differences of those positions) inherit it in absolute terms: on
``paper_example`` under ``nash_discrete`` the final J_i differ from float64 by a few
1e-6 relative and the observations by a few 1e-5 m (``docs/jax.md`` gives the figures
and the command that measures them).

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
