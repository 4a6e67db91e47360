"""Tests written to kill the survivors of the mutation run of the core (issue 13, item
10; docs/testing.md lists every survivor and the test that kills it, or why it is an
equivalent mutant). Each test checks documented behaviour against a reference written
out here (a hand computation, scipy, an independent env), through public APIs only, so
that the core can be restructured under them.

Sections follow the mutated modules: sim, sim_one, game, batch, vector, rl.vec_env,
nashconv and best_response, baselines.nash, baselines.paper.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
import scipy.linalg

from platoon_env import PlatoonConfig, PlatoonParallelEnv, paper_example, paper_random
from platoon_env.core import game, initial_states, sim
from platoon_env.core import sim_scalar as sim_one
from platoon_env.core.model import model_of
from platoon_env.envs.batch import PlatoonBatch, check_initial_states


def _warned_at_the_caller(filename: str) -> bool:
    """A warning's stacklevel points at the caller of the API (this file), not at the
    package or pytest; under mutmut every package function is called through its
    trampoline, which then takes the caller's place."""
    return filename == __file__ or filename.endswith("mutmut/mutation/trampoline.py")


def _cfg(**kw: Any) -> PlatoonConfig:
    """Three followers on different lags, a forced leader, every field non-uniform."""
    base: dict[str, Any] = dict(
        n_followers=3, tau=(0.4, 0.7, 0.3), leader_tau=0.9, spacing=(2.0, 3.0, 2.5),
        safe_distance=(1.0, 1.5, 0.5), omega=(3.0, 5.0, 8.0), mu=(10.0, 4.0, 2.0),
        horizon=0.6, dt=0.1, leader_accel=(0.5, -1.0, 2.0, 0.0, -0.5, 1.5),
        initial_state=[[0.0, 20.0, 0.0], [-4.0, 19.0, 0.5], [-8.0, 21.0, -0.3],
                       [-11.0, 20.5, 0.2]],
    )
    base.update(kw)
    return PlatoonConfig(**base)


def _expA(tau: float, s: float) -> np.ndarray:
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])
    return scipy.linalg.expm(A * s)


def _at_step(state: sim.SimState, k: list[int]) -> sim.SimState:
    return state._replace(k=np.asarray(k, dtype=np.int64))


# ---------------------------------------------------------------- platoon_env.core.sim
def test_init_dtypes() -> None:
    """done, in_collision and collided are bool arrays (a float ``done`` broke ``~``
    on the vector env's first step), k is int64, the rest float64."""
    cfg = _cfg()
    s = sim.init(model_of(cfg), np.repeat(cfg.x0[None], 2, axis=0).astype(np.float32))
    for name in ("done", "in_collision", "collided"):
        assert getattr(s, name).dtype == np.bool_, name
    assert s.k.dtype == np.int64
    for name in ("x", "u_prev", "effort", "terminal", "collision_cost", "penalty",
                 "potential", "shaping_offset", "min_gap"):
        assert getattr(s, name).dtype == np.float64, name


def test_a_gap_equal_to_the_safe_distance_is_no_collision() -> None:
    """gap < r_i is a collision (strict), at init and after a step. Positions chosen so
    that the gap is exactly r_i in floating point (standing platoon, zero inputs)."""
    cfg = paper_example(n_followers=2, dt=0.1, safe_distance=1.0, spacing=2.0)
    model = model_of(cfg)
    x = np.zeros((1, 3, 3))
    x[0, :, 0] = [0.0, -1.0, -2.0]  # gaps exactly r = 1 (the config refuses such a start)
    state = sim.init(model, x)
    assert not state.in_collision.any() and not state.collided.any()
    res = sim.step(model, state, np.zeros((1, 2)))
    np.testing.assert_array_equal(res.state.x, x)
    assert not res.state.in_collision.any() and not res.state.collided.any()
    x[0, 2, 0] = np.nextafter(-1.0 - 1.0, 0.0)  # a hair inside: a collision
    assert sim.init(model, x).in_collision[0].tolist() == [False, True]


@pytest.mark.parametrize("ca", ["terminal", "off"])
def test_platoons_ending_at_different_steps(ca: str) -> None:
    """A batch whose platoons are at different steps: the one reaching T pays its
    terminal cost, the others are exactly as if stepped alone (also observed alone)."""
    cfg = _cfg(collision_avoidance=ca, terminate_on_collision=True, collision_penalty=0.5)
    model = model_of(cfg)
    K = cfg.n_steps
    x = np.repeat(cfg.x0[None], 2, axis=0)
    both = _at_step(sim.init(model, x), [K - 1, 0])
    u = np.array([[0.3, -0.2, 0.1], [1.0, -1.0, 0.5]])
    res = sim.step(model, both, u)
    for b in range(2):
        alone = sim.step(model, _at_step(sim.init(model, x[b:b + 1]), [both.k[b]]),
                         u[b:b + 1])
        for f_both, f_alone in zip(res.state, alone.state, strict=True):
            np.testing.assert_array_equal(f_both[b:b + 1], f_alone)
        np.testing.assert_array_equal(res.reward[b:b + 1], alone.reward)
        np.testing.assert_array_equal(res.terminated[b:b + 1], alone.terminated)
        np.testing.assert_array_equal(sim.observe(model, res.state)[b:b + 1],
                                      sim.observe(model, alone.state))
    assert res.terminated.tolist() == [True, False]  # T, and no collision
    assert (res.state.terminal[0] > 0).all() and (res.state.terminal[1] == 0).all()
    if ca == "terminal":
        assert (res.state.collision_cost[1] == 0).all()


def test_terminate_on_collision_per_platoon_and_at_t() -> None:
    """With terminate_on_collision, T still terminates, and a collision terminates its
    own platoon only."""
    cfg = paper_example(dt=0.5, terminate_on_collision=True)
    model = model_of(cfg)
    far = np.array(cfg.x0)
    far[1:, 0] -= 50.0 * np.arange(1, 5)  # no collision in 10 s of zero inputs
    x = np.stack([far, np.array(cfg.x0)])  # platoon 1 collides (the paper's zero input)
    state = sim.init(model, x)
    ended_at = [None, None]
    for k in range(1, cfg.n_steps + 1):
        res = sim.step(model, state, np.zeros((2, 4)))
        for b in range(2):
            if res.terminated[b] and ended_at[b] is None:
                ended_at[b] = k
                assert res.state.in_collision[b].any() or k == cfg.n_steps
        state = res.state._replace(done=np.zeros(2, dtype=bool))
        if all(e is not None for e in ended_at):
            break
    assert ended_at[0] == cfg.n_steps and ended_at[1] < cfg.n_steps


def test_collision_penalty_below_one_in_pi_and_reward() -> None:
    """A penalty of 0.5 is charged once per entry, into the PI and the reward."""
    cfg = paper_example(dt=0.1, collision_penalty=0.5)
    model = model_of(cfg)
    state = sim.init(model, cfg.x0[None])
    for _ in range(cfg.n_steps):
        res = sim.step(model, state, np.zeros((1, 4)))
        entered = res.state.in_collision & ~state.in_collision
        effort = res.state.effort - state.effort
        terminal = res.state.terminal - state.terminal
        np.testing.assert_allclose(res.reward, -(effort + terminal + 0.5 * entered),
                                   rtol=1e-12, atol=1e-12)
        state = res.state
    assert state.penalty.sum() >= 0.5
    np.testing.assert_array_equal(
        sim.pi(state), state.effort + state.terminal + state.collision_cost + state.penalty)


def test_step_past_the_horizon_holds_the_leaders_last_input() -> None:
    cfg = _cfg()
    model = model_of(cfg)
    state = _at_step(sim.init(model, cfg.x0[None]), [cfg.n_steps])
    res = sim.step(model, state, np.zeros((1, 3)))
    assert res.u[0, 0] == cfg.leader_accel[-1]


def test_step_with_changing_batch_sizes() -> None:
    """One model stepping batches of 1, 3 and 1 platoons (per-size tables): each
    platoon as if stepped alone."""
    cfg = _cfg()
    model = model_of(cfg)
    rng = np.random.default_rng(0)
    x = cfg.x0[None] + np.concatenate([np.zeros((3, 1, 3)),
                                       0.1 * rng.standard_normal((3, 3, 3))], axis=1)
    u = rng.uniform(-1, 1, (3, 3))
    alone = [sim.step(model, sim.init(model, x[b:b + 1]), u[b:b + 1]).state.x for b in range(3)]
    three = sim.step(model, sim.init(model, x), u).state.x
    again = sim.step(model, sim.init(model, x[1:2]), u[1:2]).state.x
    for b in range(3):
        np.testing.assert_array_equal(three[b:b + 1], alone[b])
    np.testing.assert_array_equal(again, alone[1])


def test_step_observe_fills_the_buffer_it_is_given() -> None:
    """step_observe(out=buffer) writes the new state's observation fields into that
    buffer (the batch reuses one), every entry of it (the scratch slot of each platoon
    too, so that no stale value stays), and returns it; they are observe()'s of
    step()'s."""
    cfg = _cfg()
    model = model_of(cfg)
    state = sim.init(model, np.repeat(cfg.x0[None], 2, axis=0))
    u = np.array([[0.5, -0.2, 0.1], [0.0, 0.3, -0.4]])
    buffer = sim.fields_buffer(model, 2)
    buffer[:9] = np.nan  # stale values: every entry must be written, scratch slots too
    res, F = sim.step_observe(model, state, u, out=buffer)
    assert F is buffer
    assert np.isfinite(F).all()
    obs = sim.observation(model, res.state, buffer)
    np.testing.assert_array_equal(obs, sim.observe(model, sim.step(model, state, u).state))


def test_free_errors_by_hand() -> None:
    """sim.free_errors: e^{(T-t_k) A_{i-1}} x_{i-1} - e^{(T-t_k) A_i} x_i - d_hat_i, per
    platoon at its own step (clipped to K), the observations' pred_* fields."""
    cfg = _cfg()
    model = model_of(cfg)
    rng = np.random.default_rng(4)
    x = cfg.x0[None] + 0.3 * rng.standard_normal((3, 4, 3))
    k = np.array([0, 2, cfg.n_steps + 3])
    yhat = sim.free_errors(model, x, k)
    assert yhat.shape == (3, 3, 3)
    taus = (cfg.leader_tau, *cfg.tau)
    for b in range(3):
        s = cfg.horizon - cfg.dt * min(int(k[b]), cfg.n_steps)
        for i in range(1, 4):
            ref = (_expA(taus[i - 1], s) @ x[b, i - 1] - _expA(taus[i], s) @ x[b, i]
                   - [cfg.spacing[i - 1], 0.0, 0.0])
            np.testing.assert_allclose(yhat[b, i - 1], ref, rtol=1e-11, atol=1e-11)
    obs = sim.observe(model, sim.init(model, x)._replace(k=k))
    np.testing.assert_array_equal(obs[..., 3:6], yhat.astype(np.float32))


def test_free_errors_at_the_horizon_are_the_errors() -> None:
    """At t = T (and past it) nothing is left to predict: yhat_i = y_i bit for bit, also
    for a platoon at T in a batch whose other platoon is not (the per-platoon path), with
    T - K dt != 0 in floating point (0.6 - 6 * 0.1 = -1.1e-16) and errors of mixed scale."""
    cfg = _cfg()
    model = model_of(cfg)
    rng = np.random.default_rng(9)
    x = np.repeat(cfg.x0[None], 2, axis=0) + 0.3 * rng.standard_normal((2, 4, 3))
    spacing = np.array(cfg.spacing)
    x[0, 1:, 0] = x[0, :-1, 0] - spacing - 1e-3  # y_p = 1e-3
    x[0, 1:, 1] = x[0, :-1, 1] - 5.0  # y_v = 5
    assert cfg.horizon - cfg.dt * cfg.n_steps != 0.0
    for k in ([cfg.n_steps, 2], [cfg.n_steps + 3, 0], [cfg.n_steps, cfg.n_steps]):
        yhat = sim.free_errors(model, x, np.array(k))
        np.testing.assert_array_equal(yhat[0], game.errors(x[0], cfg.spacing))


def test_step_and_free_errors_compute_in_float64() -> None:
    """Inputs wider than float64 (np.longdouble) are rounded on entry: sim.step's state,
    reward and PI terms, step_observe's fields and free_errors are float64 and the bits
    of the float64 inputs."""
    cfg = _cfg()
    model = model_of(cfg)
    rng = np.random.default_rng(10)
    x = np.repeat(cfg.x0[None], 3, axis=0) + 0.3 * rng.standard_normal((3, 4, 3))
    u = rng.uniform(-1.0, 1.0, (3, 3))
    u_ld = u.astype(np.longdouble) + np.spacing(u).astype(np.longdouble) / 4
    x_ld = x.astype(np.longdouble) + np.spacing(x).astype(np.longdouble) / 4
    state = sim.init(model, x)
    want = sim.step(model, state, u)
    for got in (sim.step(model, state, u_ld), sim.step_observe(model, state, u_ld)[0]):
        for name in ("x", "effort", "collision_cost", "penalty", "potential"):
            assert getattr(got.state, name).dtype == np.float64
            np.testing.assert_array_equal(getattr(got.state, name), getattr(want.state, name))
        np.testing.assert_array_equal(got.reward, want.reward)
    np.testing.assert_array_equal(sim.step_observe(model, state, u_ld)[1],
                                  sim.step_observe(model, state, u)[1])
    k = np.array([0, 2, 4])
    got_free = sim.free_errors(model, x_ld, k)
    assert got_free.dtype == np.float64
    np.testing.assert_array_equal(got_free, sim.free_errors(model, x, k))


def test_batched_step_past_the_horizon_with_platoons_apart() -> None:
    cfg = _cfg()
    model = model_of(cfg)
    state = _at_step(sim.init(model, np.repeat(cfg.x0[None], 2, axis=0)), [cfg.n_steps, 0])
    res = sim.step(model, state, np.zeros((2, 3)))
    assert res.u[:, 0].tolist() == [cfg.leader_accel[-1], cfg.leader_accel[0]]


def test_free_errors_with_two_lag_groups() -> None:
    """One lag for the followers, another for the leader (two lag groups): the free
    response of each vehicle on its own lag."""
    cfg = paper_example(dt=0.1, leader_tau=0.9)
    model = model_of(cfg)
    rng = np.random.default_rng(8)
    x = cfg.x0[None] + 0.3 * rng.standard_normal((2, 5, 3))
    k = np.array([3, 3])
    yhat = sim.free_errors(model, x, k)
    s = cfg.horizon - 3 * cfg.dt
    taus = (0.9, 0.5, 0.5, 0.5, 0.5)
    for b in range(2):
        for i in range(1, 5):
            ref = (_expA(taus[i - 1], s) @ x[b, i - 1] - _expA(taus[i], s) @ x[b, i]
                   - [cfg.spacing[i - 1], 0.0, 0.0])
            np.testing.assert_allclose(yhat[b, i - 1], ref, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("ca", ["terminal", "off"])
def test_done_of_platoons_at_different_steps_without_collision_termination(ca: str) -> None:
    """Platoons at different steps, no termination on collision: the new state's ``done``
    is ``terminated`` (the core never truncates), True exactly where k + 1 reaches K
    (docs/env.md, Episode End), the same as each platoon stepped alone."""
    cfg = _cfg(collision_avoidance=ca, terminate_on_collision=False)
    model = model_of(cfg)
    K = cfg.n_steps
    x = np.repeat(cfg.x0[None], 3, axis=0)
    k = [K - 1, 0, K - 1]
    res = sim.step(model, _at_step(sim.init(model, x), k), np.zeros((3, 3)))
    expected = [kb + 1 >= K for kb in k]
    assert res.terminated.tolist() == expected
    assert res.state.done.tolist() == expected
    for b in range(3):
        alone = sim.step(model, _at_step(sim.init(model, x[b:b + 1]), [k[b]]), np.zeros((1, 3)))
        assert alone.state.done.tolist() == [expected[b]]


# ---------------------------------------------------------------- platoon_env.core.initial_states
def test_sampler_draw_formula_and_no_draw_without_noise() -> None:
    """A start is the config's mean plus sigma times standard normals from the
    generator (followers only); with zero noise the generator is not touched."""
    cfg = paper_random(init_noise=(0.01, 0.02, 0.03))
    x = initial_states.sample_initial_states(cfg, np.random.default_rng(3), 2)
    z = np.random.default_rng(3).standard_normal((2, cfg.n_followers, 3))
    ref = np.repeat(cfg.x0[None], 2, axis=0)
    ref[:, 1:] += z * np.array(cfg.init_noise)
    np.testing.assert_array_equal(x, ref)
    rng = np.random.default_rng(7)
    before = rng.bit_generator.state
    exact = initial_states.sample_initial_states(cfg.replace(init_noise=(0.0, 0.0, 0.0)), rng, 3)
    assert rng.bit_generator.state == before
    np.testing.assert_array_equal(exact, np.repeat(cfg.x0[None], 3, axis=0))


# ---------------------------------------------------------------- platoon_env.core.sim_scalar
def test_the_float_path_of_one_platoon() -> None:
    """sim_one.one_step (the ParallelEnv's float path) against the batched step: a penalty
    below one, a gap exactly r, stepping past T; one_state / one_observation round
    trips."""
    cfg = paper_example(dt=0.1, collision_penalty=0.5)
    model = model_of(cfg)
    state = sim.init(model, cfg.x0[None])
    one = sim_one.one_state(state)
    for _ in range(cfg.n_steps):
        res = sim.step(model, state, np.zeros((1, 4)))
        one, reward, terminated, _ = sim_one.one_step(model, one, [0.0] * 4)
        np.testing.assert_allclose(reward, res.reward[0], rtol=1e-12, atol=1e-12)
        assert one.penalty == res.state.penalty[0].tolist()
        assert terminated == bool(res.terminated[0]) and one.done == terminated
        state = res.state
    assert sum(one.penalty) >= 0.5
    assert sim_one.one_state(state).done  # a finished episode stays finished
    past, *_ = sim_one.one_step(model, one, [0.0] * 4)  # past T: the leader's last input
    assert past.u_prev[0] == model.leader_u[-1]
    standing = paper_example(n_followers=2, dt=0.1)
    m2 = model_of(standing)
    x = np.zeros((1, 3, 3))
    x[0, :, 0] = [0.0, -1.0, -2.0]  # gaps exactly r = 1
    nxt, *_ = sim_one.one_step(m2, sim_one.one_state(sim.init(m2, x)), [0.0, 0.0])
    assert nxt.in_collision == [False, False]
    info_cfg = paper_random(sensor_noise=(0.1, 0.0, 0.0), v2v_delay=1)
    env = PlatoonParallelEnv(info_cfg)
    env.reset(seed=0)
    m3 = model_of(info_cfg)
    one3 = sim_one.one_state(env.sim_state)
    fields = sim_one.one_fields(m3, one3)
    with_state = sim_one.one_observation(m3, one3, fields, env.info_state, env.sim_state)
    np.testing.assert_array_equal(sim_one.one_observation(m3, one3, fields, env.info_state),
                                  with_state)


# ---------------------------------------------------------------- platoon_env.core.game
def test_collision_offset_is_a_float64_copy() -> None:
    from platoon_env.core import game

    y = np.array([[0.1, -0.2, 0.3]], np.float32)
    z = game.collision_offset(y, 1.0 / 3.0)
    assert z.dtype == np.float64 and z is not y
    np.testing.assert_array_equal(z, [[float(y[0, 0]) + 1.0 / 3.0, float(y[0, 1]),
                                       float(y[0, 2])]])
    np.testing.assert_array_equal(y, np.array([[0.1, -0.2, 0.3]], np.float32))


# ---------------------------------------------------------------- platoon_env.envs.batch
def test_batch_step_of_some_rows_returns_the_whole_batch() -> None:
    cfg = _cfg()
    batch = PlatoonBatch(cfg, 3)
    batch.reset()
    res = batch.step(np.ones((3, 3)), np.array([0, 2]))
    assert res.state is batch.state
    np.testing.assert_array_equal(res.u, batch.state.u_prev)
    assert res.u[1].tolist() == [0.0, 0.0, 0.0, 0.0] and res.u[0, 1:].tolist() == [1.0] * 3
    assert res.truncated.dtype == np.bool_ and not res.truncated.any()


def test_seed_lists_with_none_entries() -> None:
    """A None entry keeps the platoon's generator, or gives it a fresh one."""
    cfg = _cfg()
    batch = PlatoonBatch(cfg, 3)
    batch.seed([None, 5, None], np.arange(3))
    assert all(isinstance(r, np.random.Generator) for r in batch.rngs)
    assert batch.rngs[0] is not batch.rngs[2]
    kept = batch.rngs[0]
    state = kept.bit_generator.state  # type: ignore[union-attr]
    batch.seed([None, 6, 7], np.arange(3))
    assert batch.rngs[0] is kept and kept.bit_generator.state == state  # type: ignore[union-attr]
    fresh = PlatoonBatch(cfg, 2)
    fresh.seed([4, None], np.arange(2))
    assert isinstance(fresh.rngs[1], np.random.Generator)


def test_checked_starts_are_remembered(monkeypatch: pytest.MonkeyPatch) -> None:
    """The documented memory: a start checked once is not checked by the config again
    (a training pool resets from the same starts every episode); without a memory, the
    function checks every time."""
    cfg = paper_random()
    calls: list[Any] = []
    real = PlatoonConfig.replace

    def spy(self: PlatoonConfig, **changes: Any) -> PlatoonConfig:
        calls.append(changes)
        return real(self, **changes)

    monkeypatch.setattr(PlatoonConfig, "replace", spy)
    batch = PlatoonBatch(cfg, 2)
    x0 = np.stack([np.array(cfg.x0), np.array(cfg.x0) - [0.0, 0.5, 0.0]])
    batch.reset(initial_state=x0)
    assert len(calls) == 2
    batch.reset(initial_state=x0.copy())
    batch.reset(initial_state=x0[0])
    assert len(calls) == 2
    check_initial_states(cfg, x0, 2)
    check_initial_states(cfg, x0, 2)
    assert len(calls) == 6


def test_an_unseeded_batch_with_given_starts_draws_its_information_noise() -> None:
    """reset(initial_state=...) of a batch never seeded, with sensor noise: the starts are
    the ones given and the information state is drawn from fresh generators, one per
    platoon (no sampling seeded them)."""
    cfg = paper_random(sensor_noise=(0.1, 0.0, 0.0))
    batch = PlatoonBatch(cfg, 2)
    batch.reset(initial_state=cfg.x0)
    assert batch.state is not None and batch.info is not None
    np.testing.assert_array_equal(batch.state.x, np.repeat(cfg.x0[None], 2, axis=0))
    assert all(r is not None for r in batch.rngs)
    obs = batch.observe()
    assert np.isfinite(obs).all()
    assert not np.array_equal(obs[0], obs[1])  # two generators, two noise draws


def test_a_refused_dtype_names_no_platoon() -> None:
    cfg = paper_random()
    bad = np.array(cfg.x0, dtype=object)[None]
    bad[0, 1, 1] = None
    with pytest.raises(ValueError, match="initial_state must hold real numbers") as exc:
        PlatoonBatch(cfg, 1).reset(initial_state=bad)
    assert "platoon" not in str(exc.value)


def test_imperfect_information_with_platoons_ending_apart() -> None:
    """Sensor noise, V2V delay and loss in a batch whose platoons end at different steps
    (partial steps and resets of the information state): platoon b is bit for bit the
    ParallelEnv seeded s + b, observations, rewards and the information infos."""
    from platoon_env.envs.vector import PlatoonVectorEnv

    cfg = paper_random(horizon=2.0, action_scale="normalized", terminate_on_collision=True,
                       collision_avoidance="terminal", init_noise=(0.8, 1.0, 0.5),
                       sensor_noise=(0.1, 0.05, 0.02), v2v_delay=2, packet_loss=0.3)
    B, n = 3, cfg.n_followers
    vec = PlatoonVectorEnv(num_envs=B, config=cfg)
    vec.reset(seed=5)
    pars = [PlatoonParallelEnv(vec.config) for _ in range(B)]
    for b, e in enumerate(pars):
        e.reset(seed=5 + b)
    agents = pars[0].possible_agents
    rng = np.random.default_rng(2)
    pending = np.zeros(B, dtype=bool)
    partial = 0
    for _ in range(3 * cfg.n_steps):
        a = rng.uniform(-1.3, 1.3, (B, n))
        obs, rew, term, trunc, infos = vec.step(a)
        partial += bool(pending.any() and not pending.all())
        for b, e in enumerate(pars):
            if pending[b]:
                o, inf = e.reset()
                assert rew[b] == 0.0
            else:
                o, r, _, _, inf = e.step({ag: a[b, i:i + 1] for i, ag in enumerate(agents)})
                assert rew[b] == sum(r[ag] for ag in agents)
            np.testing.assert_array_equal(obs[b], np.concatenate([o[ag] for ag in agents]))
            for key, value in infos.items():
                if not key.startswith("_") and key in inf[agents[0]]:
                    np.testing.assert_array_equal(value[b], [inf[ag][key] for ag in agents],
                                                  err_msg=key)
        pending = term | trunc
    assert partial > 0


# ---------------------------------------------------------------- platoon_env.envs.vector
def test_vector_env_defaults_and_bad_masks() -> None:
    from platoon_env.envs.vector import PlatoonVectorEnv, vector_env

    assert PlatoonVectorEnv().num_envs == 1 and vector_env().num_envs == 1
    env = PlatoonVectorEnv(num_envs=3)
    env.reset(seed=0)
    for bad in (np.ones(4, dtype=bool), np.ones(3, dtype=int), np.ones((3, 1), dtype=bool)):
        with pytest.raises(ValueError, match="reset_mask"):
            env.reset(options={"reset_mask": bad})


def test_vector_env_seeds_its_np_random_and_warns_at_the_caller() -> None:
    from gymnasium.utils import seeding

    from platoon_env.envs.vector import PlatoonVectorEnv

    env = PlatoonVectorEnv(num_envs=2)
    env.reset(seed=11)
    ref, _ = seeding.np_random(11)
    assert env.np_random.integers(2**31) == ref.integers(2**31)
    with pytest.warns(UserWarning, match="unknown reset options") as rec:
        env.reset(options={"bogus": 1})
    assert _warned_at_the_caller(rec[0].filename), rec[0].filename


def test_vector_env_subset_reset_leaves_the_other_platoons() -> None:
    from platoon_env.envs.vector import PlatoonVectorEnv

    env = PlatoonVectorEnv(num_envs=3)
    env.reset(seed=2)
    env.step(np.full((3, 4), 0.5, np.float32))
    before = [np.array(f, copy=True) for f in env.sim_state]
    env.reset(seed=9, options={"reset_mask": np.array([False, True, False])})
    after = env.sim_state
    for f_before, f_after in zip(before, after, strict=True):
        np.testing.assert_array_equal(f_after[[0, 2]], f_before[[0, 2]])
    assert after.k.tolist() == [1, 0, 1]


def test_vector_env_render() -> None:
    from platoon_env.envs.vector import PlatoonVectorEnv

    cfg = paper_random(horizon=2.0, action_scale="normalized")
    env = PlatoonVectorEnv(num_envs=2, config=cfg, render_mode="rgb_array")
    with pytest.raises(RuntimeError, match=r"render\(\) called before reset\(\)"):
        env.render()
    env.reset(seed=3)
    for _ in range(7):
        env.step(np.zeros((2, 4), np.float32))
    frames = env.render()
    par = PlatoonParallelEnv(cfg, render_mode="rgb_array")
    par.reset(seed=4)  # platoon 1 of the batch is the env seeded 3 + 1
    for _ in range(7):
        par.step({a: np.zeros(1, np.float32) for a in par.agents})
    np.testing.assert_array_equal(frames[1], par.render())


def test_vector_env_subset_reset_clears_only_its_platoons_clipped_flags() -> None:
    """``clipped`` is per platoon the clipped actions of its last step: a reset of some
    platoons clears theirs (none applied since) and keeps the others' (docs: the infos)."""
    from platoon_env.envs.vector import PlatoonVectorEnv

    env = PlatoonVectorEnv(num_envs=3)
    env.reset(seed=2)
    a = np.full((3, 4), 0.5, np.float32)
    a[:, 1] = 50.0  # far outside the action space: clipped for every platoon
    _, _, _, _, infos = env.step(a)
    assert infos["clipped"].tolist() == [[False, True, False, False]] * 3
    _, infos = env.reset(seed=9, options={"reset_mask": np.array([False, True, False])})
    assert infos["clipped"].tolist() == [[False, True, False, False], [False] * 4,
                                         [False, True, False, False]]
    assert infos["_clipped"].tolist() == [False, True, False]


@pytest.mark.parametrize("mask", [None, [True, False, True]])
def test_vector_env_reset_infos_are_read_only_masks_included(mask: list[bool] | None) -> None:
    """Every array of the infos is read-only, the masks of a reset too (writing raises
    ValueError), and a reset's masks are its reset mask."""
    from platoon_env.envs.vector import PlatoonVectorEnv

    env = PlatoonVectorEnv(num_envs=3)
    env.reset(seed=1)
    opts = None if mask is None else {"reset_mask": np.array(mask)}
    _, infos = env.reset(seed=4, options=opts)
    for key, value in infos.items():
        if key.startswith("_"):
            assert value.tolist() == (mask or [True] * 3), key
        with pytest.raises(ValueError, match="read-only"):
            value[0] = value[0]


def test_vector_module_leaves_the_sb3_vec_env_to_rl() -> None:
    """The SB3 VecEnv is ``platoon_env.rl.vec_env``'s (README); a missing name of
    platoon_env.envs.vector is an AttributeError that names the module and the name."""
    import platoon_env.envs.vector as vector

    with pytest.raises(AttributeError, match="platoon_env.envs.vector.*no attribute 'PlatoonSB3"):
        vector.PlatoonSB3VecEnv  # noqa: B018
    with pytest.raises(AttributeError, match="platoon_env.envs.vector.*no attribute 'no_such_name'"):
        vector.no_such_name  # noqa: B018


# ---------------------------------------------------------------- platoon_env.rl.vec_env
def test_sb3_defaults_seed_and_kwargs() -> None:
    pytest.importorskip("stable_baselines3")
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv, sb3_vec_env

    assert PlatoonSB3VecEnv().num_envs == 4 and sb3_vec_env().num_envs == 4
    venv = sb3_vec_env(2, config=paper_random(n_followers=3))
    assert venv.num_envs == 6 and venv.config.n_followers == 3
    a, b = venv.seed(), venv.seed()
    assert all(isinstance(s, int) for s in a) and a != b
    assert a[:3] == [a[0]] * 3 and a[3] == a[0] + 1


def test_sb3_options_per_vehicle_and_warnings() -> None:
    pytest.importorskip("stable_baselines3")
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    cfg = paper_random()
    x0 = np.array(cfg.x0)
    venv = PlatoonSB3VecEnv(num_platoons=2, config=cfg)
    # only each platoon's first vehicle carries the start; equal copies are accepted
    venv.set_options([{"initial_state": x0}, {}, {}, {}, {"initial_state": x0.copy()},
                      {"initial_state": x0.copy()}, {}, {"initial_state": x0.tolist()}])
    venv.reset()
    np.testing.assert_array_equal(venv.sim_state.x, np.broadcast_to(x0, (2, 5, 3)))
    for j, bad in ((1, x0 + 1.0), (5, [[0.0, 1.0], [2.0]])):  # vehicle 2: differs, ragged
        opts: list[dict[str, Any]] = [{"initial_state": x0}] * 8
        opts = [dict(o) for o in opts]
        opts[j] = {"initial_state": bad}
        with pytest.raises(ValueError, match=rf"options\[{j}\].*differs from "
                                             rf"options\[{j // 4 * 4}\]'s"):
            venv.set_options(opts)
    venv.set_options(None)  # clears them
    one = PlatoonSB3VecEnv(num_platoons=1, config=cfg)
    one.set_options({"initial_state": x0})
    one.reset()
    np.testing.assert_array_equal(one.sim_state.x[0], x0)
    one.set_options({"bogus": 1})
    with pytest.warns(UserWarning, match=r"unknown reset options \['bogus'\]") as rec:
        one.reset()
    assert _warned_at_the_caller(rec[0].filename), rec[0].filename


def test_sb3_close_and_whole_env_methods() -> None:
    pytest.importorskip("stable_baselines3")
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    venv = PlatoonSB3VecEnv(num_platoons=1)
    venv.reset()
    assert venv.env_method("get_wrapper_attr", name="num_platoons") == [1] * 4
    with pytest.raises(ValueError, match=r"env_method\('reset'\) acts on the whole"):
        venv.env_method("reset", indices=[0])
    with pytest.raises(ValueError, match="set_attr acts on the whole"):
        venv.set_attr("x", 1, indices=[1])
    venv.step_async(np.zeros((4, 1)))
    venv.close()  # with actions queued: step_wait consumes them and refuses
    with pytest.raises(RuntimeError, match=r"step\(\) called before reset\(\)"):
        venv.step_wait()
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step_async(np.zeros((4, 1)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        venv.reset()  # usable again after close


# ---------------------------------------------------------------- nashconv, best_response
def _replay_pi(cfg: PlatoonConfig, x0: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J (N,), y(T) (N, 3)): the env's PI and terminal errors under inputs u (K, N+1),
    leader first (the leader's column must be the config's own leader input)."""
    env = PlatoonParallelEnv(cfg.replace(u_max=1e9, action_scale="absolute"))
    env.reset(options={"initial_state": x0})
    for k in range(cfg.n_steps):
        _, _, _, _, infos = env.step({a: u[k, i + 1:i + 2] for i, a in enumerate(env.agents)})
    x = env.sim_state.x[0]
    y = x[:-1] - x[1:] - np.stack([np.array(cfg.spacing), np.zeros(cfg.n_followers),
                                   np.zeros(cfg.n_followers)], axis=1)
    return np.array([infos[a]["pi"] for a in env.possible_agents]), y


@pytest.mark.parametrize("effort, ca", [("relative", "off"), ("absolute", "terminal"),
                                        ("relative", "terminal"), ("absolute", "running")])
def test_best_response_fields_against_the_env(effort: str, ca: str) -> None:
    """Every field of best_response, with effort and collision term overriding the
    config's: vehicle i replaying br.u[:, i] against the others' realised inputs gets
    J_i = br.pi[i] and y_i(T) = br.y_terminal[i] in the env of that game."""
    from platoon_env.analysis.best_response import best_response

    base = paper_example(dt=0.5, effort="absolute" if effort == "relative" else "relative",
                         collision_avoidance="off" if ca != "off" else "running")
    game = base.replace(effort=effort, collision_avoidance=ca)
    rng = np.random.default_rng(1)
    u = np.concatenate([np.zeros((game.n_steps, 1)),
                        rng.uniform(-1, 1, (game.n_steps, 4))], axis=1)
    x0 = np.array(game.x0)
    br = best_response(base, x0, u, effort=effort, collision_avoidance=ca)
    assert br.u.shape == (game.n_steps, 4) and br.y_terminal.shape == (4, 3)
    assert br.numerical == (ca != "off") and br.converged.dtype == np.bool_
    assert br.converged.all()
    assert br.method == {"off": "closed-form LQ", "terminal": "Newton (exact 3-D reduction)",
                         "running": "L-BFGS (K-dim, adjoint gradient)"}[ca]
    pi_real, _ = _replay_pi(game, x0, u)
    for i in range(4):
        dev = u.copy()
        dev[:, i + 1] = br.u[:, i]
        pi, y = _replay_pi(game, x0, dev)
        assert pi[i] == pytest.approx(br.pi[i], rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(y[i], br.y_terminal[i], rtol=1e-9, atol=1e-9)
        assert br.pi[i] <= pi_real[i] + 1e-12  # a best response never does worse
    if ca == "running":  # the realised trajectory is an optional shortcut
        traj = np.concatenate([x0[None], np.zeros((game.n_steps, 5, 3))])
        for k in range(game.n_steps):
            traj[k + 1] = _replay_traj_step(game, traj[k], u[k])
        again = best_response(game, x0, u, x=traj)
        np.testing.assert_allclose(again.pi, br.pi, rtol=1e-9)


def _replay_traj_step(cfg: PlatoonConfig, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    model = model_of(cfg)
    return sim.step(model, sim.init(model, x[None]), u[None, 1:]).state.x[0]


def test_best_response_shape_errors_and_an_iteration_cap() -> None:
    from platoon_env.analysis.best_response import best_response

    cfg = paper_example(dt=0.5, collision_avoidance="running")
    x0, u = np.array(cfg.x0), np.zeros((cfg.n_steps, 5))
    msg = r"x0 must be \(5, 3\) and u \(20, 5\); got \(5, 3\), \(20, 4\)"
    with pytest.raises(ValueError, match=msg):
        best_response(cfg, x0, u[:, 1:])
    with pytest.raises(ValueError, match=r"got \(4, 3\), \(20, 5\)"):
        best_response(cfg, x0[1:], u)
    capped = best_response(cfg, x0, u, maxiter=1)  # L-BFGS stopped after one iteration
    assert capped.converged.dtype == np.bool_ and not capped.converged.any()
    assert np.isfinite(capped.pi).all()


def test_nash_conv_result_fields() -> None:
    """Every field of NashConvResult on random starts, with the PI's terms overridden,
    against rollouts and best responses computed here."""
    from baselines import ZeroInput
    from platoon_env.analysis.best_response import best_response
    from platoon_env.analysis.nashconv import nash_conv
    from platoon_env.analysis.rollout import FunctionPolicy, rollout

    cfg = paper_random(dt=0.5, u_max=0.8, action_scale="absolute", collision_penalty=3.0,
                       terminate_on_collision=True)
    game = cfg.replace(effort="relative", collision_avoidance="terminal",
                       collision_penalty=0.0, terminate_on_collision=False)

    def act(obs: Any) -> Any:  # vehicle 2 saturates (clipped), the others do not
        return {a: np.array([5.0 if a == "vehicle_2" else 0.0], np.float32) for a in obs}

    pol = FunctionPolicy(act, name="saturating")
    seeds = (0, 3)
    res = nash_conv(cfg, pol, seeds, effort="relative", collision_avoidance="terminal",
                    keep_rollouts=True)
    assert (res.policy, res.effort, res.collision_avoidance) == ("saturating", "relative",
                                                                 "terminal")
    assert res.seeds == seeds and res.numerical
    assert res.method == "Newton (exact 3-D reduction)"
    assert len(res.rollouts) == 2
    for s, seed in enumerate(seeds):
        r = rollout(game, pol, seed)
        np.testing.assert_array_equal(res.rollouts[s].x, r.x)
        np.testing.assert_array_equal(res.pi_policy[s], r.pi)
        br = best_response(game, r.x[0], r.u)
        np.testing.assert_array_equal(res.pi_br[s], br.pi)
        np.testing.assert_array_equal(res.converged[s], br.converged)
        np.testing.assert_array_equal(res.br_max_abs_u[s], np.abs(br.u).max(axis=0))
        np.testing.assert_array_equal(res.policy_clipped[s], r.clipped.any(axis=0))
    assert res.policy_clipped.tolist() == [[False, True, False, False]] * 2
    assert not np.array_equal(res.rollouts[0].x[0], res.rollouts[1].x[0])  # own seeds
    assert "(numerical, " in res.summary()
    plain = nash_conv(paper_example(dt=0.5), ZeroInput(paper_example(dt=0.5)))
    assert plain.rollouts == () and not plain.numerical and "(exact, " in plain.summary()
    assert plain.method == "closed-form LQ" and plain.converged.dtype == np.bool_

    class Nameless:
        def reset(self, env: Any) -> None:
            pass

        def act(self, obs: Any) -> Any:
            return {a: np.zeros(1, np.float32) for a in obs}

    import time

    t0 = time.perf_counter()
    nameless = nash_conv(paper_example(dt=0.5), Nameless())
    elapsed = time.perf_counter() - t0
    assert nameless.policy == "Nameless"
    assert 0.0 <= nameless.seconds <= elapsed  # the reported duration is the call's


# ---------------------------------------------------------------- baselines.nash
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
    from baselines import DiscreteNash, ExactNash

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
    from baselines import solve_open_loop_nash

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
    from baselines import ExactNash, solve_open_loop_nash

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
    from baselines import ContinuousNash, DiscreteNash, ExactNash

    cfg = paper_example(dt=0.1)
    for kw, field in (({"effort": "both"}, "effort"), ({"time_model": "exact"}, "time_model"),
                      ({"collision": "running"}, "collision")):
        with pytest.raises(ValueError, match=rf"{field} must be one of .* got '"):
            ExactNash(cfg, **kw)
    assert ExactNash(cfg, collision="terminal").name == "nash_discrete_absolute_terminal_ca"
    assert ContinuousNash(cfg, effort="relative").name == "nash_continuous_relative"
    assert DiscreteNash(cfg).time_model == "discrete" and not DiscreteNash(cfg).precise


# ---------------------------------------------------------------- baselines.paper
@pytest.mark.parametrize("cls_name", ["PaperNash", "PaperEstimatedNash",
                                      "PaperEstimatedNashTimeVarying"])
def test_paper_controllers_reset_mid_episode(cls_name: str) -> None:
    """Reset at k0 = 40 of 200 (t = 2 s after zero inputs): every prediction covers
    [t_k0, T] on the env grid and matches the env there (the published trajectory at
    t_k0 and, for Theorems 1-2, at T)."""
    import baselines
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
    import baselines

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
    from baselines import PaperEstimatedNashTimeVarying

    la = np.linspace(-1.0, 1.0, 100)
    cfg = paper_example(dt=0.1, leader_accel=la)  # the leader on the followers' lag
    pol = PaperEstimatedNashTimeVarying(cfg)
    _run_policy(cfg, pol, 10)
    np.testing.assert_array_equal(pol.predicted_inputs()[:, 0], la[10:])


def test_time_varying_effort_and_terminal_predictions() -> None:
    """predicted_effort(mode) is the effort the env charges (to the O(dt^2) of the
    step averages), in both effort modes; the plan's effort and terminal error are the
    policy's predictions."""
    from baselines import PaperEstimatedNashTimeVarying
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
    from baselines import PaperEstimatedNashTimeVarying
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
    from baselines import PaperEstimatedNashTimeVarying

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
