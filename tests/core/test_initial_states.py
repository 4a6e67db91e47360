"""platoon_env.core.initial_states: the initial-state distribution (per-platoon generators,
the order and safe-gap constraint, the rejection cap)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import paper_random
from platoon_env.core import game, initial_states, sim
from platoon_env.core.initial_states import sample_initial_states, sample_initial_states_per_platoon


def test_per_platoon_sampler_matches_core_sampler() -> None:
    cfg = paper_random(init_noise=(2.0, 0.5, 0.3))  # high noise: many rejections
    rngs = [np.random.default_rng(i) for i in range(20)]
    got = sample_initial_states_per_platoon(cfg, rngs)
    for i in range(20):
        ref = sample_initial_states(cfg, np.random.default_rng(i), 1)[0]
        assert np.array_equal(got[i], ref)


def test_sampler_respects_order_and_safe_gaps() -> None:
    cfg = paper_random(init_noise=(2.0, 0.5, 0.3))
    x = sample_initial_states(cfg, np.random.default_rng(0), 200)
    assert x.shape == (200, 5, 3)
    assert (game.gaps(x) > np.array(cfg.safe_distance)).all()
    np.testing.assert_array_equal(x[:, 0], np.broadcast_to(cfg.x0[0], (200, 3)))
    with pytest.raises(RuntimeError, match="init_noise"):
        sample_initial_states(paper_random(init_noise=(50.0, 0.0, 0.0)),
                                  np.random.default_rng(0), 5, max_tries=3)


def test_sim_reexports_the_samplers() -> None:
    """sim's names of the samplers (where they were defined before) are these functions."""
    assert sim.sample_initial_states is sample_initial_states
    assert sim.sample_initial_states_per_platoon is sample_initial_states_per_platoon


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.core.initial_states that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


def test_sampler_draw_formula_and_no_draw_without_noise() -> None:
    """A start is the config's mean plus sigma times standard normals from the
    generator (followers only); with zero noise the generator is not touched."""
    cfg = paper_random(init_noise=(0.01, 0.02, 0.03))
    x = initial_states.sample_initial_states(cfg, np.random.default_rng(3), 2)
    z = np.random.default_rng(3).standard_normal((2, cfg.n_followers, 3))
    ref = np.repeat(cfg.x0[None], 2, axis=0)
    ref[:, 1:] += z * np.array(cfg.init_noise)
    np.testing.assert_array_equal(x, ref)
    rng = np.random.default_rng(7)
    before = rng.bit_generator.state
    exact = initial_states.sample_initial_states(cfg.replace(init_noise=(0.0, 0.0, 0.0)), rng, 3)
    assert rng.bit_generator.state == before
    np.testing.assert_array_equal(exact, np.repeat(cfg.x0[None], 3, axis=0))
