"""Classical references: linear constant-spacing feedback (stability by eigenvalues,
checked against a numerical Jacobian of the env), zero input (the free response)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import PlatoonParallelEnv, paper_example
from platoon_env.analysis.rollout import rollout
from platoon_env.baselines import LinearFeedback, ReplayInputs, ZeroInput, pole_placement_gains
from platoon_env.baselines.classical import lag_compensating_gains, string_gain_peak
from platoon_env.core import dynamics
from tests.baselines.helpers import plain_loop, random_config


def test_default_gains() -> None:
    np.testing.assert_allclose(pole_placement_gains(0.5), [0.5, 1.5, 0.5])
    np.testing.assert_allclose(lag_compensating_gains(0.5), [1.0, 2.5, 1.0])
    pol = LinearFeedback(paper_example())
    np.testing.assert_allclose(pol.gains, np.tile([1.0, 2.5, 1.0], (4, 1)))
    pol = LinearFeedback(paper_example(), design="triple_pole")
    np.testing.assert_allclose(pol.gains, np.tile([0.5, 1.5, 0.5], (4, 1)))
    with pytest.raises(ValueError, match="design must be one of"):
        LinearFeedback(paper_example(), design="lqr")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_default_closed_loop_poles(seed: int) -> None:
    """lag_compensating: per vehicle the poles are -1/tau_i and a double pole -1; discrete
    (ZOH) spectral radius < 1; positive gains for every lag."""
    cfg = random_config(seed, n=4, dt=0.1)
    pol = LinearFeedback(cfg)
    M = pol.closed_loop_matrix("continuous")
    for i, tau in enumerate(cfg.tau):  # type: ignore[arg-type]
        ev = np.sort(np.linalg.eigvals(M[3 * i:3 * i + 3, 3 * i:3 * i + 3]).real)
        want = np.sort([-1.0 / tau, -1.0, -1.0])
        np.testing.assert_allclose(ev, want, atol=1e-6)  # double pole: ~eps^(1/2)
    assert np.max(np.abs(np.linalg.eigvals(pol.closed_loop_matrix("discrete")))) < 1.0
    assert np.all(pol.gains > 0)


@pytest.mark.parametrize("tau", [0.05, 0.1, 0.5, 2.0])
def test_default_string_gain_is_independent_of_the_lag(tau: float) -> None:
    """Gamma(s) = lam (2 s + lam)/(s + lam)^2: peak 2/sqrt(3) at lam/sqrt(2), any tau."""
    peak, w = string_gain_peak(tau, lag_compensating_gains(tau, 1.0))
    assert peak == pytest.approx(2 / np.sqrt(3), abs=1e-6)
    assert w == pytest.approx(1 / np.sqrt(2), rel=2e-3)


def test_small_lag_no_longer_diverges() -> None:
    """Reliability item 9: with tau = 0.1 the triple-pole gains (k_a = 3 tau - 1 < 0)
    collide on the paper example (sum J 2191, min gap -17.5 m); the default does not."""
    cfg = paper_example(tau=0.1, leader_tau=0.1, dt=0.1)
    old = rollout(cfg, LinearFeedback(cfg, design="triple_pole"))
    new = rollout(cfg, LinearFeedback(cfg))
    assert old.min_gap.min() < 0 and old.pi.sum() > 1000
    assert new.min_gap.min() > 1.0 and not new.collided.any()
    assert new.pi.sum() < 100


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closed_loop_is_stable(seed: int) -> None:
    """triple_pole: the triple pole -1 of every vehicle (block-triangular loop);
    discrete (the env's ZOH): spectral radius < 1."""
    cfg = random_config(seed, n=4, dt=0.1)
    pol = LinearFeedback(cfg, design="triple_pole")
    M = pol.closed_loop_matrix("continuous")
    # the whole loop is one defective eigenvalue -1 of multiplicity 3N, which rounding
    # splits by ~eps^(1/3N) (0.04 here): still far inside the left half-plane
    assert np.all(np.linalg.eigvals(M).real < -0.9)
    for i in range(cfg.n_followers):
        ev = np.linalg.eigvals(M[3 * i:3 * i + 3, 3 * i:3 * i + 3])
        np.testing.assert_allclose(np.abs(ev + 1.0), 0.0, atol=1e-4)  # triple: ~eps^(1/3)
    ev_d = np.linalg.eigvals(pol.closed_loop_matrix("discrete"))
    assert np.max(np.abs(ev_d)) < 1.0
    # Routh-Hurwitz of tau s^3 + (1 + k_a) s^2 + k_v s + k_p for every vehicle
    for tau, (kp, kv, ka) in zip(cfg.tau, pol.gains, strict=True):  # type: ignore[arg-type]
        assert kp > 0 and kv > 0 and 1 + ka > 0 and (1 + ka) * kv > tau * kp


def test_discrete_closed_loop_matrix_is_the_env_jacobian() -> None:
    """The Jacobian of one env step under the policy, by central differences of the
    initial state, equals closed_loop_matrix("discrete") (the policy is affine)."""
    cfg = random_config(3, n=3, dt=0.1, leader=False)
    pol = LinearFeedback(cfg, precise=True)
    env = PlatoonParallelEnv(cfg)
    n = cfg.n_followers

    def step_from(x0: np.ndarray) -> np.ndarray:
        obs, _ = env.reset(options={"initial_state": x0})
        pol.reset(env)
        env.step(pol.act(obs))
        return env.sim_state.x[0, 1:].ravel().copy()

    J = np.zeros((3 * n, 3 * n))
    h = 1e-4
    for j in range(3 * n):
        xp, xm = cfg.x0.copy(), cfg.x0.copy()
        xp[1 + j // 3, j % 3] += h
        xm[1 + j // 3, j % 3] -= h
        J[:, j] = (step_from(xp) - step_from(xm)) / (2 * h)
    np.testing.assert_allclose(J, pol.closed_loop_matrix("discrete"), atol=1e-7)


def test_triple_pole_not_string_stable() -> None:
    peak, w = string_gain_peak(0.5, pole_placement_gains(0.5))
    assert peak == pytest.approx(1.2055, abs=1e-3)
    assert w == pytest.approx(0.57, abs=0.01)


def test_custom_gains_and_heterogeneous_lags() -> None:
    cfg = random_config(4, n=3)
    pol = LinearFeedback(cfg, gains=[1.0, 2.0, 0.5])
    assert pol.gains.shape == (3, 3)
    assert np.all(np.isfinite(plain_loop(cfg, pol)["x"]))
    with pytest.raises(ValueError, match="finite"):
        LinearFeedback(cfg, gains=[np.nan, 1.0, 1.0])


def test_zero_input_is_the_free_response() -> None:
    cfg = paper_example(dt=0.1)
    out = plain_loop(cfg, ZeroInput(cfg))
    T = cfg.horizon
    free = np.einsum("ij,nj->ni", dynamics.expA(0.5, T), cfg.x0)
    np.testing.assert_allclose(out["x"][-1], free, rtol=1e-12, atol=1e-10)
    assert np.all(out["u"] == 0.0)


def test_replay_inputs_checks_shape() -> None:
    cfg = paper_example(dt=0.1)
    with pytest.raises(ValueError, match="shape"):
        ReplayInputs(cfg, np.zeros((3, 4)))
    u = np.random.default_rng(0).uniform(-1, 1, (cfg.n_steps, 4))
    out = plain_loop(cfg, ReplayInputs(cfg, u))
    np.testing.assert_array_equal(out["u"][:, 1:], u)
