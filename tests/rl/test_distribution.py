"""The generalist's training distribution (platoon_env.rl.distribution): what a draw
varies, that the named scenarios lie inside it, determinism and bad settings."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env.core.scenarios import make_config
from platoon_env.rl.distribution import START_NOISE, UNBOUNDED, ConfigDistribution


def _draws(n: int = 4, count: int = 300, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    return [ConfigDistribution(n_followers=n).sample(rng) for _ in range(count)]


def test_draws_share_the_grid_and_the_game_and_keep_their_noise_apart() -> None:
    for cfg, noise in _draws():
        assert (cfg.n_followers, cfg.n_steps, cfg.dt, cfg.horizon) == (4, 100, 0.1, 10.0)
        assert cfg.u_max == UNBOUNDED and cfg.effort == "absolute"
        assert cfg.collision_avoidance == "off" and not cfg.imperfect_information
        assert np.all(np.asarray(cfg.init_noise) == 0.0)
        ratio = noise / np.asarray(START_NOISE)
        assert np.allclose(ratio, ratio[0]) and ratio[0] in (0.0, 0.5, 1.0, 1.5)


def test_draws_cover_the_named_scenario_families() -> None:
    draws = _draws()
    taus = np.array([np.atleast_1d(c.tau)[1:] if np.size(c.tau) > 1 else
                     np.full(4, float(np.atleast_1d(c.tau)[0])) for c, _ in draws])
    lo, hi = ConfigDistribution().tau_range
    assert taus.min() >= lo and taus.max() <= hi
    assert np.mean(np.all(taus == 0.5, axis=1)) > 0.3  # the named scenarios' lag
    assert np.mean(np.ptp(taus, axis=1) > 0.5) > 0.1  # heterogeneous lags
    lead = [np.asarray(c.leader_accel) for c, _ in draws if c.leader_accel is not None]
    assert len(lead) > 0.4 * len(draws)
    assert max(np.abs(u).max() for u in lead) <= ConfigDistribution().leader_amplitude
    braking = np.asarray(make_config("stop_and_go").leader_accel)
    assert np.abs(braking).max() <= ConfigDistribution().leader_amplitude
    assert any((u < -3).any() and (u > 3).any() for u in lead)  # stop-and-go like
    starts = {tuple(np.asarray(c.initial_state)[1]) for c, _ in draws}
    for name in ("paper_random", "closing_in", "leader_braking"):
        assert tuple(np.asarray(make_config(name).initial_state)[1]) in starts


def test_the_same_generator_seed_draws_the_same_games() -> None:
    a, b = _draws(count=20, seed=7), _draws(count=20, seed=7)
    for (ca, na), (cb, nb) in zip(a, b, strict=True):
        assert ca == cb and np.array_equal(na, nb)
    assert any(ca != cc for (ca, _), (cc, _) in zip(a, _draws(count=20, seed=8), strict=True))


def test_other_platoon_sizes() -> None:
    for cfg, _ in _draws(n=12, count=20):
        assert cfg.n_followers == 12 and np.size(cfg.omega) == 12


@pytest.mark.parametrize("field,value", [("n_followers", 0), ("base_weights", (1.0, -1.0, 1.0)),
                                         ("tau_range", (0.0, 1.0)), ("p_leader_profile", 2.0),
                                         ("noise_factors", ())])
def test_bad_settings_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        ConfigDistribution(**{field: value})
