"""Tests of the collision game's data (platoon_env.baselines.collision.problem) and of the collision
term's value, gradient and Hessian it is built on (platoon_env.core.game, appended for it;
platoon_env.core.model.Model.zoh_tables)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import paper_example
from platoon_env.baselines.collision.problem import collision_weights, make_game
from platoon_env.core import game
from platoon_env.core.dynamics import reachability, zoh
from platoon_env.core.model import model_of
from platoon_env.core.scenarios import SCENARIOS


def test_collision_value_is_collision_term_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(0, 2, (7, 4, 3))
    d, r = np.array([5.0, 4.0, 3.0, 2.0]), np.array([1.0, 1.5, 0.5, 2.0])
    mu = np.array([1.0, 3.0, 0.5, 8.0])
    ref = game.collision_term(y, d, r, mu, 0.1)
    z = game.collision_offset(y, d - r)
    np.testing.assert_array_equal(game.collision_value(z, mu, 0.1), ref)
    np.testing.assert_array_equal(z[..., 1:], y[..., 1:])  # only the position moves


def test_collision_derivatives_against_finite_differences() -> None:
    rng = np.random.default_rng(1)
    mu, eps = 2.5, 0.2
    for _ in range(5):
        z = rng.normal(0, 1, 3)
        c, grad, hess = game.collision_derivatives(z, mu, eps)
        assert c == pytest.approx(1.0 / (mu * z @ z + eps), rel=1e-15)
        h = 1e-6
        fd_g = np.array([(game.collision_derivatives(z + h * e, mu, eps)[0]
                          - game.collision_derivatives(z - h * e, mu, eps)[0]) / (2 * h)
                         for e in np.eye(3)])
        fd_h = np.array([(game.collision_derivatives(z + h * e, mu, eps)[1]
                          - game.collision_derivatives(z - h * e, mu, eps)[1]) / (2 * h)
                         for e in np.eye(3)])
        np.testing.assert_allclose(grad, fd_g, atol=1e-8)
        np.testing.assert_allclose(hess, fd_h, atol=1e-7)
        np.testing.assert_array_equal(hess, hess.T)
        # the batched coefficients give the same derivatives
        cb = game.collision_value(z[None], mu, eps)
        g, hh = game.collision_coefficients(cb, mu)
        np.testing.assert_allclose(g[0] * z, grad, rtol=1e-14)
        np.testing.assert_allclose(g[0] * np.eye(3) + hh[0] * np.outer(z, z), hess, rtol=1e-13)


def test_trapezoid_weights_are_the_trapezoid_rule() -> None:
    c = np.random.default_rng(2).uniform(0, 1, 11)
    w = game.trapezoid_weights(10, 0.1)
    assert w @ c == pytest.approx(float(game.trapezoid(c, 0.1)), rel=1e-14)
    np.testing.assert_array_equal(collision_weights("running", 10, 0.1), w)
    np.testing.assert_array_equal(collision_weights("terminal", 3, 0.1), [0, 0, 0, 1.0])
    np.testing.assert_array_equal(collision_weights("off", 3, 0.1), np.zeros(4))


@pytest.mark.parametrize("name", ["paper_example", "heterogeneous_lags"])
def test_zoh_tables_per_vehicle(name: str) -> None:
    cfg = SCENARIOS[name](dt=0.2)
    Ad, Bd, G = model_of(cfg).zoh_tables
    tau = np.concatenate([[cfg.leader_tau], np.asarray(cfg.tau, dtype=float)])
    for i, t in enumerate(tau):
        Adi, Bdi = zoh(t, cfg.dt)
        np.testing.assert_array_equal(Ad[i], Adi)
        np.testing.assert_array_equal(Bd[i], Bdi)
        np.testing.assert_array_equal(G[i], reachability(Adi, Bdi, cfg.n_steps))
    assert not G.flags.writeable


def test_make_game_sub_horizon_and_errors() -> None:
    cfg = paper_example(dt=0.1)
    g = make_game(cfg, "running", "relative", None, 30, None)
    assert g.K == cfg.n_steps - 30 and g.G.shape == (cfg.n_vehicles, g.K, 3)
    np.testing.assert_array_equal(g.G, model_of(cfg).zoh_tables[2][:, 30:])
    with pytest.raises(ValueError, match="x0"):
        make_game(cfg, "running", "absolute", np.zeros((2, 3)), 0, None)
    with pytest.raises(ValueError, match="leader_u"):
        make_game(cfg, "running", "absolute", None, 0, np.zeros(3))
    with pytest.raises(ValueError, match="effort"):
        make_game(cfg, "running", "sometimes", None, 0, None)
