"""The float path of one platoon (platoon_env.core.sim_scalar) against the batched core
(platoon_env.core.sim), whose own tests are references written out by hand
(tests/core/test_sim.py): the same configs, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import PlatoonParallelEnv, paper_example, paper_random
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


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.core.sim_scalar that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


def test_the_float_path_of_one_platoon() -> None:
    """sim_one.one_step (the ParallelEnv's float path) against the batched step: a penalty
    below one, a gap exactly r, stepping past T; one_state / one_observation round
    trips."""
    cfg = paper_example(dt=0.1, collision_penalty=0.5)
    model = model_of(cfg)
    state = sim.init(model, cfg.x0[None])
    one = sim_one.one_state(state)
    for _ in range(cfg.n_steps):
        res = sim.step(model, state, np.zeros((1, 4)))
        one, reward, terminated, _ = sim_one.one_step(model, one, [0.0] * 4)
        np.testing.assert_allclose(reward, res.reward[0], rtol=1e-12, atol=1e-12)
        assert one.penalty == res.state.penalty[0].tolist()
        assert terminated == bool(res.terminated[0]) and one.done == terminated
        state = res.state
    assert sum(one.penalty) >= 0.5
    assert sim_one.one_state(state).done  # a finished episode stays finished
    past, *_ = sim_one.one_step(model, one, [0.0] * 4)  # past T: the leader's last input
    assert past.u_prev[0] == model.leader_u[-1]
    standing = paper_example(n_followers=2, dt=0.1)
    m2 = model_of(standing)
    x = np.zeros((1, 3, 3))
    x[0, :, 0] = [0.0, -1.0, -2.0]  # gaps exactly r = 1
    nxt, *_ = sim_one.one_step(m2, sim_one.one_state(sim.init(m2, x)), [0.0, 0.0])
    assert nxt.in_collision == [False, False]
    info_cfg = paper_random(sensor_noise=(0.1, 0.0, 0.0), v2v_delay=1)
    env = PlatoonParallelEnv(info_cfg)
    env.reset(seed=0)
    m3 = model_of(info_cfg)
    one3 = sim_one.one_state(env.sim_state)
    fields = sim_one.one_fields(m3, one3)
    with_state = sim_one.one_observation(m3, one3, fields, env.info_state, env.sim_state)
    np.testing.assert_array_equal(sim_one.one_observation(m3, one3, fields, env.info_state),
                                  with_state)
