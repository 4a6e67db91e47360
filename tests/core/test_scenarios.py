"""Tests of the scenario library (platoon_env.core.scenarios)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import PlatoonConfig, PlatoonParallelEnv, make_config
from platoon_env.core.initial_states import sample_initial_states
from platoon_env.core.scenarios import PAPER_INITIAL_STATE, SCENARIOS, leader_profile


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_builds_runs_and_takes_overrides(name: str) -> None:
    cfg = SCENARIOS[name]()
    assert isinstance(cfg, PlatoonConfig)
    assert cfg.name == name
    assert make_config(name) == cfg
    over = make_config(name, collision_avoidance="running", dt=0.2, omega=2.0)
    assert over.collision_avoidance == "running" and over.dt == 0.2
    assert over.omega == (2.0,) * over.n_followers
    if cfg.leader_accel is not None:  # the profile is rebuilt on the new grid
        assert len(over.leader_accel) == over.n_steps  # type: ignore[arg-type]
    env = PlatoonParallelEnv(over)
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(1, np.float32) for a in env.agents})


def test_paper_example_is_the_paper() -> None:
    cfg = SCENARIOS["paper_example"]()
    np.testing.assert_array_equal(cfg.x0, np.array(PAPER_INITIAL_STATE))
    assert cfg.omega == (6.0, 3.0, 8.0, 5.0) and cfg.mu == (12.0, 10.0, 1.0, 5.0)
    assert cfg.horizon == 10.0 and cfg.leader_accel is None


def test_random_scenario_distribution_is_seeded_and_as_documented() -> None:
    cfg = SCENARIOS["paper_random"]()
    assert cfg.init_noise == (0.5, 0.5, 0.3)
    a = sample_initial_states(cfg, np.random.default_rng(3), 4000)
    b = sample_initial_states(cfg, np.random.default_rng(3), 4000)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[:, 0], np.broadcast_to(cfg.x0[0], (4000, 3)))
    dev = a[:, 1:] - cfg.x0[None, 1:]
    np.testing.assert_allclose(dev.std(axis=0), np.broadcast_to([0.5, 0.5, 0.3], (4, 3)),
                               rtol=0.06)
    np.testing.assert_allclose(dev.mean(axis=0), 0.0, atol=0.05)
    gaps = a[:, :-1, 0] - a[:, 1:, 0]
    assert np.all(gaps > 1.0)
    e1, e2 = PlatoonParallelEnv(cfg), PlatoonParallelEnv(cfg)
    e1.reset(seed=7)
    e2.reset(seed=7)
    np.testing.assert_array_equal(e1.sim_state.x, e2.sim_state.x)
    e2.reset(seed=8)
    assert not np.array_equal(e1.sim_state.x, e2.sim_state.x)


def test_closing_in() -> None:
    cfg = SCENARIOS["closing_in"]()
    x0 = cfg.x0
    assert np.all(x0[1:, 1] > x0[0, 1])  # followers faster than the leader
    gaps = x0[:-1, 0] - x0[1:, 0]
    assert np.all((gaps > np.array(cfg.safe_distance)) & (gaps < np.array(cfg.spacing)))


@pytest.mark.parametrize("name,dv", [("leader_braking", -8.0), ("leader_accelerating", 6.0),
                                     ("stop_and_go", 0.0)])
def test_leader_profiles(name: str, dv: float) -> None:
    """The leader's commanded speed change is sum(u_0) dt; its lagged speed follows:
    tau a' + a = u gives v(T) - v(0) = dt sum_k u_0[k] - tau (a(T) - a(0))."""
    cfg = SCENARIOS[name]()
    u0 = np.array(cfg.leader_accel)
    assert u0.sum() * cfg.dt == pytest.approx(dv)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(1, np.float32) for a in env.agents})
    _, v_end, a_end = env.sim_state.x[0, 0]
    assert v_end - cfg.x0[0, 1] + cfg.leader_tau * a_end == pytest.approx(dv, abs=1e-9)
    assert abs(a_end) < 0.02  # the lag has (nearly) died out by T


def test_leader_profile_grid() -> None:
    u = leader_profile(((1.0, 3.0, -4.0),), horizon=10.0, dt=0.1)
    assert u.shape == (100,)
    assert np.count_nonzero(u) == 20 and u[10] == -4.0 and u[9] == 0.0 and u[30] == 0.0


def test_heterogeneous_lags() -> None:
    cfg = SCENARIOS["heterogeneous_lags"]()
    assert cfg.tau == (0.2, 0.5, 1.0, 1.5) and not cfg.homogeneous


@pytest.mark.parametrize("name,collides", [
    ("paper_example", False), ("paper_random", False), ("closing_in", True),
    ("leader_braking", True), ("leader_accelerating", True), ("stop_and_go", True),
    ("heterogeneous_lags", False), ("long_platoon", False),
])
def test_does_the_quadratic_nash_collide(name: str, collides: bool) -> None:
    """The exact Nash of the collision-free PI (eq. cost), integrated in the env: the
    documented answer of docs/collision_avoidance.md."""
    from platoon_env.baselines.collision import solve_collision_nash

    cfg = SCENARIOS[name](dt=0.1)
    sol = solve_collision_nash(cfg, mode="off")
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=None if cfg.random_init else 0, options={"initial_state": cfg.x0})
    for k in range(cfg.n_steps):
        _, _, _, _, infos = env.step(env.inputs_to_actions(sol.u[k]))
    assert any(infos[a]["collided"] for a in env.possible_agents) == collides
