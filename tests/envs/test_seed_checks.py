"""Seeds are checked as ``gymnasium.utils.seeding.np_random`` checks them, by every API
that takes one, before anything changes: ``None`` or an int >= 0 (numpy ints too)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env.core.scenarios import make_config
from platoon_env.envs.batch import PlatoonBatch, check_seed
from platoon_env.envs.centralized import CentralizedPlatoonEnv
from platoon_env.envs.parallel import PlatoonParallelEnv
from platoon_env.envs.vector import PlatoonVectorEnv

BAD = [(-1, ValueError), (1.5, TypeError), ("abc", TypeError), (True, TypeError),
       (np.float64(2.0), TypeError), ([1], TypeError)]


@pytest.mark.parametrize(("seed", "error"), BAD)
def test_check_seed_refuses_naming_the_seed(seed, error):
    with pytest.raises(error, match=r"seed must be None or an integer >= 0, got "):
        check_seed(seed)


def test_check_seed_takes_none_ints_and_numpy_ints():
    assert check_seed(None) is None
    assert check_seed(0) == 0
    out = check_seed(np.int64(7))
    assert out == 7 and type(out) is int


@pytest.mark.parametrize(("seed", "error"), BAD[:4])
def test_parallel_env_refuses_a_bad_seed_and_keeps_its_state(seed, error):
    env = PlatoonParallelEnv()
    obs, _ = env.reset(seed=3)
    rng_state = env.np_random.bit_generator.state
    with pytest.raises(error, match="seed"):
        env.reset(seed=seed)
    assert env.np_random.bit_generator.state == rng_state
    for a in obs:
        np.testing.assert_array_equal(env.observe()[a], obs[a])


def test_parallel_env_takes_a_numpy_seed_as_the_int():
    a, b = PlatoonParallelEnv(init_noise=(1.0, 0.1, 0.0)), PlatoonParallelEnv(
        init_noise=(1.0, 0.1, 0.0))
    oa, _ = a.reset(seed=np.int64(5))
    ob, _ = b.reset(seed=5)
    for k in oa:
        np.testing.assert_array_equal(oa[k], ob[k])


@pytest.mark.parametrize(("seed", "error"), BAD[:4])
def test_vector_env_refuses_a_bad_seed_before_anything_changes(seed, error):
    envs = PlatoonVectorEnv(num_envs=3)
    obs, _ = envs.reset(seed=1)
    rng_state = envs.np_random.bit_generator.state
    rngs = [r.bit_generator.state for r in envs.batch.rngs]
    with pytest.raises(error, match="seed"):
        envs.reset(seed=seed)
    assert envs.np_random.bit_generator.state == rng_state
    assert [r.bit_generator.state for r in envs.batch.rngs] == rngs
    np.testing.assert_array_equal(envs.batch.observe().reshape(3, -1), obs)


def test_vector_env_refuses_a_bad_entry_of_a_seed_list_naming_the_platoon():
    envs = PlatoonVectorEnv(num_envs=3)
    envs.reset(seed=1)
    rngs = [r.bit_generator.state for r in envs.batch.rngs]
    with pytest.raises(ValueError, match="seed of platoon 2 must be"):
        envs.reset(seed=[4, None, -2])
    with pytest.raises(TypeError, match="seed of platoon 1 must be"):
        envs.reset(seed=[4, 1.5, 2])
    assert [r.bit_generator.state for r in envs.batch.rngs] == rngs


def test_batch_seed_checks_every_seed_before_changing_a_generator():
    batch = PlatoonBatch(make_config("paper_random"), 3)
    rows = np.arange(3)
    batch.seed(10, rows)
    before = [r.bit_generator.state for r in batch.rngs]
    with pytest.raises(ValueError, match="seed of platoon 2"):
        batch.seed([1, 2, -3], rows)
    with pytest.raises(ValueError, match="seed must be None or an integer >= 0, got -1"):
        batch.seed(-1, rows)
    assert [r.bit_generator.state for r in batch.rngs] == before


@pytest.mark.parametrize(("seed", "error"), BAD[:4])
def test_centralized_env_refuses_a_bad_seed(seed, error):
    env = CentralizedPlatoonEnv()
    with pytest.raises(error, match="seed must be None or an integer >= 0"):
        env.reset(seed=seed)
