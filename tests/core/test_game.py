"""platoon_env.core.game, and the env's PI against the paper's equations written out here
independently (own expm integration of eq. (dynamics), own J_i of eq. (cost)/(cost-col)),
never through game.py or sim.py."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from platoon_env import PlatoonParallelEnv
from platoon_env.core import game
from platoon_env.core.scenarios import make_config, paper_example


def _zoh(tau: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    M = np.zeros((4, 4))
    M[0, 1] = M[1, 2] = 1.0
    M[2, 2] = -1.0 / tau
    M[2, 3] = 1.0 / tau
    E = scipy.linalg.expm(M * dt)
    return E[:3, :3], E[:3, 3]


def _paper_pi(cfg, x0: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """J_i from eq. (cost) / (cost-col) for inputs u (K, N+1) held over each step:
    returns (J (N,), trajectory (K+1, N+1, 3))."""
    K, N, dt = cfg.n_steps, cfg.n_followers, cfg.dt
    taus = [cfg.leader_tau, *cfg.tau]
    x = np.zeros((K + 1, N + 1, 3))
    x[0] = x0
    for v in range(N + 1):
        Ad, Bd = _zoh(taus[v], dt)
        for k in range(K):
            x[k + 1, v] = Ad @ x[k, v] + Bd * u[k, v]
    J = np.zeros(N)
    for i in range(1, N + 1):
        d, r, om, mu = cfg.spacing[i - 1], cfg.safe_distance[i - 1], cfg.omega[i - 1], cfg.mu[i - 1]
        dhat, rhat = np.array([d, 0.0, 0.0]), np.array([r, 0.0, 0.0])
        y = x[:, i - 1] - x[:, i] - dhat  # (K+1, 3)
        w = u[:, i] if cfg.effort == "absolute" else u[:, i - 1] - u[:, i]
        J[i - 1] = om * y[-1] @ y[-1] + dt * np.sum(w * w)
        c = 1.0 / (mu * np.sum((y + dhat - rhat) ** 2, axis=1) + cfg.epsilon)
        if cfg.collision_avoidance == "terminal":
            J[i - 1] += c[-1]
        elif cfg.collision_avoidance == "running":
            J[i - 1] += scipy.integrate.trapezoid(c, dx=dt)
    return J, x


CASES = [
    paper_example(dt=0.1),
    paper_example(dt=0.1, effort="relative", collision_avoidance="terminal"),
    make_config("heterogeneous_lags", collision_avoidance="running"),
    make_config("leader_braking", effort="relative", reward_mode="shaped"),
    make_config("stop_and_go", collision_avoidance="terminal", action_scale="normalized",
                u_max=6.0),
]


@pytest.mark.parametrize("cfg", CASES, ids=lambda c: f"{c.name}-{c.effort}-{c.collision_avoidance}")
def test_env_pi_and_return_equal_the_papers_J(cfg) -> None:
    """The env's info["pi"] and the return (-J_i, plus the shaping offset in shaped mode)
    equal J_i of the paper's equations for the inputs the env applied; the leader's
    command u_0[k] is applied on step k (the leader profiles test this)."""
    env = PlatoonParallelEnv(cfg)
    rng = np.random.default_rng(5)
    obs, infos = env.reset(seed=3)
    x0 = env.sim_state.x[0].copy()
    hi = float(env.action_space(env.possible_agents[0]).high[0])
    acts = rng.uniform(-min(hi, 2.0), min(hi, 2.0), size=(cfg.n_steps, cfg.n_followers))
    ret = np.zeros(cfg.n_followers)
    for k in range(cfg.n_steps):
        obs, rew, _, _, infos = env.step(
            {a: acts[k, i : i + 1].astype(np.float32) for i, a in enumerate(env.possible_agents)})
        ret += [rew[a] for a in env.possible_agents]
    assert not env.agents
    scale = cfg.u_max if cfg.action_scale == "normalized" else 1.0
    u = np.zeros((cfg.n_steps, cfg.n_vehicles))
    u[:, 0] = 0.0 if cfg.leader_accel is None else cfg.leader_accel
    u[:, 1:] = acts.astype(np.float32).astype(np.float64) * scale
    J, x = _paper_pi(cfg, x0, u)
    np.testing.assert_allclose(env.sim_state.x[0], x[-1], rtol=1e-10, atol=1e-8)
    pi = np.array([infos[a]["pi"] for a in env.possible_agents])
    np.testing.assert_allclose(pi, J, rtol=1e-9)
    offset = np.array([infos[a]["shaping_offset"] for a in env.possible_agents])
    if cfg.reward_mode == "terminal":
        np.testing.assert_array_equal(offset, 0.0)
    np.testing.assert_allclose(ret, -J + offset, rtol=1e-9, atol=1e-9 * np.abs(J).max())


def test_collision_penalty_is_charged_once_per_entry() -> None:
    """collision_penalty is paid at the onset of each collision, not on every step in it."""
    cfg = make_config("closing_in", collision_penalty=7.0)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=0)
    entries = np.zeros(cfg.n_followers)
    steps_in = np.zeros(cfg.n_followers)
    prev = env.sim_state.in_collision[0].copy()
    while env.agents:
        env.step({a: np.zeros(1, dtype=np.float32) for a in env.agents})
        now = env.sim_state.in_collision[0]
        entries += now & ~prev
        steps_in += now
        prev = now.copy()
    # zero input in closing_in collides, and stays in collision for several steps
    assert entries.sum() >= 1 and steps_in.sum() > entries.sum()
    np.testing.assert_allclose(env.sim_state.penalty[0], 7.0 * entries)


def test_collision_term_and_risk_written_out() -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(size=(7, 4, 3))
    d, r = np.array([2.0, 2.5, 3.0, 2.0]), np.array([1.0, 0.5, 1.5, 0.2])
    mu, eps = np.array([12.0, 10.0, 1.0, 5.0]), 0.1
    shifted = y.copy()
    shifted[..., 0] += d - r
    c = 1.0 / (mu * np.sum(shifted**2, axis=-1) + eps)
    np.testing.assert_allclose(game.collision_term(y, d, r, mu, eps), c, rtol=1e-14)
    np.testing.assert_allclose(game.collision_risk(y, d, r, mu, eps), c**2, rtol=1e-14)


def test_errors_gaps_effort_trapezoid_total() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, 4, 3))
    d = np.array([2.0, 3.0, 4.0])
    y = game.errors(x, d)
    for i in range(1, 4):
        np.testing.assert_array_equal(y[:, i - 1], x[:, i - 1] - x[:, i] - [d[i - 1], 0, 0])
    np.testing.assert_array_equal(game.gaps(x), x[:, :-1, 0] - x[:, 1:, 0])
    u = rng.normal(size=(6, 4))
    np.testing.assert_array_equal(game.effort_rate(u, "absolute"), u[:, 1:] ** 2)
    np.testing.assert_array_equal(game.effort_rate(u, "relative"), (u[:, :-1] - u[:, 1:]) ** 2)
    c = rng.normal(size=(11, 3))
    np.testing.assert_allclose(game.trapezoid(c, 0.3), scipy.integrate.trapezoid(c, dx=0.3, axis=0),
                               rtol=1e-13)
    e, t, k, p = (rng.normal(size=3) for _ in range(4))
    np.testing.assert_array_equal(game.pi_total(e, t, k), e + t + k)
    np.testing.assert_array_equal(game.pi_total(e, t, k, p), e + t + k + p)
    om = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(game.terminal_error_cost(y[0], om), om * np.sum(y[0] ** 2, axis=-1))


def test_long_double_spacing_and_safe_distance_computed_in_float64() -> None:
    """spacing and safe_distance wider than float64 (np.longdouble) are rounded to float64
    on entry: errors and the collision term give float64 and the bits of the float64
    values (the cast kept the long double in y_p - d and (y_p + d - r)^2)."""
    rng = np.random.default_rng(2)
    x = rng.normal(size=(50, 4, 3))
    d, r = np.array([2.0, 3.0, 4.0]), np.array([1.0, 0.5, 1.5])
    d_ld = d.astype(np.longdouble) + np.spacing(d).astype(np.longdouble) / 4  # rounds to d
    r_ld = r.astype(np.longdouble) + np.spacing(r).astype(np.longdouble) / 4
    assert np.all(d_ld != d) and np.all(d_ld.astype(float) == d)
    y = game.errors(x, d)
    mu = np.array([12.0, 10.0, 1.0])
    for got, want in ((game.errors(x, d_ld), y),
                      (game.collision_term(y, d_ld, r, mu, 0.1),
                       game.collision_term(y, d, r, mu, 0.1)),
                      (game.collision_term(y, d, r_ld, mu, 0.1),
                       game.collision_term(y, d, r, mu, 0.1))):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, want)


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.core.game that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


def test_collision_offset_is_a_float64_copy() -> None:
    from platoon_env.core import game

    y = np.array([[0.1, -0.2, 0.3]], np.float32)
    z = game.collision_offset(y, 1.0 / 3.0)
    assert z.dtype == np.float64 and z is not y
    np.testing.assert_array_equal(z, [[float(y[0, 0]) + 1.0 / 3.0, float(y[0, 1]),
                                       float(y[0, 2])]])
    np.testing.assert_array_equal(y, np.array([[0.1, -0.2, 0.3]], np.float32))


# ---------------------------------------------------------------- numpy and JAX arrays


def test_errors_and_collision_term_give_numpy_and_jax_the_same_values() -> None:
    """errors, collision_offset, collision_value and collision_term are written once for
    any Array-API namespace; numpy's in-place form (which keeps the input's memory
    layout) against the concatenating form JAX arrays take, on C-ordered and transposed
    (non-contiguous) numpy inputs: the same values (errors and offsets exactly, c to
    1e-15 relative: numpy and XLA may sum |z|^2 in another order), float64 under x64."""
    jax = pytest.importorskip("jax")
    jnp = jax.numpy
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        rng = np.random.default_rng(8)
        spacing, safe = np.array([7.0, 6.5, 8.0, 7.5]), np.array([2.0, 1.5, 2.5, 1.0])
        mu = np.array([10.0, 4.0, 2.0, 1.0])
        for x in (rng.normal(size=(6, 5, 3)) * 4,
                  np.asarray(rng.normal(size=(3, 6, 5)) * 4).transpose(1, 2, 0)):
            y = game.errors(x, spacing)
            assert np.argsort(y.strides).tolist() == np.argsort(x.strides).tolist()  # layout
            jy = game.errors(jnp.asarray(x), jnp.asarray(spacing))
            np.testing.assert_array_equal(np.asarray(jy), y)
            np.testing.assert_array_equal(np.asarray(game.errors(jnp.asarray(x), spacing)), y)
            z = game.collision_offset(y, spacing - safe)
            np.testing.assert_array_equal(
                np.asarray(game.collision_offset(jy, jnp.asarray(spacing - safe))), z)
            c = game.collision_term(y, spacing, safe, mu, 0.1)
            assert c.shape == (6, 4)
            np.testing.assert_allclose(game.collision_value(z, mu, 0.1), c, rtol=0, atol=0)
            np.testing.assert_allclose(
                np.asarray(game.collision_term(jy, spacing, safe, jnp.asarray(mu), 0.1)), c,
                rtol=1e-15)
            np.testing.assert_allclose(
                np.asarray(game.collision_value(jnp.asarray(z), mu, 0.1)), c, rtol=1e-15)
        point = game.collision_offset(np.array([0.5, -1.0, 2.0]), 1.5)  # one point (3,)
        np.testing.assert_array_equal(
            np.asarray(game.collision_offset(jnp.array([0.5, -1.0, 2.0]), 1.5)), point)
        assert game.collision_value(point, 3.0, 0.1).shape == ()
    finally:
        jax.config.update("jax_enable_x64", old)
