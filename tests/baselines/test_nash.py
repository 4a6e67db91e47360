"""The exact open-loop Nash equilibria: predictions vs the env, NashConv ~ 0, structure."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon_env import PlatoonConfig, PlatoonParallelEnv, paper_example
from platoon_env.analysis.nashconv import nash_conv
from platoon_env.baselines import ContinuousNash, DiscreteNash, ExactNash, PaperNash
from platoon_env.core import dynamics, game
from platoon_env.core.model import model_of
from tests.baselines.helpers import plain_loop, random_config

EFFORTS = ("absolute", "relative")


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


# ---------------------------------------------------------------- discrete game: exact
@pytest.mark.parametrize("effort", EFFORTS)
def test_discrete_nash_prediction_exact_paper(effort: str) -> None:
    cfg = paper_example(dt=0.1, effort=effort)
    pol = DiscreteNash(cfg, precise=True)
    out = plain_loop(cfg, pol)
    assert _rel(pol.predicted_trajectory(), out["x"]) < 1e-10
    yK = game.errors(out["x"][-1], cfg.spacing)
    assert np.max(np.abs(pol.terminal_error - yK)) < 1e-10
    pred = pol.predicted_pi()["total"]
    np.testing.assert_allclose(pred, out["pi"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(pol.predicted_inputs(), out["u"], rtol=0, atol=1e-12)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10**6), effort=st.sampled_from(EFFORTS))
def test_discrete_nash_exact_random(seed: int, effort: str) -> None:
    """Heterogeneous lags and a random leader input: the closed-form terminal errors and
    PIs match the env, and no vehicle can gain by deviating (NashConv ~ 0)."""
    cfg = random_config(seed, effort=effort)
    pol = DiscreteNash(cfg, precise=True)
    out = plain_loop(cfg, pol)
    yK = game.errors(out["x"][-1], cfg.spacing)
    assert _rel(pol.terminal_error, yK) < 1e-10
    np.testing.assert_allclose(pol.predicted_pi()["total"], out["pi"], rtol=1e-9, atol=1e-12)
    res = nash_conv(cfg, pol)
    assert not res.numerical
    assert abs(res.mean) <= 1e-9 * res.pi_policy.sum()
    assert np.all(res.gains > -1e-9 * res.pi_policy.sum())


@pytest.mark.parametrize("effort", EFFORTS)
def test_discrete_nash_float32_actions(effort: str) -> None:
    """With the env's float32 actions the equilibrium is exact to second order."""
    cfg = paper_example(dt=0.1, effort=effort)
    res = nash_conv(cfg, DiscreteNash(cfg))
    assert abs(res.mean) < 1e-10


# ---------------------------------------------------------------- continuous game
def _leader_profile(horizon: float, dt: float, seed: int = 0) -> np.ndarray:
    """A leader input piecewise constant on a 0.2 s grid, sampled on the env's grid."""
    coarse = np.random.default_rng(seed).uniform(-0.5, 0.5, int(round(horizon / 0.2)))
    return np.repeat(coarse, int(round(0.2 / dt)))


@pytest.mark.parametrize("effort", EFFORTS)
@pytest.mark.parametrize("hetero", [False, True])
def test_continuous_nash_converges_second_order(effort: str, hetero: bool) -> None:
    """The env integrates the exact step averages of the continuous equilibrium; the
    continuous prediction then holds to O(dt^2) (error ratio ~4 when dt halves)."""
    errs = []
    for dt in (0.04, 0.02):
        if hetero:
            cfg = random_config(3, n=3, dt=dt, horizon=6.0, effort=effort,
                                leader_accel=_leader_profile(6.0, dt))
        else:
            cfg = paper_example(dt=dt, effort=effort)
        pol = ContinuousNash(cfg, precise=True)
        out = plain_loop(cfg, pol)
        errs.append(np.max(np.abs(pol.predicted_trajectory() - out["x"])))
    assert errs[1] < 1e-3
    assert errs[0] / errs[1] > 3.5, errs


def test_continuous_absolute_recursion() -> None:
    """The lead's recursion e_i = (I + w_i Psi(T))^{-1} (e^{TA} y_i(0) + w_{i-1} Psi(T)
    e_{i-1}), u_i(t) = w_i B^T e^{(T-t)A^T} e_i, transcribed literally."""
    cfg = paper_example()
    pol = ContinuousNash(cfg, effort="absolute", precise=True)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    pol.reset(env)
    tau, T = 0.5, cfg.horizon
    P = dynamics.psi(tau, T)
    eTA = dynamics.expA(tau, T)
    y0 = game.errors(cfg.x0, cfg.spacing)
    om = np.array(cfg.omega)
    e = np.zeros((4, 3))
    prev = np.zeros(3)
    for i in range(4):
        e[i] = np.linalg.solve(np.eye(3) + om[i] * P, eTA @ y0[i] + prev)
        prev = om[i] * P @ e[i]
    np.testing.assert_allclose(pol.terminal_error, e, rtol=0, atol=1e-12)
    A, B = dynamics.continuous_matrices(tau)
    t = np.array([0.0, 1.3, 5.0, 9.99])
    sig = pol.plan.signal(t)[:, 1:]
    ref = np.stack([om * np.einsum("j,nj->n", B @ dynamics.expA(tau, T - s).T, e) for s in t])
    np.testing.assert_allclose(sig, ref, rtol=1e-12, atol=1e-12)


def test_theorem1_is_the_relative_game_equilibrium() -> None:
    """Theorem 1's controller is the exact open-loop Nash of the relative-effort
    continuous game; under eq. (cost) (absolute effort) it is exploitable."""
    cfg = paper_example()
    paper = PaperNash(cfg, precise=True)
    rel = ContinuousNash(cfg, effort="relative", precise=True)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    paper.reset(env)
    rel.reset(env)
    np.testing.assert_allclose(paper.predicted_inputs(), rel.predicted_inputs(),
                               rtol=0, atol=1e-12)
    nc_rel = nash_conv(cfg, paper, effort="relative")
    nc_abs = nash_conv(cfg, paper, effort="absolute")
    assert nc_rel.relative[0] < 1e-8  # measured 1.4e-9 (the O(dt^2) of the ZOH)
    assert nc_abs.relative[0] > 3e-2  # measured 3.6e-2: not an equilibrium of eq. cost
    # the absolute game's continuous equilibrium is ~0 there instead
    assert nash_conv(cfg, ContinuousNash(cfg, effort="absolute")).relative[0] < 1e-8


# ---------------------------------------------------------------- closed loop
@pytest.mark.parametrize("effort", EFFORTS)
def test_closed_loop_discrete_nash_is_time_consistent(effort: str) -> None:
    cfg = random_config(11, n=4, effort=effort)
    ol = plain_loop(cfg, DiscreteNash(cfg, precise=True))
    cl = plain_loop(cfg, DiscreteNash(cfg, resolve_every=1, precise=True))
    np.testing.assert_allclose(cl["u"], ol["u"], rtol=0, atol=1e-9)


def test_closed_loop_reacts_to_an_unknown_leader_manoeuvre() -> None:
    """Planning as if u_0 = 0: the closed-loop variant re-plans from the observed state
    and beats its own open-loop plan under a braking leader."""
    cfg = paper_example(dt=0.1)
    la = np.zeros(cfg.n_steps)
    la[20:40] = -1.0
    cfg = cfg.replace(leader_accel=la)
    ol = plain_loop(cfg, DiscreteNash(cfg, know_leader=False, precise=True))
    cl = plain_loop(cfg, DiscreteNash(cfg, know_leader=False, resolve_every=1, precise=True))
    informed = plain_loop(cfg, DiscreteNash(cfg, precise=True))
    assert cl["pi"].sum() < 0.5 * ol["pi"].sum()
    assert informed["pi"].sum() <= cl["pi"].sum() * 1.5


def test_closed_loop_continuous_heterogeneous_runs() -> None:
    cfg = random_config(5, n=3, effort="relative")
    out = plain_loop(cfg, ContinuousNash(cfg, resolve_every=5, precise=True))
    ref = plain_loop(cfg, ContinuousNash(cfg, precise=True))
    # re-solving from the discrete state changes the inputs only at O(dt^2)
    assert np.max(np.abs(out["u"] - ref["u"])) < 5e-3


# ---------------------------------------------------------------- terminal collision term
@pytest.mark.parametrize("effort", EFFORTS)
def test_exact_terminal_ca_nash(effort: str) -> None:
    cfg = paper_example(dt=0.1, effort=effort, collision_avoidance="terminal")
    pol = ExactNash(cfg, collision="terminal", precise=True)
    out = plain_loop(cfg, pol)
    np.testing.assert_allclose(pol.predicted_pi()["total"], out["pi"], rtol=1e-9)
    res = nash_conv(cfg, pol)
    assert res.numerical
    assert abs(res.mean) < 1e-9


def test_continuous_prediction_between_grid_points() -> None:
    """predicted_state_at(t) is the continuous-time state: it equals the grid prediction
    on the grid and solve_ivp of x' = A x + B u(t) (u the plan's signal) in between."""
    import scipy.integrate

    cfg = random_config(8, n=3, dt=0.1, horizon=4.0, effort="relative", leader=False)
    pol = ContinuousNash(cfg, precise=True)
    out = plain_loop(cfg, pol)
    grid = np.arange(cfg.n_steps + 1) * cfg.dt
    np.testing.assert_allclose(pol.predicted_state_at(grid), pol.predicted_trajectory(),
                               atol=1e-12)
    tau = np.array((cfg.leader_tau, *cfg.tau))
    A, B = dynamics.continuous_matrices(tau)

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        u = pol.initial_plan.signal(np.array([t]))[0]
        X = x.reshape(-1, 3)
        return (np.einsum("nij,nj->ni", A, X) + B * u[:, None]).ravel()

    ts = np.array([0.05, 1.234, 2.5, 3.99])
    sol = scipy.integrate.solve_ivp(rhs, (0, cfg.horizon), cfg.x0.ravel(), t_eval=ts,
                                    method="DOP853", rtol=1e-11, atol=1e-11)
    ref = sol.y.T.reshape(len(ts), -1, 3)
    np.testing.assert_allclose(pol.predicted_state_at(ts), ref, atol=1e-8)
    # the predicted (continuous) PI is the env's to O(dt^2)
    np.testing.assert_allclose(pol.predicted_pi()["total"], out["pi"], rtol=1e-2)  # dt = 0.1
    disc = DiscreteNash(cfg)
    plain_loop(cfg, disc)
    with pytest.raises(NotImplementedError):
        disc.predicted_state_at(ts)


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10**6), effort=st.sampled_from(EFFORTS))
def test_terminal_ca_nash_random(seed: int, effort: str) -> None:
    """The terminal-CA equilibrium on random heterogeneous scenarios: its predicted PI is
    the env's, and the numerical best responses (started again, also from the realised
    terminal state) find no gain."""
    cfg = random_config(seed, effort=effort, collision_avoidance="terminal")
    pol = ExactNash(cfg, collision="terminal", precise=True)
    out = plain_loop(cfg, pol)
    np.testing.assert_allclose(pol.predicted_pi()["total"], out["pi"], rtol=1e-9)
    res = nash_conv(cfg, pol)
    assert res.numerical and res.converged.all()
    assert abs(res.mean) < 1e-8 * max(1.0, res.pi_policy.sum())


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.baselines.nash that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


def _run_policy(cfg: PlatoonConfig, pol: Any, k0: int = 0) -> np.ndarray:
    """States (K - k0 + 1, N+1, 3) of an episode whose first k0 steps have zero inputs
    and whose policy is reset at step k0."""
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=0)
    for _ in range(k0):
        obs, *_ = env.step({a: np.zeros(1) for a in env.agents})
    pol.reset(env)
    xs = [env.sim_state.x[0].copy()]
    while env.agents:
        obs, *_ = env.step(pol.act(obs))
        xs.append(env.sim_state.x[0].copy())
    return np.array(xs)


def test_exact_nash_knows_the_leader_by_default() -> None:
    """A braking leader: the default plan uses config.leader_accel (so its prediction is
    what the env does), know_leader=False plans for u_0 = 0 and is wrong by the
    leader's free motion."""
    from platoon_env.baselines import DiscreteNash, ExactNash

    cfg = paper_example(dt=0.1, leader_accel=[-1.0] * 30 + [0.0] * 70)
    knows = DiscreteNash(cfg, precise=True)
    blind = DiscreteNash(cfg, know_leader=False, precise=True)
    x_knows, x_blind = _run_policy(cfg, knows), _run_policy(cfg, blind)
    np.testing.assert_allclose(knows.predicted_trajectory(), x_knows, rtol=0, atol=1e-8)
    leader_free = cfg.x0[0, 0] + cfg.x0[0, 1] * cfg.horizon  # where u_0 = 0 would put it
    assert blind.predicted_trajectory()[-1, 0, 0] == pytest.approx(leader_free, abs=1e-9)
    assert x_blind[-1, 0, 0] < leader_free - 10.0  # the leader did brake
    assert ExactNash(cfg).know_leader


def test_solve_open_loop_nash_returns_its_terminal_errors() -> None:
    """The second return value is the plan's y_i(T); by default the plan knows the
    leader's input."""
    from platoon_env.baselines import solve_open_loop_nash

    cfg = paper_example(dt=0.1, leader_accel=[-1.0] * 30 + [0.0] * 70)
    model = model_of(cfg)
    x0 = np.array(cfg.x0)
    for collision in ("off", "terminal"):
        plan, yT = solve_open_loop_nash(model, x0, 0, effort="absolute",
                                        time_model="discrete", collision=collision)
        np.testing.assert_allclose(yT, plan.terminal_error(), rtol=1e-9, atol=1e-9)
    knows, _ = solve_open_loop_nash(model, x0, 0, effort="absolute", time_model="discrete",
                                    know_leader=True)
    blind, _ = solve_open_loop_nash(model, x0, 0, effort="absolute", time_model="discrete",
                                    know_leader=False)
    default, _ = solve_open_loop_nash(model, x0, 0, effort="absolute", time_model="discrete")
    np.testing.assert_array_equal(default.trajectory(), knows.trajectory())
    assert not np.allclose(blind.trajectory(), knows.trajectory())


def test_terminal_ca_closed_loop_warm_starts_find_the_equilibrium() -> None:
    """With collision="terminal" a re-solve starts from the previous plan's terminal
    errors (no full multi-start): it finds the equilibrium the full search finds."""
    from platoon_env.baselines import ExactNash, solve_open_loop_nash

    cfg = paper_example(dt=0.1, collision_avoidance="terminal")
    pol = ExactNash(cfg, collision="terminal", resolve_every=20, precise=True)
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=0)
    pol.reset(env)
    checked = 0
    while env.agents:
        obs, *_ = env.step(pol.act(obs))
        k = int(env.sim_state.k[0])
        if k % 20 == 0 and k < cfg.n_steps:
            x = np.array(env.sim_state.x[0])
            pol.act(obs)  # re-solves at k (warm)
            full, _ = solve_open_loop_nash(model_of(cfg), x, k, effort="absolute",
                                           time_model="discrete", collision="terminal")
            np.testing.assert_allclose(pol.plan.terminal_error(), full.terminal_error(),
                                       rtol=1e-7, atol=1e-9)
            checked += 1
            obs, *_ = env.step(pol.act(obs))
    assert checked == 4


def test_exact_nash_arguments_and_names() -> None:
    from platoon_env.baselines import ContinuousNash, DiscreteNash, ExactNash

    cfg = paper_example(dt=0.1)
    for kw, field in (({"effort": "both"}, "effort"), ({"time_model": "exact"}, "time_model"),
                      ({"collision": "running"}, "collision")):
        with pytest.raises(ValueError, match=rf"{field} must be one of .* got '"):
            ExactNash(cfg, **kw)
    assert ExactNash(cfg, collision="terminal").name == "nash_discrete_absolute_terminal_ca"
    assert ContinuousNash(cfg, effort="relative").name == "nash_continuous_relative"
    assert DiscreteNash(cfg).time_model == "discrete" and not DiscreteNash(cfg).precise
