"""platoon_env.jax.episodes: the jitted rollout of nash_discrete's input tables gives the
numpy rollout's PIs (float64, same starts), and NashConv from the handed-back arrays
with the numpy best response is the numpy path's; a JAX policy function rolls out too."""

from __future__ import annotations

import numpy as np
import pytest

jax = pytest.importorskip("jax")

import jax.numpy as jnp  # noqa: E402

from platoon_env.analysis.best_response import best_response  # noqa: E402
from platoon_env.analysis.nashconv import game_config, nash_conv  # noqa: E402
from platoon_env.analysis.rollout import rollout as np_rollout  # noqa: E402
from platoon_env.core.scenarios import paper_random  # noqa: E402
from platoon_env.zoo import as_factory  # noqa: E402

SEEDS = (0, 1, 2)


@pytest.fixture(autouse=True, scope="module")
def _x64():  # type: ignore[no-untyped-def]
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)


def test_nash_discrete_table_and_nashconv_match_numpy() -> None:
    from platoon_env.jax import make_env
    from platoon_env.jax.episodes import baseline_tables, rollout

    cfg = game_config(paper_random())
    factory = as_factory("nash_discrete")
    x0, u = baseline_tables(cfg, factory, SEEDS)
    env = make_env(cfg)
    res = rollout(env, jnp.asarray(u), jax.random.split(jax.random.PRNGKey(0), len(SEEDS)),
                  initial_states=jnp.asarray(x0), trajectories=True)
    want = np.stack([np_rollout(cfg, factory(cfg), s).pi for s in SEEDS])
    np.testing.assert_allclose(np.asarray(res.pi), want, rtol=1e-9)
    assert res.x is not None and res.u is not None
    nc = nash_conv(cfg, factory(cfg), SEEDS)
    br = [best_response(cfg, np.asarray(res.x[b, 0]), np.asarray(res.u[b]),
                        x=np.asarray(res.x[b])).pi for b in range(len(SEEDS))]
    np.testing.assert_allclose(np.asarray(res.pi), nc.pi_policy, rtol=1e-9)
    np.testing.assert_allclose(np.stack(br), nc.pi_br, rtol=1e-9)


def test_a_jax_policy_rolls_out_for_a_batch_of_keys() -> None:
    """A linear feedback law as a JAX function: one jitted call, B episodes, PIs that
    equal the sum of minus the rewards in terminal reward mode."""
    from platoon_env.jax import make_env
    from platoon_env.jax.episodes import rollout

    env = make_env(paper_random(action_scale="normalized", u_max=6.0))

    def policy(w: jnp.ndarray, obs: jnp.ndarray) -> jnp.ndarray:
        return jnp.tanh(obs[:, :3] @ w)

    res = rollout(env, policy, jax.random.split(jax.random.PRNGKey(0), 64),
                  policy_params=jnp.array([0.5, 0.8, 0.1]))
    assert res.pi.shape == (64, 4)
    np.testing.assert_allclose(np.asarray(res.returns), -np.asarray(res.pi), rtol=1e-9)
    assert np.all(np.asarray(res.steps) == env.static.n_steps)
