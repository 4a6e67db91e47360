"""The float path of one platoon (platoon_env.core.sim_scalar) against the batched core
(platoon_env.core.sim), whose own tests are references written out by hand
(tests/core/test_sim.py): the same configs, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env.core import sim
from platoon_env.core import sim_scalar as sim_one
from platoon_env.core.model import model_of
from tests.core.test_sim import PARITY_CONFIGS, _assert_same_state, _bits, _config, _x0


@pytest.mark.parametrize("name", list(PARITY_CONFIGS))
def test_float_path_functions_equal_the_batched_core(name: str) -> None:
    """sim_one.one_step / one_fields / one_observation / one_global_state (one platoon on
    Python floats) against step / observe / global_state of a batch of one, bit for
    bit, over whole episodes; batch_of_one and one_state convert losslessly."""
    cfg = _config(**PARITY_CONFIGS[name])
    model = model_of(cfg)
    rng = np.random.default_rng(1)
    for seed in range(4):
        state = sim.init(model, _x0(cfg, 1, seed))
        one = sim_one.one_state(state)
        _assert_same_state(sim_one.batch_of_one(one), state)
        fields = sim_one.one_fields(model, one)
        assert _bits(sim_one.one_observation(model, one, fields)) == _bits(
            sim.observe(model, state)[0])
        for _ in range(cfg.n_steps):
            u = rng.uniform(-4, 4, (1, cfg.n_followers))
            res = sim.step(model, state, u)
            one, reward, terminated, fields = sim_one.one_step(model, one, u[0].tolist())
            _assert_same_state(sim_one.batch_of_one(one), res.state)
            assert _bits(np.array(reward)) == _bits(res.reward[0])
            assert terminated == bool(res.terminated[0]) == one.done
            assert _bits(sim_one.one_observation(model, one, fields)) == _bits(
                sim.observe(model, res.state)[0])
            assert _bits(sim_one.one_global_state(model, one)) == _bits(
                sim.global_state(model, res.state)[0])
            state = res.state
            if terminated:
                break
