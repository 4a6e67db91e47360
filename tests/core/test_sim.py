"""The batched core (platoon_env.core.sim) against references written out here.

The dynamics reference is the exact zero-order hold by ``scipy.linalg.expm`` of the
augmented matrix [[A dt, B dt], [0, 0]], with A, B of tau a' + a = u typed in by hand;
observations and the global state are computed field by field from the state; the PI
components from their definitions. Nothing here calls platoon_env.core.dynamics.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import scipy.linalg

from platoon_env import PlatoonConfig, paper_example
from platoon_env.core import game, sim
from platoon_env.core.model import make_model, model_of

TAUS = (0.4, 0.7, 0.3)  # followers; the leader gets 0.9
LEADER = (0.5, -1.0, 2.0, 0.0, -0.5, 1.5)


def _config(**kw: object) -> PlatoonConfig:
    base: dict[str, object] = dict(
        n_followers=3, tau=TAUS, leader_tau=0.9, spacing=(2.0, 3.0, 2.5),
        safe_distance=(1.0, 1.5, 0.5), omega=(3.0, 5.0, 8.0), mu=(10.0, 4.0, 2.0),
        horizon=0.6, dt=0.1, leader_accel=LEADER,
        initial_state=[[0.0, 20.0, 0.0], [-4.0, 19.0, 0.5], [-8.0, 21.0, -0.3],
                       [-11.0, 20.5, 0.2]],
    )
    base.update(kw)
    return PlatoonConfig(**base)  # type: ignore[arg-type]


def _hand_matrices(tau: float) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])
    B = np.array([0.0, 0.0, 1.0 / tau])
    return A, B


def _zoh(tau: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    A, B = _hand_matrices(tau)
    M = np.zeros((4, 4))
    M[:3, :3], M[:3, 3] = A * dt, B * dt
    E = scipy.linalg.expm(M)
    return E[:3, :3], E[:3, 3]


def _x0(cfg: PlatoonConfig, B: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.repeat(cfg.x0[None], B, axis=0)
    x[:, 1:, :] += 0.2 * rng.standard_normal((B, cfg.n_followers, 3))
    return x


def test_init_fields() -> None:
    cfg = _config()
    model = model_of(cfg)
    x0 = _x0(cfg, 2)
    s = sim.init(model, x0)
    np.testing.assert_array_equal(s.x, x0)
    assert s.x is not x0  # copied
    np.testing.assert_array_equal(s.k, [0, 0])
    for f in (s.u_prev, s.effort, s.terminal, s.collision_cost, s.penalty, s.potential,
              s.shaping_offset):
        np.testing.assert_array_equal(f, 0.0)
    np.testing.assert_array_equal(s.min_gap, x0[:, :-1, 0] - x0[:, 1:, 0])
    np.testing.assert_array_equal(s.in_collision, s.min_gap < np.array(cfg.safe_distance))
    assert not s.done.any()


def test_step_matches_expm_zoh_and_leader_timing() -> None:
    """Every step equals the augmented-matrix ZOH per vehicle, and step k applies the
    leader's u_0[k] (not u_0[k+1] or u_0[k-1])."""
    cfg = _config()
    model = model_of(cfg)
    B = 2
    mats = [_zoh(t, cfg.dt) for t in (cfg.leader_tau, *cfg.tau)]
    state = sim.init(model, _x0(cfg, B))
    x_ref = state.x.copy()
    rng = np.random.default_rng(1)
    for k in range(cfg.n_steps):
        u_f = rng.uniform(-2, 2, (B, cfg.n_followers))
        res = sim.step(model, state, u_f)
        u = np.concatenate([np.full((B, 1), LEADER[k]), u_f], axis=1)
        np.testing.assert_array_equal(res.u, u)
        np.testing.assert_array_equal(res.state.u_prev, u)
        x_ref = np.stack([
            np.stack([Ad @ x_ref[b, i] + Bd * u[b, i] for i, (Ad, Bd) in enumerate(mats)])
            for b in range(B)
        ])
        np.testing.assert_allclose(res.state.x, x_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(res.state.k, [k + 1] * B)
        state = res.state


def test_step_is_pure() -> None:
    cfg = _config(collision_avoidance="running", reward_mode="shaped", collision_penalty=1.0)
    model = model_of(cfg)
    state = sim.init(model, _x0(cfg, 3))
    snap = [np.array(f, copy=True) for f in state]
    sim.step(model, state, np.ones((3, 3)))
    for a, b in zip(state, snap, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("effort", ["absolute", "relative"])
@pytest.mark.parametrize("ca", ["off", "terminal", "running"])
def test_pi_components_and_terminal_rewards(effort: str, ca: str) -> None:
    """effort = sum_k dt * rate(u_k); terminal = omega |y_K|^2 at K only; the collision
    term at T ("terminal") or trapezoidal over the grid ("running"); pi = their sum; the
    terminal-mode return is -pi."""
    cfg = _config(effort=effort, collision_avoidance=ca)
    model = model_of(cfg)
    state = sim.init(model, _x0(cfg, 2, seed=3))
    rng = np.random.default_rng(2)
    d, r = np.array(cfg.spacing), np.array(cfg.safe_distance)
    mu, om = np.array(cfg.mu), np.array(cfg.omega)
    dhat = np.stack([d, np.zeros(3), np.zeros(3)], axis=1)

    def c(x: np.ndarray) -> np.ndarray:
        y = x[:, :-1] - x[:, 1:] - dhat
        sq = (y[..., 0] + d - r) ** 2 + y[..., 1] ** 2 + y[..., 2] ** 2
        return 1.0 / (mu * sq + cfg.epsilon)

    effort_ref = np.zeros((2, 3))
    running_ref = np.zeros((2, 3))
    ret = np.zeros((2, 3))
    for k in range(cfg.n_steps):
        res = sim.step(model, state, rng.uniform(-2, 2, (2, 3)))
        u = res.u
        rate = u[:, 1:] ** 2 if effort == "absolute" else (u[:, :-1] - u[:, 1:]) ** 2
        effort_ref += cfg.dt * rate
        running_ref += 0.5 * cfg.dt * (c(state.x) + c(res.state.x))
        ret += res.reward
        if k < cfg.n_steps - 1:
            np.testing.assert_array_equal(res.state.terminal, 0.0)
        state = res.state
    np.testing.assert_allclose(state.effort, effort_ref, rtol=1e-12)
    y_K = state.x[:, :-1] - state.x[:, 1:] - dhat
    np.testing.assert_allclose(state.terminal, om * (y_K**2).sum(-1), rtol=1e-12)
    coll = {"off": 0.0, "terminal": c(state.x), "running": running_ref}[ca]
    np.testing.assert_allclose(state.collision_cost, coll, rtol=1e-12, atol=0)
    total = state.effort + state.terminal + state.collision_cost + state.penalty
    np.testing.assert_array_equal(sim.pi(state), total)
    np.testing.assert_allclose(ret, -total, rtol=1e-12)


def test_collision_penalty_once_per_entry_and_min_gap() -> None:
    cfg = paper_example(dt=0.1, collision_penalty=2.5)
    model = model_of(cfg)
    state = sim.init(model, cfg.x0[None])
    entries = np.zeros((1, 4))
    gaps = [state.min_gap.copy()]
    prev = state.in_collision
    for _ in range(cfg.n_steps):
        state = sim.step(model, state, np.zeros((1, 4))).state
        g = state.x[:, :-1, 0] - state.x[:, 1:, 0]
        now = g < np.array(cfg.safe_distance)
        np.testing.assert_array_equal(state.in_collision, now)
        entries += now & ~prev
        prev = now
        gaps.append(g)
    assert entries.sum() >= 1  # the zero-input paper example collides
    np.testing.assert_array_equal(state.penalty, 2.5 * entries)
    np.testing.assert_array_equal(state.min_gap, np.min(gaps, axis=0))
    np.testing.assert_array_equal(state.collided, entries > 0)


def test_observe_fields_by_hand() -> None:
    """Every field of sim.observe from the state: errors, the free response to T
    (expm of (T - t) A, per vehicle), the margin, time to go, the predecessor's last
    input, and the constants -- for platoons at different steps in one batch."""
    cfg = _config()
    model = model_of(cfg)
    K = cfg.n_steps
    rng = np.random.default_rng(4)
    # platoon b has taken b steps (different k in one batch); the last one is at T
    states = []
    for b in (0, 2, K):
        s = sim.init(model, _x0(cfg, 1, seed=b))
        for _ in range(b):
            s = sim.step(model, s, rng.uniform(-1, 1, (1, 3))).state
        states.append(s)
    state = sim.SimState._make(np.concatenate(f) for f in zip(*states, strict=True))
    obs = sim.observe(model, state)
    assert obs.dtype == np.float32 and obs.shape == (3, 3, sim.OBS_DIM)
    taus = (cfg.leader_tau, *cfg.tau)
    d, r = np.array(cfg.spacing), np.array(cfg.safe_distance)
    for b in range(3):
        x, k = state.x[b], int(state.k[b])
        t_left = cfg.horizon - k * cfg.dt
        free = np.stack([scipy.linalg.expm(t_left * _hand_matrices(t)[0]) @ x[j]
                         for j, t in enumerate(taus)])
        for i in range(1, 4):
            o = obs[b, i - 1]
            y = x[i - 1] - x[i] - np.array([d[i - 1], 0.0, 0.0])
            yhat = free[i - 1] - free[i] - np.array([d[i - 1], 0.0, 0.0])
            ref = np.concatenate([
                y, yhat, [x[i - 1, 0] - x[i, 0] - r[i - 1], (K - k) / K,
                          state.u_prev[b, i - 1], cfg.omega[i - 1], cfg.mu[i - 1],
                          cfg.tau[i - 1]],
            ]).astype(np.float32)
            np.testing.assert_allclose(o, ref, rtol=1e-5, atol=1e-5)
            assert o[7] == np.float32((K - k) / K)
            assert o[8] == np.float32(state.u_prev[b, i - 1])
        # batch consistency: the same as the platoon observed alone
        np.testing.assert_array_equal(obs[b], sim.observe(model, states[b])[0])
    assert (obs[2, :, 7] == 0.0).all() and (obs[0, :, 7] == 1.0).all()
    np.testing.assert_array_equal(obs[0, :, 8], 0.0)  # no input before t = 0


def test_global_state_by_hand() -> None:
    cfg = _config()
    model = model_of(cfg)
    state = sim.init(model, _x0(cfg, 2))
    state = sim.step(model, state, np.array([[1.0, -1.0, 0.5], [0.0, 2.0, -2.0]])).state
    g = sim.global_state(model, state)
    assert g.dtype == np.float32 and g.shape == (2, 1 + 4 * 4)
    for b in range(2):
        ref = [1.0 - 1 / cfg.n_steps]
        for i in range(4):
            x = state.x[b, i]
            ref += [x[0] - state.x[b, 0, 0], x[1], x[2], state.u_prev[b, i]]
        np.testing.assert_array_equal(g[b], np.array(ref, dtype=np.float32))


def test_shaped_rewards_telescope_to_minus_pi_plus_offset() -> None:
    cfg = _config(reward_mode="shaped", collision_avoidance="terminal")
    model = model_of(cfg)
    state = sim.init(model, _x0(cfg, 2))
    offset = state.shaping_offset.copy()
    assert (offset > 0).all()
    ret = np.zeros((2, 3))
    rng = np.random.default_rng(5)
    for _ in range(cfg.n_steps):
        res = sim.step(model, state, rng.uniform(-1, 1, (2, 3)))
        ret += res.reward
        state = res.state
    np.testing.assert_allclose(ret, -sim.pi(state) + offset, rtol=1e-10, atol=1e-12)


def test_episode_end_flags() -> None:
    """T is part of the game: step K terminates (truncated is never set by the core);
    with terminate_on_collision a collision terminates earlier; done = either."""
    cfg = paper_example(dt=0.1)
    for terminate in (False, True):
        model = model_of(cfg.replace(terminate_on_collision=terminate))
        state = sim.init(model, np.repeat(cfg.x0[None], 2, axis=0))
        for k in range(1, cfg.n_steps + 1):
            res = sim.step(model, state, np.zeros((2, 4)))
            assert not res.truncated.any()
            collided = res.state.in_collision.any(axis=1)
            expected = (k == cfg.n_steps) | (terminate & collided)
            np.testing.assert_array_equal(res.terminated, expected)
            np.testing.assert_array_equal(res.state.done, expected)
            state = res.state
            if terminate and res.terminated.all():
                assert k < cfg.n_steps  # the zero-input paper example collides
                break


# ---------------------------------------------------------------- fused and float paths
#: Configs for the parity tests of the core's fused path (here) and of the float path of
#: one platoon (tests/core/test_sim_scalar.py): every reward and collision-avoidance mode, both
#: efforts, shared and per-vehicle lags, a braking leader (heterogeneous lags of
#: _config), penalties.
PARITY_CONFIGS = {
    "hetero_terminal": dict(),
    "hetero_shaped_running_relative": dict(reward_mode="shaped", collision_avoidance="running",
                                           effort="relative", collision_penalty=1.5),
    "hetero_shaped_terminal_ca": dict(reward_mode="shaped", collision_avoidance="terminal"),
    "shared_lag": dict(tau=0.5, leader_tau=0.5, collision_penalty=2.0,
                       terminate_on_collision=True),
    "shared_lag_shaped": dict(tau=0.5, leader_tau=0.5, reward_mode="shaped"),
}


def _bits(a: object) -> bytes:
    return np.ascontiguousarray(a).tobytes()


def _assert_same_state(a: sim.SimState, b: sim.SimState) -> None:
    for name, x, y in zip(sim.SimState._fields, a, b, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape and _bits(x) == _bits(y), name


@pytest.mark.parametrize("name", list(PARITY_CONFIGS))
def test_step_observe_equals_step_then_observe(name: str) -> None:
    """The fused step (one pass shared by the step, the observation and the shaping
    potential) gives the bits of ``step`` followed by ``observe``; the core's own
    (transposed-view) states and C-contiguous copies of them step alike; platoons at
    different steps (after partial resets) too."""
    cfg = _config(**PARITY_CONFIGS[name])
    model = model_of(cfg)
    rng = np.random.default_rng(0)
    B = 5
    state = sim.init(model, _x0(cfg, B))
    buffer = sim.fields_buffer(model, B)
    for k in range(cfg.n_steps):
        if k == 2:  # desynchronise: platoon 0 two steps behind
            state = state._replace(k=state.k - np.array([2, 0, 0, 0, 0]))
        u = rng.uniform(-3, 3, (B, cfg.n_followers))
        plain = sim.step(model, state, u)
        fused, F = sim.step_observe(model, state, u, out=buffer if k % 2 else None)
        copied = sim.step(model, sim.SimState(*(np.array(f, order="C") for f in state)), u)
        for res in (fused, copied):
            _assert_same_state(res.state, plain.state)
            for x, y in zip(res[1:], plain[1:], strict=True):
                assert _bits(x) == _bits(y)
        obs = sim.observe(model, plain.state)
        assert obs.dtype == np.float32 and obs.flags.c_contiguous
        assert _bits(sim.observation(model, fused.state, F)) == _bits(obs)
        # with the observations: the fields only where the shaped reward needs them (else
        # they are computed in a cached scratch of a block, ``out`` left alone, None)
        filled = np.full_like(obs, np.nan)
        before = buffer.copy()
        fused, F_obs = sim.step_observe(model, state, u, out=buffer, observations=filled)
        _assert_same_state(fused.state, plain.state)
        for x, y in zip(fused[1:], plain[1:], strict=True):
            assert _bits(x) == _bits(y)
        assert _bits(filled) == _bits(obs)
        if cfg.reward_mode == "shaped":
            assert F_obs is buffer
            assert _bits(sim.observation(model, fused.state, F_obs)) == _bits(obs)
        else:
            assert F_obs is None and _bits(buffer) == _bits(before)
        assert _bits(sim.free_errors(model, fused.state.x, fused.state.k)) == _bits(
            sim.free_errors(model, np.array(plain.state.x, order="C"), plain.state.k))
        state = plain.state
        if state.done.any():
            break


# ---------------------------------------------------------------- the blocked step
@pytest.mark.parametrize("name", list(PARITY_CONFIGS))
def test_blocked_step_equals_the_unblocked_step(name: str) -> None:
    """The step run block after block (sim.STEP_BLOCK_VEHICLES) gives the bits of one
    block over the whole batch: 7 platoons in blocks of one; of 2, 2, 2 and 1; of 4 and
    3; the default (one block); states of the core's layout and C-contiguous copies; platoons at
    different steps; whole episodes, through the end step, with collisions (the inputs
    are large enough that some platoon collides in every config)."""
    cfg = _config(**PARITY_CONFIGS[name])
    model = model_of(cfg)
    n1 = cfg.n_vehicles
    B = 7
    blocks = [1, 2 * n1, 3 * n1 + 1, None]  # 1 vehicle: still a whole platoon a block
    rng = np.random.default_rng(5)
    x0 = _x0(cfg, B)
    x0[3, 1, :2] = [-1.1, 25.0]  # 0.1 m outside r_1, closing at 5 m/s: collides at once
    state = sim.init(model, x0)
    collided = False
    for k in range(cfg.n_steps + 1):
        if k == 2:  # desynchronise: platoons 1 and 5 one step behind
            state = state._replace(k=state.k - np.array([0, 1, 0, 0, 0, 1, 0]))
        u = rng.uniform(-6, 6, (B, cfg.n_followers))
        ref, F_ref = sim.step_observe(model, state, u, block_vehicles=B * n1)
        obs_ref = sim.observation(model, ref.state, F_ref)
        for start in (state, sim.SimState(*(np.array(f, order="C") for f in state))):
            for block in blocks:
                plain = sim.step(model, start, u, block_vehicles=block)
                obs = np.full((B, cfg.n_followers, sim.OBS_DIM), np.nan, dtype=np.float32)
                fused, F = sim.step_observe(model, start, u, block_vehicles=block,
                                            observations=obs)
                for res in (plain, fused):
                    _assert_same_state(res.state, ref.state)
                    for x, y in zip(res[1:], ref[1:], strict=True):
                        assert _bits(x) == _bits(y)
                assert _bits(obs) == _bits(obs_ref)
                if cfg.reward_mode == "shaped":  # the potential needs the batch's fields
                    assert _bits(sim.observation(model, fused.state, F)) == _bits(obs_ref)
                else:  # computed block by block in a scratch: not returned
                    assert F is None
        collided |= bool(ref.state.in_collision.any())
        state = ref.state
    assert collided
    assert state.k.max() > cfg.n_steps  # stepped past T (the core does not stop there)


def test_step_scratch_is_freed_with_its_thread() -> None:
    """The step's scratch lives in Model.thread_cache (a threading.local): a thread's
    own arrays, not the main thread's, and gone once the thread ends (an entry keyed by
    thread id would stay for every thread that ever stepped the model)."""
    import gc
    import threading
    import weakref

    cfg = _config(**PARITY_CONFIGS["hetero_terminal"])
    model = make_model(cfg)
    B, n = 8, cfg.n_followers
    state = sim.init(model, _x0(cfg, B))
    u = np.zeros((B, n))

    def step() -> None:
        sim.step_observe(model, state, u,
                         observations=np.empty((B, n, sim.OBS_DIM), dtype=np.float32))

    step()
    mine = model.thread_cache()
    # the coefficients and the fields' scratch of this thread
    assert mine.coefficients and mine.fields
    refs: list[weakref.ref] = []

    def worker() -> None:
        step()
        theirs = model.thread_cache()
        assert theirs is not mine
        assert theirs.coefficients.keys() == mine.coefficients.keys()
        assert theirs.fields.keys() == mine.fields.keys()
        refs.extend(weakref.ref(v.T) for v in theirs.coefficients.values())
        refs.extend(weakref.ref(v.F) for v in theirs.fields.values())

    th = threading.Thread(target=worker)
    th.start()
    th.join()
    gc.collect()
    assert len(refs) == 2 and all(r() is None for r in refs)
    assert model.thread_cache() is mine


def test_step_observe_scratch_is_per_thread() -> None:
    """The blocks' cached scratch (coefficients, fields) is per thread: threads stepping
    one model at once (switching every microsecond) get the bits of sequential steps."""
    import sys
    import threading

    cfg = _config(**PARITY_CONFIGS["hetero_terminal"])
    model = model_of(cfg)
    B, n = 64, cfg.n_followers
    start = sim.init(model, _x0(cfg, B))
    inputs = [np.random.default_rng(t).uniform(-3, 3, (4, B, n)) for t in range(3)]

    def run(us: np.ndarray) -> list[bytes]:
        state, out = start, []
        for u in us:
            obs = np.empty((B, n, sim.OBS_DIM), dtype=np.float32)
            res, _ = sim.step_observe(model, state, u, block_vehicles=8 * cfg.n_vehicles,
                                      observations=obs)
            state = res.state
            out += [_bits(obs), _bits(res.reward), _bits(state.x)]
        return out

    ref = [run(us) for us in inputs]
    got: list[list[bytes]] = [[] for _ in inputs]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=lambda t=t: got[t].extend(run(inputs[t])))
                   for t in range(len(inputs))]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        sys.setswitchinterval(interval)
    assert got == ref


# ---------------------------------------------------------------- mutation killers
# Each pins a documented behaviour of platoon_env.core.sim that a mutant
# changed unnoticed by the tests above, against a reference written out here
# (docs/dev/mutation.md).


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
