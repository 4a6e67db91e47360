"""The reference step (platoon_env.core.step) against an independent reference (scipy's
expm and solve_ivp of the continuous dynamics), and each fast path of the env against it:
the fused batched step (platoon_env.core.sim.step) and the Python-float step of one platoon
(platoon_env.core.sim_scalar.one_step), on random configs covering every effort, collision
mode and reward mode, with the information options (sensor noise, V2V delay and loss,
topologies) driving the inputs of a closed loop: both sides get the same realised inputs.

The state update and the accumulated PI terms are the same operations on both sides and
are compared bit for bit; the terminal cost (an einsum in the sim), the shaping potential
(another association of the free response) and the reward to RTOL of their scale.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from platoon_env.core import information, sim
from platoon_env.core import sim_scalar as sim_one
from platoon_env.core import step as ref
from platoon_env.core.config import TOPOLOGIES, PlatoonConfig
from platoon_env.core.model import Model, model_of

RTOL = 1e-12
COMBOS = list(itertools.product(("absolute", "relative"), ("off", "terminal", "running"),
                                ("terminal", "shaped")))
SEEDS = (0, 1)


def _random_config(rng: np.random.Generator, effort: str, ca: str, reward_mode: str
                   ) -> PlatoonConfig:
    """A random config of the given modes: 1-5 followers, shared or distinct lags, a
    moving leader or not, a collision penalty or not, and random information options."""
    n = int(rng.integers(1, 6))
    shared = bool(rng.random() < 0.4)
    tau: float | tuple[float, ...] = (float(rng.uniform(0.2, 1.0)) if shared
                                      else tuple(rng.uniform(0.2, 1.0, n).tolist()))
    leader_tau = tau if isinstance(tau, float) else float(rng.uniform(0.2, 1.0))
    dt = float(rng.choice([0.05, 0.1, 0.2]))
    K = int(rng.integers(3, 9))
    spacing = rng.uniform(1.5, 4.0, n)
    safe = spacing * rng.uniform(0.2, 0.8, n)
    x0 = np.zeros((n + 1, 3))
    x0[0] = [0.0, rng.uniform(15.0, 25.0), rng.uniform(-1.0, 1.0)]
    gaps = safe + rng.uniform(0.1, 1.0, n) * (1.6 * spacing - safe)
    x0[1:, 0] = -np.cumsum(gaps)
    x0[1:, 1] = x0[0, 1] + rng.uniform(-3.0, 3.0, n)
    x0[1:, 2] = rng.uniform(-1.0, 1.0, n)
    return PlatoonConfig(
        n_followers=n, tau=tau, leader_tau=leader_tau, spacing=tuple(spacing.tolist()),
        safe_distance=tuple(safe.tolist()), omega=tuple(rng.uniform(1.0, 10.0, n).tolist()),
        mu=tuple(rng.uniform(0.5, 10.0, n).tolist()), epsilon=float(rng.uniform(0.05, 0.5)),
        horizon=K * dt, dt=dt, initial_state=x0,
        leader_accel=None if rng.random() < 0.3 else tuple(rng.uniform(-2, 2, K).tolist()),
        effort=effort, collision_avoidance=ca, reward_mode=reward_mode,  # type: ignore[arg-type]
        collision_penalty=0.0 if rng.random() < 0.3 else float(rng.uniform(0.5, 3.0)),
        terminate_on_collision=bool(rng.random() < 0.5),
        sensor_noise=(0.0, 0.0, 0.0) if rng.random() < 0.3
        else tuple(rng.uniform(0.0, 0.3, 3).tolist()),
        v2v_delay=int(rng.integers(0, 3)),
        packet_loss=float(rng.choice([0.0, 0.3])),
        topology=str(rng.choice(TOPOLOGIES)),  # type: ignore[arg-type]
        reward_scale=1.0 if rng.random() < 0.5 else float(rng.uniform(0.5, 400.0)),
    )


def _inputs(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A feedback law on the (imperfect) observation plus large random inputs, so that
    followers close in and collide in some steps: (..., N) [m/s^2]."""
    o = obs.astype(float)
    return 2.0 * o[..., 0] + 3.0 * o[..., 1] + 0.5 * o[..., 2] + rng.uniform(-8, 8, o.shape[:-1])


def _closing(cfg: PlatoonConfig, x0: np.ndarray) -> np.ndarray:
    """x0 (N+1, 3) with follower 1 0.05 m outside r_1 and closing on the leader at 5 m/s:
    it collides on the first step (a copy)."""
    x = np.array(x0, dtype=float)
    x[1, 0] = x[0, 0] - cfg.safe_distance[0] - 0.05  # type: ignore[index]
    x[1, 1] = x[0, 1] + 5.0
    return x


def _leader_u(model: Model, k: np.ndarray) -> np.ndarray:
    return model.leader_u[np.minimum(k, model.n_steps - 1)]


def _assert_close(actual: object, desired: object, scale: object, what: str) -> float:
    """|actual - desired| <= RTOL * max(|desired|, scale) elementwise; returns the largest
    relative error."""
    a, d = np.asarray(actual, dtype=float), np.asarray(desired, dtype=float)
    s = np.maximum(np.abs(d), np.abs(np.asarray(scale, dtype=float)))
    err = float(np.max(np.abs(a - d) / np.where(s > 0, s, 1.0), initial=0.0))
    assert err <= RTOL, f"{what}: relative error {err:.3g} > {RTOL}"
    return err


def _assert_equal(actual: object, desired: object, what: str) -> None:
    a, d = np.asarray(actual, dtype=float), np.asarray(desired, dtype=float)
    assert a.shape == d.shape and a.tobytes() == d.tobytes(), (
        f"{what}: not bit for bit, largest difference {np.max(np.abs(a - d)):.3g}")


def _check_step(model: Model, before: tuple[np.ndarray, ...], after: tuple[np.ndarray, ...],
                reward: object, r_state: ref.State, r_next: ref.State,
                inc: ref.PIIncrement) -> None:
    """One fast-path step against the reference: states and the accumulated PI terms
    (effort, collision, penalty, terminal, as ``before`` + increment = ``after``) bit for
    bit, except the terminal cost; the reward (and the potential, shaped) to RTOL."""
    x, effort, collision, penalty, terminal = after
    _assert_equal(x, r_next.x, "state")
    _assert_equal(effort, before[1] + inc.effort, "effort")
    _assert_equal(collision, before[2] + inc.collision, "collision term")
    _assert_equal(penalty, before[3] + inc.penalty, "collision penalty")
    _assert_close(terminal, before[4] + inc.terminal, 0.0, "terminal cost")
    r_ref = ref.reward(model, r_state, r_next, inc)
    scale = np.abs(inc.effort) + np.abs(inc.collision) + np.abs(inc.penalty) + np.abs(
        inc.terminal)
    if model.config.reward_mode == "shaped":
        scale = scale + np.abs(ref.potential(model, r_state)) + np.abs(
            ref.potential(model, r_next))
    _assert_close(reward, r_ref, scale, "reward")


def _sim_terms(s: sim.SimState) -> tuple[np.ndarray, ...]:
    return (s.x, s.effort, s.collision_cost, s.penalty, s.terminal)


@pytest.mark.parametrize(("effort", "ca", "reward_mode"), COMBOS)
@pytest.mark.parametrize("seed", SEEDS)
def test_batched_sim_step_is_the_reference_step(effort: str, ca: str, reward_mode: str,
                                                seed: int) -> None:
    """sim.step (one fused pass over B platoons) against step.step on the same inputs:
    an episode with every platoon at the same step, then one in which platoon 0 is reset
    after the first step (platoons at different steps: the per-platoon path of the free
    response); the shaping potential of every state against step.potential."""
    rng = np.random.default_rng([seed, *map(len, (effort, ca, reward_mode))])
    cfg = _random_config(rng, effort, ca, reward_mode)
    model = model_of(cfg)
    B = 3
    entered = False
    for desync in (False, True):
        x0 = np.repeat(cfg.x0[None], B, axis=0)
        x0[:, 1:] += 0.05 * rng.standard_normal((B, cfg.n_followers, 3))
        x0[0] = _closing(cfg, x0[0])
        state = sim.init(model, x0)
        r_state = ref.State(state.x.copy(), state.k.copy())
        info = (information.init(model, state.x, information.draw(model, rng, B, step=False))
                if cfg.imperfect_information else None)
        for k in range(cfg.n_steps):
            if desync and k == 1:  # platoon 0 reset (as a vector env does): one step behind
                fresh = sim.init(model, x0[:1])
                state = sim.SimState._make(np.concatenate([f0, f[1:]])
                                           for f0, f in zip(fresh, state, strict=True))
                r_state = ref.State(state.x.copy(), state.k.copy())
            if reward_mode == "shaped":
                _assert_close(state.potential, ref.potential(model, r_state), 0.0, "potential")
            u = _inputs(sim.observe(model, state, info), rng)
            res = sim.step(model, state, u)
            r_next, inc = ref.step(model, r_state, u, _leader_u(model, r_state.k))
            _check_step(model, _sim_terms(state), _sim_terms(res.state), res.reward,
                        r_state, r_next, inc)
            np.testing.assert_array_equal(res.state.k, r_next.k)
            entered |= bool(np.any(inc.penalty > 0))
            state, r_state = res.state, r_next
            if info is not None:
                info = information.step(model, info, state.x, state.u_prev, state.k,
                                        information.draw(model, rng, B))
    if cfg.collision_penalty > 0:
        assert entered  # follower 1 of platoon 0 collides on the first step


@pytest.mark.parametrize(("effort", "ca", "reward_mode"), COMBOS)
@pytest.mark.parametrize("seed", SEEDS)
def test_float_path_one_step_is_the_reference_step(effort: str, ca: str, reward_mode: str,
                                                   seed: int) -> None:
    """sim_scalar.one_step (one platoon on Python floats) against step.step on the same
    inputs, over whole episodes."""
    rng = np.random.default_rng([seed, 7, *map(len, (effort, ca, reward_mode))])
    cfg = _random_config(rng, effort, ca, reward_mode)
    model = model_of(cfg)

    def terms(o: sim_one.OneState) -> tuple[np.ndarray, ...]:
        return (np.array([o.p, o.v, o.a]).T, np.array(o.effort), np.array(o.collision_cost),
                np.array(o.penalty), np.array(o.terminal))

    entered = False
    for episode in range(2):
        x0 = _closing(cfg, cfg.x0) if episode else cfg.x0.copy()
        state = sim.init(model, x0[None])
        one = sim_one.one_state(state)
        r_state = ref.State(x0, np.asarray(0))
        fields = sim_one.one_fields(model, one)
        info = (information.init(model, state.x, information.draw(model, rng, step=False))
                if cfg.imperfect_information else None)
        for _ in range(cfg.n_steps):
            if reward_mode == "shaped":
                _assert_close(one.potential, ref.potential(model, r_state), 0.0, "potential")
            obs = sim_one.one_observation(model, one, fields, info)
            u = _inputs(obs, rng)
            new, reward, _, fields = sim_one.one_step(model, one, u.tolist())
            r_next, inc = ref.step(model, r_state, u, _leader_u(model, r_state.k))
            _check_step(model, terms(one), terms(new), reward, r_state, r_next, inc)
            assert new.k == int(r_next.k)
            entered |= bool(np.any(inc.penalty > 0))
            one, r_state = new, r_next
            if info is not None:
                s = sim_one.batch_of_one(one)
                info = information.step(model, info, s.x, s.u_prev, s.k,
                                        information.draw(model, rng))
    if cfg.collision_penalty > 0:
        assert entered  # follower 1 collides on the first step of episode 1


# ---------------------------------------------------------------- independent references


def _continuous(tau: float) -> tuple[np.ndarray, np.ndarray]:
    """A, B of p' = v, v' = a, tau a' + a = u, written out here."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])
    return A, np.array([0.0, 0.0, 1.0 / tau])


def _hetero_config(**kw: object) -> PlatoonConfig:
    base: dict[str, object] = dict(
        n_followers=3, tau=(0.3, 0.7, 0.45), leader_tau=0.9, spacing=(2.0, 3.0, 2.5),
        safe_distance=(1.0, 1.5, 0.5), omega=(3.0, 5.0, 8.0), mu=(10.0, 4.0, 2.0),
        horizon=1.2, dt=0.1, leader_accel=tuple(np.linspace(-1.0, 1.5, 12).tolist()),
        initial_state=[[0.0, 20.0, 0.0], [-4.0, 19.0, 0.5], [-8.0, 21.0, -0.3],
                       [-11.0, 20.5, 0.2]],
    )
    base.update(kw)
    return PlatoonConfig(**base)  # type: ignore[arg-type]


def test_reference_step_is_the_exact_zoh_map() -> None:
    """x(k+1) of step.step equals expm([[A_i, B_i], [0, 0]] dt) applied to (x_i, u_i) per
    vehicle (leader included), on random states, inputs and a batch axis."""
    cfg = _hetero_config()
    model = model_of(cfg)
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 5.0, (4, cfg.n_vehicles, 3))
    u = rng.uniform(-5.0, 5.0, (4, cfg.n_followers))
    u0 = rng.uniform(-2.0, 2.0, 4)
    nxt, _ = ref.step(model, ref.State(x, np.zeros(4, dtype=np.int64)), u, u0)
    u_all = np.concatenate([u0[:, None], u], axis=1)
    for i, tau in enumerate(model.tau):
        A, Bv = _continuous(float(tau))
        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = A * cfg.dt, Bv * cfg.dt
        E = scipy.linalg.expm(M)
        want = x[:, i] @ E[:3, :3].T + u_all[:, i, None] * E[:3, 3]
        _assert_close(nxt.x[:, i], want, np.abs(x[:, i]).max(), f"vehicle {i}")


@pytest.mark.parametrize("effort", ["absolute", "relative"])
def test_reference_episode_against_solve_ivp(effort: str) -> None:
    """An episode of step.step against scipy's solve_ivp of the continuous dynamics with
    the effort integral as extra states, under piecewise-constant inputs: the states on
    the grid, the effort and terminal PI terms; the running collision term against the
    trapezoidal rule of c_i(y) on the grid, written out here; the shaping potential
    against expm(A s) x."""
    cfg = _hetero_config(effort=effort, collision_avoidance="running")
    model = model_of(cfg)
    n1, n = cfg.n_vehicles, cfg.n_followers
    rng = np.random.default_rng(11)
    U = rng.uniform(-3.0, 3.0, (cfg.n_steps, n))
    tau = model.tau

    def rhs(_: float, z: np.ndarray, u_all: np.ndarray) -> np.ndarray:
        x = z[: 3 * n1].reshape(n1, 3)
        dx = np.stack([x[:, 1], x[:, 2], (u_all - x[:, 2]) / tau], axis=1)
        e = u_all[1:] ** 2 if effort == "absolute" else (u_all[:-1] - u_all[1:]) ** 2
        return np.concatenate([dx.ravel(), e])

    z = np.concatenate([cfg.x0.ravel(), np.zeros(n)])
    state = ref.State(cfg.x0.copy(), np.asarray(0))
    totals = {f: np.zeros(n) for f in ref.PIIncrement._fields}
    xs = [cfg.x0.copy()]
    for k in range(cfg.n_steps):
        u_all = np.concatenate([[model.leader_u[k]], U[k]])
        z = scipy.integrate.solve_ivp(rhs, (0.0, cfg.dt), z, args=(u_all,), method="DOP853",
                                      rtol=1e-12, atol=1e-12).y[:, -1]
        state, inc = ref.step(model, state, U[k], model.leader_u[k])
        for f in totals:
            totals[f] += getattr(inc, f)
        xs.append(state.x)
        _assert_close(state.x, z[: 3 * n1].reshape(n1, 3), 1.0, f"x at step {k + 1}")
        # (solve_ivp's own accuracy, not RTOL, bounds these)
    x_T = z[: 3 * n1].reshape(n1, 3)
    y_T = x_T[:-1] - x_T[1:]
    y_T[:, 0] -= cfg.spacing
    np.testing.assert_allclose(totals["effort"], z[3 * n1:], rtol=1e-9)
    np.testing.assert_allclose(totals["terminal"], np.asarray(cfg.omega) * (y_T**2).sum(1),
                               rtol=1e-9)
    assert not totals["penalty"].any()
    # running collision term: dt (sum_k c(y_k) - (c_0 + c_K) / 2)
    traj = np.array(xs)
    y = traj[:, :-1] - traj[:, 1:]
    y[..., 0] -= cfg.spacing
    shifted = y.copy()
    shifted[..., 0] += np.asarray(cfg.spacing) - np.asarray(cfg.safe_distance)
    c = 1.0 / (np.asarray(cfg.mu) * (shifted**2).sum(-1) + cfg.epsilon)
    trap = cfg.dt * (c.sum(0) - 0.5 * (c[0] + c[-1]))
    _assert_close(totals["collision"], trap, 0.0, "running collision term")
    # the potential: minus omega |yhat|^2, yhat from expm(A_i s) x_i, s = T - t_k
    for k in (0, 5, cfg.n_steps):
        s = cfg.horizon - k * cfg.dt if k < cfg.n_steps else 0.0
        free = np.array([scipy.linalg.expm(_continuous(float(t))[0] * s) @ xi
                         for t, xi in zip(tau, traj[k], strict=True)])
        yhat = free[:-1] - free[1:]
        yhat[:, 0] -= cfg.spacing
        want = -np.asarray(cfg.omega) * (yhat**2).sum(1)
        got = ref.potential(model, ref.State(traj[k], np.asarray(k)))
        _assert_close(got, want, np.abs(want).max(), f"potential at step {k}")


def test_reference_penalty_and_terminal_terms_by_hand() -> None:
    """The collision penalty is paid on the step a gap falls below r_i (not while it
    stays below), and the terminal terms (omega |y(T)|^2, c(y(T)) with terminal
    collision avoidance) only on the last step: a platoon driven into a collision."""
    cfg = _hetero_config(collision_avoidance="terminal", collision_penalty=2.5)
    model = model_of(cfg)
    x = np.array(cfg.x0)
    x[1, :2] = [-1.1, 25.0]  # 0.1 m outside r_1, closing at 5 m/s
    state = ref.State(x, np.asarray(0))
    paid = []
    for k in range(cfg.n_steps):
        state, inc = ref.step(model, state, np.zeros(cfg.n_followers), 0.0)
        paid.append(inc.penalty[0])
        last = k == cfg.n_steps - 1
        assert bool(np.all(inc.terminal > 0)) == last
        assert bool(np.all(inc.collision > 0)) == last
        if not last:
            assert not inc.terminal.any() and not inc.collision.any()
    assert paid[0] == 2.5 and not any(paid[1:])  # entered once, then stayed inside
    gap = state.x[0, 0] - state.x[1, 0]
    assert gap < cfg.safe_distance[0]  # type: ignore[index]


@pytest.mark.parametrize("seed", SEEDS)
def test_sim_free_errors_is_the_reference_free_response(seed: int) -> None:
    """sim.free_errors (the fused form on the sim's flat rows, another association of
    the same sums) against step.free_errors, to RTOL of the summed terms' scale,
    for platoons at different steps, shared and distinct lags, up to and past K."""
    rng = np.random.default_rng([seed, 11])
    for ca in ("off", "terminal"):
        cfg = _random_config(rng, "absolute", ca, "shaped")
        model = model_of(cfg)
        B = 5
        x = np.repeat(cfg.x0[None], B, axis=0) + rng.standard_normal(
            (B, cfg.n_followers + 1, 3))
        k = rng.integers(0, cfg.n_steps + 2, B)
        want = ref.free_errors(model, ref.State(x, k))
        # the summed terms p + s v + c0 a, c0 <= tau s <= T, are at most this large
        scale = (1.0 + 2.0 * cfg.horizon) * np.abs(x).max()
        _assert_close(sim.free_errors(model, x, k), want, scale, "free response")
