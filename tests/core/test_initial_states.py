"""platoon_env.core.initial_states: the initial-state distribution (per-platoon generators,
the order and safe-gap constraint, the rejection cap)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import paper_random
from platoon_env.core import game, sim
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
