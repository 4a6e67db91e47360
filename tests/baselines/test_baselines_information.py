"""Baselines under imperfect information: the closed-loop re-solves and the feedback
laws read what the vehicles measured and received, never the true state; the CACC law
and its string-stability transfer function against the env's own integration."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import PlatoonConfig, PlatoonParallelEnv, make_config
from platoon_env.analysis.rollout import rollout
from platoon_env.baselines import make_baseline
from platoon_env.baselines.base import BaselinePolicy
from platoon_env.baselines.classical import (
    CACC,
    cacc_gamma,
    cacc_gamma_discrete,
    critical_delay,
    critical_delay_steps,
    lag_compensating_gains,
)
from platoon_env.baselines.nash import solve_open_loop_nash
from platoon_env.core.model import model_of

NOISE = (0.2, 0.2, 0.3)


def _noisy_braking(**kw: object) -> PlatoonConfig:
    return make_config("leader_braking", sensor_noise=NOISE, **kw)


@pytest.mark.parametrize("name", ["nash_discrete_cl", "paper_estimated_nash_cl", "linear"])
def test_closed_loop_baselines_read_measured_not_true_state(name: str) -> None:
    """Under sensor noise a baseline reset from the env sends, at every step, exactly
    what it sends when fed the observations alone (reset(obs), act(obs)), and not what
    the true-state oracle (information="true") sends."""
    cfg = _noisy_braking()
    env = PlatoonParallelEnv(cfg)
    obs, infos = env.reset(seed=3)
    auto = make_baseline(name, cfg, precise=True)
    from_obs = make_baseline(name, cfg, precise=True)
    oracle = make_baseline(name, cfg, precise=True, information="true")
    auto.reset(env)
    from_obs.reset(obs, infos)
    oracle.reset(env)
    n_diff = 0
    for _ in range(20):
        a = auto.act(obs)
        b = from_obs.act(obs)
        c = oracle.act(obs)
        for ag in a:
            assert np.array_equal(a[ag], b[ag])
        n_diff += any(not np.array_equal(a[ag], c[ag]) for ag in a)
        obs, *_ = env.step(a)
    assert n_diff >= 19


def test_nash_cl_resolves_from_the_reconstructed_measurement() -> None:
    """The re-solve at step k is the equilibrium from x~ = state_from_obs(obs): the
    leader's known state chained through the measured errors y~_i."""
    cfg = _noisy_braking()
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=5)
    pol = make_baseline("nash_discrete_cl", cfg, precise=True)
    pol.reset(env)
    model = model_of(cfg)
    for _ in range(7):
        obs, *_ = env.step(pol.act(obs))
    k = int(env.sim_state.k[0])
    x_meas, k_obs = pol.state_from_obs(obs)
    assert k_obs == k
    y_meas = np.stack([obs[a][:3] for a in env.possible_agents]).astype(float)
    x_true = env.sim_state.x[0]
    np.testing.assert_allclose(x_meas[:-1] - x_meas[1:] - model.spacing_hat, y_meas,
                               atol=1e-12)
    assert np.abs(x_meas - x_true).max() > 1e-3  # the noise is there
    plan, _ = solve_open_loop_nash(model, x_meas, k, effort="absolute", time_model="discrete")
    act = pol.act(obs)
    np.testing.assert_array_equal(np.array([act[a][0] for a in env.possible_agents]),
                                  plan.inputs(k))


def test_information_modes_are_validated() -> None:
    cfg = make_config("leader_braking")
    with pytest.raises(ValueError, match="information"):
        make_baseline("linear", cfg, information="oracle")
    pol = make_baseline("linear", cfg)
    pol.information = "nope"
    with pytest.raises(ValueError, match="information"):
        pol.reset(PlatoonParallelEnv(cfg))
    assert BaselinePolicy.information == "auto"


def test_perfect_information_results_are_the_true_state_ones() -> None:
    """With the defaults "auto" reads the exact core state: nash_discrete_cl and linear
    rollouts equal the "true" oracle bit for bit."""
    cfg = make_config("leader_braking")
    for name in ("nash_discrete_cl", "linear", "cacc"):
        a = rollout(cfg, make_baseline(name, cfg))
        b = rollout(cfg, make_baseline(name, cfg, information="true"))
        assert np.array_equal(a.u, b.u) and np.array_equal(a.pi, b.pi)


# ------------------------------------------------------------------ CACC
def test_cacc_is_linear_feedback_plus_the_received_predecessor_input() -> None:
    """u_i(k) = k^T y_i(k) + u_{i-1}(k - 1 - d), from the true state (no noise), with
    0 until a message arrives; the delay changes only the feedforward."""
    for d in (0, 2):
        cfg = make_config("leader_braking", v2v_delay=d)
        r = rollout(cfg, make_baseline("cacc", cfg, precise=True))
        gains = lag_compensating_gains(cfg.tau)
        y = r.y  # (K+1, N, 3)
        for k in range(cfg.n_steps):
            ff = r.u[k - 1 - d, :-1] if k - d >= 1 else np.zeros(4)
            want = np.einsum("nj,nj->n", gains, y[k]) + ff
            np.testing.assert_allclose(r.u[k, 1:], want, rtol=1e-6, atol=1e-6)


def _sine_config(w: float, h: float, d: int, dt: float = 0.1, T: float = 100.0,
                 n: int = 2, v: float = 15.0) -> PlatoonConfig:
    K = int(round(T / dt))
    x0 = np.zeros((n + 1, 3))
    x0[:, 1] = v
    x0[:, 0] = -(2.0 + h * v) * np.arange(n + 1)  # the law's equilibrium gaps d + h v
    return PlatoonConfig(n_followers=n, tau=0.5, leader_tau=0.5, spacing=2.0,
                         safe_distance=1.0, horizon=T, dt=dt, initial_state=x0,
                         leader_accel=0.5 * np.cos(w * dt * np.arange(K)), v2v_delay=d)


def _amplitude(sig: np.ndarray, t: np.ndarray, w: float) -> float:
    M = np.stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)], axis=1)
    c, *_ = np.linalg.lstsq(M, sig, rcond=1e-9)  # drops sin(w t) = 0 at w = pi / dt
    return float(np.hypot(c[0], c[1]))


@pytest.mark.parametrize(("h", "d", "w"), [(0.0, 0, 1.0), (0.0, 2, 3.0), (0.5, 2, 1.0),
                                           (0.5, 3, 1.0), (1.0, 5, 0.3)])
def test_cacc_string_gain_equals_the_discrete_transfer_function(
        h: float, d: int, w: float) -> None:
    """The env's steady-state input amplitude ratio of successive vehicles under a
    sinusoidal leader equals |Gamma_d(e^{jw dt})| (float32 observations: 1e-6)."""
    cfg = _sine_config(w, h, d)
    r = rollout(cfg, CACC(cfg, time_gap=h, precise=True))
    t = r.t[:-1]
    sel = t > 50.0
    amps = [_amplitude(r.u[sel, j], t[sel], w) for j in range(3)]
    g = abs(cacc_gamma_discrete(np.array([w]), 0.5, cfg.dt, lag_compensating_gains(0.5),
                                d, h)[0])
    assert amps[1] / amps[0] == pytest.approx(g, rel=1e-6)
    assert amps[2] / amps[1] == pytest.approx(g, rel=1e-6)


@pytest.mark.slow
def test_critical_delay_env_vs_closed_form() -> None:
    """h = 0.5 s on dt = 0.1: the discrete bound says d = 2 steps is the largest string
    stable delay; the env's measured gain at the worst frequency of d = 3 exceeds 1 and
    stays below 1 at d = 2. The continuous bound theta_c(h) agrees with the discrete one
    to a grid step on dt = 0.01: (d_c + 1) dt, the feedforward's effective delay."""
    g = lag_compensating_gains(0.5)
    assert critical_delay_steps(0.5, 0.1, g, 0.5) == 2
    w = np.linspace(0.05, 3.0, 300)
    for d, stable in ((2, True), (3, False)):
        mag = np.abs(cacc_gamma_discrete(w, 0.5, 0.1, g, d, 0.5))
        ws = float(w[np.argmax(mag)])
        cfg = _sine_config(ws, 0.5, d)
        r = rollout(cfg, CACC(cfg, time_gap=0.5, precise=True))
        t = r.t[:-1]
        sel = t > 50.0
        ratio = _amplitude(r.u[sel, 2], t[sel], ws) / _amplitude(r.u[sel, 1], t[sel], ws)
        assert (ratio <= 1.0) == stable, (d, ws, ratio)
    for h in (0.5, 1.0):
        theta = critical_delay(0.5, g, h)
        dc = critical_delay_steps(0.5, 0.01, g, h, max_steps=200)
        assert abs((dc + 1) * 0.01 - theta) <= 0.011, (h, theta, dc)


def test_constant_spacing_cacc_is_string_unstable_for_every_delay() -> None:
    """h = 0: Gamma = 1 at theta = 0; for theta > 0 the low-frequency expansion
    |Gamma|^2 = 1 + 2 theta (k_v - tau k_p + theta k_p / 2) w^4 / k_p^2 + O(w^5) holds
    and the bound is 0; on the env's grid even d = 0 is unstable (critical -1)."""
    tau = 0.5
    g = lag_compensating_gains(tau)
    kp, kv, _ = g
    w = np.logspace(-3, 1, 50)
    np.testing.assert_allclose(np.abs(cacc_gamma(w, tau, g, 0.0)), 1.0, atol=1e-15)
    for theta in (0.01, 0.1, 0.3):
        small = np.array([1e-2, 2e-2])
        mag2 = np.abs(cacc_gamma(small, tau, g, theta)) ** 2
        c4 = 2 * theta * (kv - tau * kp + theta * kp / 2) / kp**2
        np.testing.assert_allclose((mag2 - 1) / small**4, c4, rtol=0.05)
        assert np.abs(cacc_gamma(np.logspace(-2, 2, 2000), tau, g, theta)).max() > 1
    assert critical_delay(tau, g, 0.0) == 0.0
    assert critical_delay_steps(tau, 0.1, g, 0.0) == -1
    with pytest.raises(ValueError, match="time_gap"):
        CACC(make_config("leader_braking"), time_gap=-1.0)
