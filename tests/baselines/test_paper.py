"""Theorems 1 and 2 as published: their controls in the env vs their own trajectory
formulas. Where the published formula disagrees with the integration, the test asserts
the discrepancy (the numbers in docs/baselines.md) and that the corrected formula holds."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon_env import PlatoonParallelEnv, paper_example
from platoon_env.baselines import PaperEstimatedNash, PaperEstimatedNashTimeVarying, PaperNash
from platoon_env.core import dynamics, game
from tests.baselines.helpers import plain_loop, random_config
from tests.baselines.test_nash import _run_policy
from tests.core.test_sim import _expA

CLOSED_FORM = (PaperNash, PaperEstimatedNash)


def _run(cls: type, dt: float, **cfg_kw: float) -> tuple[object, dict[str, np.ndarray]]:
    cfg = paper_example(dt=dt, **cfg_kw)
    pol = cls(cfg, precise=True)
    return pol, plain_loop(cfg, pol)


@pytest.mark.parametrize("cls", CLOSED_FORM)
def test_published_trajectory_is_off_corrected_one_matches(cls: type) -> None:
    """eq. (traj) / eq. (traj-col) lack e^{(T-t)A^T}: 11.2 m off in positions on the
    paper example (max over t at t = 6.82 s), exact at t = 0 and t = T; the corrected
    formula matches the env to O(dt^2) (2.5e-5 m at dt = 0.01)."""
    pol, out = _run(cls, 0.01)
    x = out["x"]
    y = game.errors(x, pol.config.spacing)
    pub, cor = pol.published_trajectory(), pol.predicted_trajectory()
    pub_y, cor_y = pol.published_error_trajectory(), pol.corrected_error_trajectory()
    gap = np.abs(pub - x).max(axis=(1, 2))
    assert 11.1 < gap.max() < 11.3
    assert abs(int(gap.argmax()) * 0.01 - 6.82) < 0.05
    assert 11.8 < np.abs(pub_y - y).max() < 12.0
    np.testing.assert_allclose(pub_y[[0, -1]], cor_y[[0, -1]], rtol=0, atol=1e-12)
    assert np.abs(cor - x).max() < 3e-5
    assert np.abs(cor_y - y).max() < 2.5e-5
    # the corrected closed form equals the generic plan prediction (independent code)
    np.testing.assert_allclose(cor_y, game.errors(cor, pol.config.spacing), atol=1e-10)
    # and the predicted terminal error is what the env reaches
    assert np.abs(pol.predicted_terminal_error() - y[-1]).max() < 3e-5


@pytest.mark.parametrize("cls", CLOSED_FORM)
def test_corrected_trajectory_converges_second_order(cls: type) -> None:
    errs = []
    for dt in (0.04, 0.02):
        pol, out = _run(cls, dt)
        errs.append(np.abs(pol.predicted_trajectory() - out["x"]).max())
    assert errs[0] / errs[1] > 3.8, errs


def test_lambda_terminal_condition_factor_two_cancels() -> None:
    """lambda(T) = omega y(T) with xi = -B^T lambda (no 1/2): the controls are optimal for
    min omega |y(T)|^2 + int xi^2, i.e. the relative-game NashConv vanishes as dt -> 0
    (a factor-2 slip would leave an O(1) gain)."""
    from platoon_env.analysis.nashconv import nash_conv

    ncs = []
    for dt in (0.04, 0.02):
        cfg = paper_example(dt=dt)
        ncs.append(nash_conv(cfg, PaperNash(cfg, precise=True), effort="relative").relative[0])
    assert ncs[1] < 3e-8
    assert ncs[0] / ncs[1] > 3.5
    # the half-scaled costate (what a missing 1/2 would give) is far from optimal
    cfg = paper_example(dt=0.02)
    pol = PaperNash(cfg, precise=True)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    pol.reset(env)
    from platoon_env.baselines import ReplayInputs

    half = ReplayInputs(cfg, 0.5 * pol.predicted_inputs()[:, 1:])
    assert nash_conv(cfg, half, effort="relative").relative[0] > 0.1


def test_estimated_nash_terminal_state_estimate() -> None:
    """z_i(T) of eq. (terminal-state-est) is reached by the published controls (to O(dt^2)),
    and f is evaluated at the free response e^{TA} y_i(0)."""
    pol, out = _run(PaperEstimatedNash, 0.01)
    assert isinstance(pol, PaperEstimatedNash)
    cfg = pol.config
    y0 = game.errors(cfg.x0, cfg.spacing)
    free = y0 @ dynamics.expA(0.5, cfg.horizon).T
    t = pol.model
    f = game.collision_risk(free, t.spacing, t.safe, t.mu, t.epsilon)
    np.testing.assert_allclose(pol.mu_f_hat, t.mu * f, rtol=1e-12)
    yT = game.errors(out["x"][-1], cfg.spacing)
    assert np.abs(pol.predicted_terminal_error() - yT).max() < 3e-5


# ---------------------------------------------------------------- time-varying variant
def test_time_varying_published_trajectory_is_z() -> None:
    """eq. (Nash-traj-est-t) is algebraically z_i(t) itself: the terminal-state estimate
    for horizon t, not the state the controls of eq. (Nash-est-t) produce."""
    cfg = paper_example(dt=0.05)
    pol = PaperEstimatedNashTimeVarying(cfg, precise=True)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    pol.reset(env)
    s = pol.grid_offsets()
    z, *_ = pol.terms(pol.initial_error, 0, s, pol.psi_grid[: s.size])
    np.testing.assert_allclose(pol.published_error_trajectory(), z, rtol=0, atol=1e-9)


def test_time_varying_inputs_at_t0() -> None:
    """At t = 0, z = y(0): xi_i(0) ~ -omega_i B^T e^{TA^T} y_i(0), i.e. u_1(0) = 168.0
    and u_4(0) = 688.7 m/s^2 on the paper example, far beyond a physical bound of 50."""
    cfg = paper_example(dt=0.01)
    pol = PaperEstimatedNashTimeVarying(cfg, precise=True)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    pol.reset(env)
    y0 = game.errors(cfg.x0, cfg.spacing)
    A, B = dynamics.continuous_matrices(0.5)
    g = dynamics.expA(0.5, cfg.horizon) @ B
    xi0 = pol.xi_at(pol.initial_error, 0, np.array([0.0]), pol.psi_grid[:1])[0]
    t = pol.model
    mu_f0 = t.mu * game.collision_risk(y0, t.spacing, t.safe, t.mu, t.epsilon)
    mu_fT = t.mu * game.collision_risk(y0 @ dynamics.expA(0.5, cfg.horizon).T, t.spacing,
                                       t.safe, t.mu, t.epsilon)
    lam = (t.omega - mu_f0)[:, None] * y0 + mu_fT[:, None] * (t.safe_hat - t.spacing_hat)
    np.testing.assert_allclose(xi0, -(lam @ g), rtol=1e-12)
    u0 = -np.cumsum(xi0)
    np.testing.assert_allclose(u0[[0, 3]], [167.99, 688.70], atol=0.01)
    assert np.abs(pol.predicted_inputs()).max() > 50.0
    assert np.abs(pol.predicted_inputs()).max() < cfg.u_max  # the default bound: no clip


def test_time_varying_integration_matches_solve_ivp() -> None:
    cfg = paper_example(dt=0.05)
    pol = PaperEstimatedNashTimeVarying(cfg, precise=True)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    pol.reset(env)
    y0 = pol.initial_error
    assert y0 is not None
    A, B = dynamics.continuous_matrices(0.5)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        s = np.array([t])
        psi = pol.model.psi_table(pol.g_f, s)
        xi = pol.xi_at(y0, 0, s, psi)[0]
        return (y.reshape(-1, 3) @ A.T + xi[:, None] * B[None]).ravel()

    ts = np.arange(cfg.n_steps + 1) * cfg.dt
    sol = scipy.integrate.solve_ivp(rhs, (0, cfg.horizon), y0.ravel(), t_eval=ts,
                                    method="DOP853", rtol=1e-11, atol=1e-11)
    ref = sol.y.T.reshape(-1, cfg.n_followers, 3)
    integ = pol.corrected_error_trajectory()
    assert np.abs(integ - ref).max() < 1e-6 * np.abs(ref).max()


def test_time_varying_published_vs_integration() -> None:
    """With the action bound lifted (u_max = 1e4) the env follows the integrated controls
    to O(dt^2); eq. (Nash-traj-est-t) is 9471 m off in positions (4043 in y) at T."""
    errs = []
    for dt in (0.02, 0.01):
        pol, out = _run(PaperEstimatedNashTimeVarying, dt, u_max=1e4)
        assert isinstance(pol, PaperEstimatedNashTimeVarying)
        errs.append(np.abs(pol.predicted_trajectory() - out["x"]).max())
        pub = pol.published_trajectory()
        assert 9400 < np.abs(pub - out["x"]).max() < 9550
    assert errs[1] < 1e-2
    assert errs[0] / errs[1] > 3.5


def test_time_varying_physical_bound_clips() -> None:
    pol, out = _run(PaperEstimatedNashTimeVarying, 0.01, u_max=50.0)
    assert any(out["infos"][a]["clipped"] for a in out["infos"]) or np.abs(
        out["u"]).max() == pytest.approx(50.0)


def test_estimated_nash_closed_loop_hits_singular_estimate() -> None:
    """Re-solving eq. (terminal-state-est) from the current state: at t = 3.79 s the free
    response of vehicle 1 passes the collision bump, mu_1 f_hat ~ omega_1, the matrix
    I + (omega_1 - mu_1 f_hat) Psi(T - t) is nearly singular and the input clips."""
    cfg = paper_example(dt=0.01, u_max=50.0)
    pol = PaperEstimatedNash(cfg, resolve_every=1, precise=True)
    out = plain_loop(cfg, pol)
    u1 = out["u"][:, 1]
    k = int(np.argmax(np.abs(u1)))
    assert abs(u1[k]) == pytest.approx(cfg.u_max)
    assert abs(k * cfg.dt - 3.79) < 0.05
    # under the default (paper-like, unbounded in practice) bound it asks for ~92 m/s^2
    cfg = paper_example(dt=0.01)
    out = plain_loop(cfg, PaperEstimatedNash(cfg, resolve_every=1, precise=True))
    assert 50.0 < np.abs(out["u"][:, 1:]).max() < cfg.u_max


def test_theorems_need_equal_lags() -> None:
    cfg = random_config(0, n=3)
    for cls in (PaperNash, PaperEstimatedNash, PaperEstimatedNashTimeVarying):
        with pytest.raises(ValueError, match="engine lag"):
            cls(cfg)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_paper_controllers_on_random_homogeneous_platoons(seed: int) -> None:
    """Random equal-lag scenarios: the corrected trajectories match the env (dt = 0.05,
    O(dt^2)), the published ones agree with them at t = 0 and T only."""
    cfg = random_config(seed, heterogeneous=False, leader=False, dt=0.05)
    fine = random_config(seed, heterogeneous=False, leader=False, dt=0.025)
    for cls in CLOSED_FORM:
        pol = cls(cfg, precise=True)
        out = plain_loop(cfg, pol)
        y = game.errors(out["x"], cfg.spacing)
        scale = max(1.0, float(np.abs(y).max()))
        err = np.abs(pol.corrected_error_trajectory() - y).max()
        assert err < 5e-3 * scale
        assert np.abs(pol.predicted_trajectory() - out["x"]).max() < 5e-3 * scale
        # and the discrepancy is the O(dt^2) of the step averages: halving dt divides it
        # by ~4 (a wrong formula would not converge)
        pol_f = cls(fine, precise=True)
        y_f = game.errors(plain_loop(fine, pol_f)["x"], fine.spacing)
        err_f = np.abs(pol_f.corrected_error_trajectory() - y_f).max()
        assert err_f < err / 3 or err < 1e-9 * scale
        pub = pol.published_error_trajectory()
        np.testing.assert_allclose(pub[[0, -1]], pol.corrected_error_trajectory()[[0, -1]],
                                   atol=1e-9 * scale)


def test_theorems_need_the_leaders_lag_unless_it_is_steady() -> None:
    """Equal follower lags with a leader on another lag: allowed only for the paper's
    unforced leader with zero initial acceleration (no config tested the forced case,
    so removing the guard passed every test; issue 13, item 10)."""
    cfg = paper_example(dt=0.1, leader_tau=0.3)  # followers 0.5 s, leader 0.3 s
    forced = cfg.replace(leader_accel=[-1.0] * cfg.n_steps)
    x0 = np.array(cfg.x0)
    x0[0, 2] = 0.5
    accelerating = cfg.replace(initial_state=x0)
    for cls in (PaperNash, PaperEstimatedNash, PaperEstimatedNashTimeVarying):
        for bad in (forced, accelerating):
            with pytest.raises(ValueError, match=r"needs leader_tau == tau \(got 0.3 != 0.5\)"):
                cls(bad)
        cls(cfg)  # the steady leader's lag never acts: accepted
        cls(forced.replace(leader_tau=0.5))  # a forced leader on the followers' lag


def test_the_leader_lag_guard_names_the_followers_lag_with_one_follower() -> None:
    """The guard's message gives the followers' lag tau[0], also for a single follower."""
    cfg = paper_example(n_followers=1, dt=0.1, leader_tau=0.3)
    forced = cfg.replace(leader_accel=[-1.0] * cfg.n_steps)
    for cls in (PaperNash, PaperEstimatedNash, PaperEstimatedNashTimeVarying):
        with pytest.raises(ValueError, match=r"needs leader_tau == tau \(got 0.3 != 0.5\)"):
            cls(forced)


def test_paper_plans_are_continuous_time_predictions() -> None:
    """Theorems 1 and 2 are continuous-time results: their plans say so (ExpPlan's
    time_model is what its predictions describe)."""
    cfg = paper_example(dt=0.1)
    for cls in CLOSED_FORM:
        pol = cls(cfg)
        env = PlatoonParallelEnv(cfg)
        env.reset(seed=0)
        pol.reset(env)
        assert pol.plan.time_model == "continuous"


def test_time_varying_step_averages_default_to_four_gauss_legendre_nodes() -> None:
    """The inputs sent are n_quad-point Gauss-Legendre step averages, n_quad = 4 by
    default (documented); 5 nodes give inputs ~5e-6 m/s^2 away, so the test can tell."""
    cfg = paper_example(dt=0.1)
    tables = []
    for kw in ({}, {"n_quad": 4}, {"n_quad": 5}):
        pol = PaperEstimatedNashTimeVarying(cfg, precise=True, **kw)
        env = PlatoonParallelEnv(cfg)
        env.reset(seed=0)
        pol.reset(env)
        tables.append(pol.predicted_inputs())
    np.testing.assert_array_equal(tables[0], tables[1])
    assert np.abs(tables[0] - tables[2]).max() > 1e-7


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.baselines.paper that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


@pytest.mark.parametrize("cls_name", ["PaperNash", "PaperEstimatedNash",
                                      "PaperEstimatedNashTimeVarying"])
def test_paper_controllers_reset_mid_episode(cls_name: str) -> None:
    """Reset at k0 = 40 of 200 (t = 2 s after zero inputs): every prediction covers
    [t_k0, T] on the env grid and matches the env there (the published trajectory at
    t_k0 and, for Theorems 1-2, at T)."""
    from platoon_env import baselines
    from platoon_env.core import game

    cfg = paper_example(dt=0.05, u_max=1e4)
    k0, K = 40, cfg.n_steps
    pol = getattr(baselines, cls_name)(cfg, precise=True)
    x = _run_policy(cfg, pol, k0)
    y = game.errors(x, cfg.spacing)
    scale = float(np.abs(y).max())
    np.testing.assert_allclose(pol.grid_offsets(), cfg.dt * np.arange(K - k0 + 1),
                               rtol=1e-15)
    cor = pol.corrected_error_trajectory()
    assert cor.shape == y.shape
    assert np.abs(cor - y).max() < 1e-2 * scale
    assert np.abs(pol.predicted_trajectory() - x).max() < 1e-2 * scale
    if cls_name != "PaperEstimatedNashTimeVarying":
        assert np.abs(pol.predicted_terminal_error() - y[-1]).max() < 1e-2 * scale
    pub = pol.published_error_trajectory()
    assert pub.shape == y.shape
    np.testing.assert_allclose(pub[0], y[0], rtol=0, atol=1e-9 * scale)
    if cls_name != "PaperEstimatedNashTimeVarying":
        np.testing.assert_allclose(pub[-1], cor[-1], rtol=0, atol=1e-9 * scale)
    u = pol.predicted_inputs()
    assert u.shape == (K - k0, 5)


def test_paper_controllers_defaults_and_reset_errors() -> None:
    from platoon_env import baselines

    cfg = paper_example(dt=0.1)
    for name in ("PaperNash", "PaperEstimatedNash", "PaperEstimatedNashTimeVarying"):
        cls = getattr(baselines, name)
        assert not cls(cfg).precise and cls(cfg, precise=True).precise
        with pytest.raises(RuntimeError, match=r"call reset\(\) first"):
            cls(cfg).corrected_error_trajectory()
        with pytest.raises(ValueError, match=rf"{name} needs leader_tau == tau"):
            cls(cfg.replace(leader_tau=0.3, leader_accel=[1.0] * cfg.n_steps))


def test_time_varying_plan_carries_the_leaders_input() -> None:
    """The time-varying plan's input table holds the leader's own input in column 0 (the
    controller itself assumes u_0 = 0, as published)."""
    from platoon_env.baselines import PaperEstimatedNashTimeVarying

    la = np.linspace(-1.0, 1.0, 100)
    cfg = paper_example(dt=0.1, leader_accel=la)  # the leader on the followers' lag
    pol = PaperEstimatedNashTimeVarying(cfg)
    _run_policy(cfg, pol, 10)
    np.testing.assert_array_equal(pol.predicted_inputs()[:, 0], la[10:])


def test_time_varying_effort_and_terminal_predictions() -> None:
    """predicted_effort(mode) is the effort the env charges (to the O(dt^2) of the
    step averages), in both effort modes; the plan's effort and terminal error are the
    policy's predictions."""
    from platoon_env.baselines import PaperEstimatedNashTimeVarying
    from platoon_env.core import game

    for mode in ("absolute", "relative"):
        cfg = paper_example(dt=0.01, u_max=1e4, effort=mode)
        pol = PaperEstimatedNashTimeVarying(cfg, precise=True)
        env = PlatoonParallelEnv(cfg)
        obs, _ = env.reset(seed=0)
        pol.reset(env)
        while env.agents:
            obs, _, _, _, infos = env.step(pol.act(obs))
        effort = np.array([infos[a]["effort"] for a in env.possible_agents])
        np.testing.assert_allclose(pol.predicted_effort(mode), effort, rtol=2e-3)
        np.testing.assert_array_equal(pol.initial_plan.effort(mode), pol.predicted_effort(mode))
        yT = game.errors(env.sim_state.x[0], cfg.spacing)
        np.testing.assert_array_equal(pol.initial_plan.terminal_error(),
                                      pol.corrected_error_trajectory()[-1])
        assert np.abs(pol.initial_plan.terminal_error() - yT).max() < 1e-3 * np.abs(yT).max()


def test_time_varying_terms_from_a_later_step() -> None:
    """terms() at k0 > 0: mu f_T is f at the free response over the remaining horizon
    T - t_k0, written out with game.collision_risk."""
    from platoon_env.baselines import PaperEstimatedNashTimeVarying
    from platoon_env.core import game

    cfg = paper_example(dt=0.1)
    pol = PaperEstimatedNashTimeVarying(cfg)
    t = pol.model
    y0 = game.errors(cfg.x0, cfg.spacing)
    for k0 in (0, 30, 70):
        s = np.array([0.0, 0.5])
        _, _, mu_fT, _ = pol.terms(y0, k0, s, t.psi_table(pol.g_f, s))
        free_T = y0 @ _expA(0.5, cfg.horizon - k0 * cfg.dt).T
        ref = t.mu * game.collision_risk(free_T, t.spacing, t.safe, t.mu, t.epsilon)
        np.testing.assert_allclose(mu_fT, ref, rtol=1e-12)


def test_time_varying_closed_loop_resolves() -> None:
    from platoon_env.baselines import PaperEstimatedNashTimeVarying

    cfg = paper_example(dt=0.1)
    pol = PaperEstimatedNashTimeVarying(cfg, resolve_every=25)
    assert pol.resolve_every == 25 and pol.name.endswith("_cl")
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=0)
    pol.reset(env)
    for _ in range(30):
        obs, *_ = env.step(pol.act(obs))
    assert pol.plan.k0 == 25 and pol.initial_plan.k0 == 0
    assert pol.plan.k_end == 50  # a re-solve covers the steps until the next one
