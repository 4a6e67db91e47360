"""The ParallelEnv: upstream API checkers, determinism, returns = -PI, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, given, settings
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

import platoon_env
from platoon_env import PlatoonParallelEnv, paper_example, paper_random, parallel_env
from platoon_env.core import game
from platoon_env.core.config import DEFAULT_U_MAX, RL_U_MAX
from platoon_env.core.dynamics import continuous_matrices
from tests.helpers import configs, rollout


def small_random() -> PlatoonParallelEnv:
    return parallel_env(paper_random(horizon=3.0))


def test_parallel_api_test() -> None:
    parallel_api_test(small_random(), num_cycles=100)
    parallel_api_test(parallel_env(paper_example(dt=0.1, collision_avoidance="running",
                                                 reward_mode="shaped")), num_cycles=200)


def test_aec_api_test() -> None:
    api_test(parallel_to_aec(small_random()), num_cycles=100)
    api_test(platoon_env.env(paper_example(dt=0.1)), num_cycles=200)


def test_pettingzoo_registry() -> None:
    import pettingzoo

    par = pettingzoo.make("parallel", "platoon_env/platoon-v0")
    assert isinstance(par, PlatoonParallelEnv)
    assert par.metadata["name"] == "platoon_v0"
    aec = pettingzoo.make("aec", "platoon_env/platoon-v0")
    aec.reset(seed=0)
    assert aec.agent_selection == "vehicle_1"


def test_agents_named_after_paper_index_and_spaces_cached() -> None:
    env = parallel_env()
    assert env.possible_agents == ["vehicle_1", "vehicle_2", "vehicle_3", "vehicle_4"]
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert env.action_space(a).dtype == np.float32
        # parallel_env() is RL-ready: normalised actions of the RL bound
        assert env.action_space(a).high[0] == 1.0 and env.config.u_max == RL_U_MAX
    exact = PlatoonParallelEnv(paper_example())  # the paper's game: absolute, unbounded
    for a in exact.possible_agents:
        assert exact.action_space(a).high[0] == exact.config.u_max == DEFAULT_U_MAX


def test_np_random_is_the_seeded_generator() -> None:
    env = small_random()
    assert env.np_random is None  # no generator before the first reset
    env.reset(seed=4)
    rng = env.np_random
    assert isinstance(rng, np.random.Generator)
    env.reset()
    assert env.np_random is rng  # reset without a seed continues it
    env.reset(seed=4)
    assert env.np_random is not rng


def test_inputs_to_actions_inverts_the_action_map() -> None:
    env = parallel_env(paper_example(dt=0.1, action_scale="normalized", u_max=4.0))
    env.reset()
    u = np.array([1.0, -2.0, 0.5, 4.0])
    acts = env.inputs_to_actions(u)
    assert all(a.dtype == np.float32 and a.shape == (1,) for a in acts.values())
    np.testing.assert_array_equal(env.actions_to_inputs(acts), u)


def _episode(env: PlatoonParallelEnv, seed: int, steps: int = 30) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [np.stack(list(obs.values()))]
    for _ in range(steps):
        act = {a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.agents}
        obs, rew, *_ = env.step(act)
        out.append(np.stack(list(obs.values())))
        out.append(np.array(list(rew.values())))
    return out


def test_multistep_determinism_and_seed_dependence() -> None:
    a, b = small_random(), small_random()
    ea, eb = _episode(a, 7), _episode(b, 7)
    for x, y in zip(ea, eb, strict=True):
        np.testing.assert_array_equal(x, y)
    ec = _episode(b, 8)
    assert not np.array_equal(ea[0], ec[0])
    # reset without seed continues the generator: a new, different draw
    o1, _ = a.reset(seed=3)
    o2, _ = a.reset()
    assert not np.array_equal(o1["vehicle_1"], o2["vehicle_1"])
    # a deterministic scenario ignores the seed
    p = parallel_env()
    np.testing.assert_array_equal(p.reset(seed=1)[0]["vehicle_2"], p.reset(seed=2)[0]["vehicle_2"])


def test_observations_float32_and_in_space() -> None:
    env = small_random()
    for o in (o for o in _episode(env, 0, steps=29) if o.ndim == 2):
        assert o.dtype == np.float32
        for row, agent in zip(o, env.possible_agents, strict=True):
            assert env.observation_space(agent).contains(row)
    s = env.state()
    assert s.dtype == np.float32 and env.state_space.contains(s)


def test_observation_fields() -> None:
    env = parallel_env()
    obs, _ = env.reset()
    x = env.config.x0
    o = obs["vehicle_2"]
    y = x[1] - x[2] - np.array([2.0, 0, 0])
    np.testing.assert_allclose(o[0:3], y, rtol=1e-6)
    A, _ = continuous_matrices(0.5)
    np.testing.assert_allclose(o[3:6], scipy.linalg.expm(10 * A) @ y, rtol=1e-5)
    assert o[6] == pytest.approx(x[1, 0] - x[2, 0] - 1.0)
    assert o[7] == 1.0 and o[8] == 0.0
    np.testing.assert_allclose(o[9:12], [3.0, 10.0, 0.5])


def test_return_equals_minus_pi_on_paper_example() -> None:
    cfg = paper_example(dt=0.05)
    rng = np.random.default_rng(0)
    acts = rng.normal(0, 2, size=(cfg.n_steps, 4)).astype(np.float32).astype(float)
    rec = rollout(parallel_env(cfg), acts)
    pi = game.performance_index(rec["states"], rec["u"], dt=cfg.dt, spacing=cfg.spacing,
                                safe=cfg.safe_distance, omega=cfg.omega, mu=cfg.mu,
                                epsilon=cfg.epsilon)
    np.testing.assert_allclose(rec["returns"], -pi["total"], rtol=1e-9)
    np.testing.assert_allclose([rec["infos"][a]["pi"] for a in rec["infos"]], pi["total"],
                               rtol=1e-12)
    # effort integral of a piecewise-constant input is exact: dt * sum u^2
    np.testing.assert_allclose(pi["effort"], cfg.dt * (acts**2).sum(0), rtol=1e-12)
    # T is part of the game: a termination, not a truncation
    assert all(rec["term"].values()) and not any(rec["trunc"].values())


def _independent_trajectory(cfg, u):  # type: ignore[no-untyped-def]
    """ZOH by scipy.linalg.expm of the augmented matrix, vehicle by vehicle."""
    taus = (cfg.leader_tau, *cfg.tau)
    x = np.array(cfg.x0)
    out = [x.copy()]
    mats = []
    for tau in taus:
        A, B = continuous_matrices(tau)
        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = A * cfg.dt, B * cfg.dt
        E = scipy.linalg.expm(M)
        mats.append((E[:3, :3], E[:3, 3]))
    for k in range(u.shape[0]):
        x = np.stack([Ad @ x[i] + Bd * u[k, i] for i, (Ad, Bd) in enumerate(mats)])
        out.append(x)
    return np.array(out)


@given(cfg=configs())
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_return_equals_minus_pi_property(cfg) -> None:  # type: ignore[no-untyped-def]
    """Over random valid configs (all effort/CA/reward modes, heterogeneous tau, leader
    inputs): return = -J_i (shaped: -J_i + offset), J_i from the recorded trajectory,
    and the trajectory equals an independent expm-based ZOH integration."""
    env = parallel_env(cfg)
    rng = np.random.default_rng(0)
    bound = 1.0 if cfg.action_scale == "normalized" else cfg.u_max
    acts = rng.uniform(-bound, bound, size=(cfg.n_steps, cfg.n_followers))
    rec = rollout(env, acts)
    np.testing.assert_allclose(rec["states"], _independent_trajectory(cfg, rec["u"]),
                               rtol=1e-9, atol=1e-9)
    pi = game.performance_index(
        rec["states"], rec["u"], dt=cfg.dt, spacing=cfg.spacing, safe=cfg.safe_distance,
        omega=cfg.omega, mu=cfg.mu, epsilon=cfg.epsilon, effort=cfg.effort,
        collision_avoidance=cfg.collision_avoidance)
    offset = np.array([rec["infos"][a]["shaping_offset"] for a in env.possible_agents])
    if cfg.reward_mode == "terminal":
        np.testing.assert_array_equal(offset, 0.0)
    else:
        # the documented constant: omega |y_hat_0|^2 (+ terminal CA term) with
        # y_hat_0 = e^{T A_{i-1}} x_{i-1}(0) - e^{T A_i} x_i(0) - d_hat_i
        taus = (cfg.leader_tau, *cfg.tau)
        free = np.stack([scipy.linalg.expm(cfg.horizon * continuous_matrices(t)[0]) @ x
                         for t, x in zip(taus, cfg.x0, strict=True)])
        yhat = game.errors(free, cfg.spacing)
        ref = game.terminal_error_cost(yhat, cfg.omega)
        if cfg.collision_avoidance == "terminal":
            ref = ref + game.collision_term(yhat, cfg.spacing, cfg.safe_distance, cfg.mu,
                                            cfg.epsilon)
        np.testing.assert_allclose(offset, ref, rtol=1e-9, atol=1e-12)
    scale = np.maximum(np.abs(pi["total"]), 1.0)
    np.testing.assert_allclose((rec["returns"] - offset + pi["total"]) / scale, 0.0, atol=1e-9)


def test_shaping_offset_depends_on_initial_state_only() -> None:
    cfg = paper_example(dt=0.1, reward_mode="shaped", collision_avoidance="terminal")
    rng = np.random.default_rng(1)
    r1 = rollout(parallel_env(cfg), rng.normal(size=(100, 4)))
    r2 = rollout(parallel_env(cfg), np.zeros((100, 4)))
    o1 = [r1["infos"][a]["shaping_offset"] for a in r1["infos"]]
    o2 = [r2["infos"][a]["shaping_offset"] for a in r2["infos"]]
    np.testing.assert_array_equal(o1, o2)
    # with zero input the free-response prediction is exact: every shaped reward is 0
    env = parallel_env(cfg)
    env.reset()
    for _ in range(5):
        _, rew, *_ = env.step({a: np.zeros(1, np.float32) for a in env.agents})
        np.testing.assert_allclose(list(rew.values()), 0.0, atol=1e-9)


def test_shaped_reward_is_dense() -> None:
    cfg = paper_example(dt=0.1, reward_mode="shaped")
    env = parallel_env(cfg)
    env.reset()
    _, rew, *_ = env.step({a: np.ones(1, np.float32) for a in env.agents})
    assert all(abs(r) > 1e-3 for r in rew.values())


# ------------------------------------------------------------------ bad input
def _snapshot(env: PlatoonParallelEnv) -> list[np.ndarray]:
    return [np.array(f, copy=True) for f in env.sim_state]


def _assert_unchanged(env: PlatoonParallelEnv, snap: list[np.ndarray]) -> None:
    for a, b in zip(_snapshot(env), snap, strict=True):
        np.testing.assert_array_equal(a, b)


def test_bad_actions_raise_and_leave_state_unchanged() -> None:
    env = parallel_env(paper_example(dt=0.1))
    env.reset(seed=0)
    env.step({a: np.zeros(1, np.float32) for a in env.agents})
    snap = _snapshot(env)
    good = {a: np.zeros(1, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="vehicle_3"):
        env.step({**good, "vehicle_3": np.array([np.nan], np.float32)})
    _assert_unchanged(env, snap)
    with pytest.raises(ValueError, match="vehicle_2"):
        env.step({**good, "vehicle_2": np.array([np.inf], np.float32)})
    with pytest.raises(ValueError, match=r"vehicle_1 must have shape \(1,\)"):
        env.step({**good, "vehicle_1": np.zeros(2)})
    with pytest.raises(ValueError, match="vehicle_4 is not numeric"):
        env.step({**good, "vehicle_4": "fast"})
    missing = dict(good)
    del missing["vehicle_2"]
    with pytest.raises(KeyError, match=r"missing \['vehicle_2'\]") as exc:
        env.step(missing)
    assert "vehicle_1" in str(exc.value) and "vehicle_4" in str(exc.value)
    with pytest.raises(KeyError, match=r"unknown \['vehicle_9'\]"):
        env.step({**good, "vehicle_9": np.zeros(1)})
    _assert_unchanged(env, snap)
    assert env.agents == env.possible_agents


def test_out_of_range_actions_clipped_and_reported() -> None:
    env = parallel_env(paper_example(dt=0.1))
    env.reset()
    act = {a: np.zeros(1, np.float32) for a in env.agents}
    act["vehicle_2"] = np.array([2 * env.config.u_max], np.float32)
    _, _, _, _, infos = env.step(act)
    assert infos["vehicle_2"]["clipped"] and not infos["vehicle_1"]["clipped"]
    assert infos["vehicle_2"]["u"] == env.config.u_max
    _, _, _, _, infos = env.step({a: np.zeros(1, np.float32) for a in env.agents})
    assert not infos["vehicle_2"]["clipped"]


def test_normalized_action_scale() -> None:
    env = parallel_env(paper_example(dt=0.1, action_scale="normalized", u_max=4.0))
    assert env.action_space("vehicle_1").high[0] == 1.0
    env.reset()
    _, _, _, _, infos = env.step({a: np.full(1, 0.5, np.float32) for a in env.agents})
    assert infos["vehicle_1"]["u"] == 2.0
    _, _, _, _, infos = env.step({a: np.full(1, -3.0, np.float32) for a in env.agents})
    assert infos["vehicle_1"]["u"] == -4.0 and infos["vehicle_1"]["clipped"]


def test_step_before_reset_and_after_end() -> None:
    env = parallel_env(paper_example(dt=1.0))
    with pytest.raises(RuntimeError, match="before reset"):
        env.step({})
    env.reset()
    for _ in range(10):
        env.step({a: np.zeros(1, np.float32) for a in env.possible_agents})
    assert env.agents == []
    with pytest.raises(RuntimeError, match="episode ended"):
        env.step({a: np.zeros(1, np.float32) for a in env.possible_agents})


def test_collisions_recorded_or_terminate() -> None:
    # the paper's zero-input rollout: vehicle 1 closes on the leader (gap 5 m, +0.5 m/s,
    # +1 m/s^2 relative acceleration decaying) -- a collision with r = 1
    cfg = paper_example(dt=0.1)
    rec = rollout(parallel_env(cfg), np.zeros((100, 4)))
    assert rec["infos"]["vehicle_1"]["collided"]
    assert rec["infos"]["vehicle_1"]["min_gap"] < 1.0
    gaps = rec["states"][:, :-1, 0] - rec["states"][:, 1:, 0]
    np.testing.assert_allclose([rec["infos"][a]["min_gap"] for a in rec["infos"]], gaps.min(0))
    assert rec["states"].shape[0] == 101
    env = parallel_env(cfg.replace(terminate_on_collision=True, collision_penalty=7.0))
    rec2 = rollout(env, np.zeros((100, 4)))
    k = rec2["states"].shape[0] - 1
    assert k < 100 and all(rec2["term"].values()) and not any(rec2["trunc"].values())
    first = int(np.argmax((gaps < 1.0).any(axis=1)))
    assert k == first
    assert rec2["infos"]["vehicle_1"]["penalty"] == 7.0
    assert env.agents == []


def test_reset_initial_state_option() -> None:
    env = parallel_env(paper_random())
    x0 = np.array(paper_example().x0)
    x0[0, 1] = 3.0
    env.reset(options={"initial_state": x0})
    np.testing.assert_array_equal(env.sim_state.x[0], x0)
    with pytest.raises(ValueError, match="strictly ordered"):
        env.reset(options={"initial_state": x0[::-1]})
    with pytest.warns(UserWarning, match="unknown reset options"):
        env.reset(options={"x0": x0})


def test_render_rgb_array_and_human() -> None:
    env = parallel_env(paper_example(dt=0.1), render_mode="rgb_array")
    env.reset()
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 0
    import matplotlib

    matplotlib.use("Agg")
    h = parallel_env(paper_example(dt=0.1), render_mode="human")
    h.reset()
    assert h.render() is None
    h.step({a: np.zeros(1, np.float32) for a in h.agents})
    h.close()
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(render_mode="ascii")


# ------------------------------------------------------------------ finite horizon, RL-ready
def _zeros(env: PlatoonParallelEnv) -> dict[str, np.ndarray]:
    return {a: np.zeros(1, np.float32) for a in env.possible_agents}


def test_horizon_is_a_termination() -> None:
    """Reaching T terminates every agent (T is part of the game: the terminal cost is
    paid at T and time to go is observed), never truncates; earlier steps neither."""
    env = parallel_env(paper_example(dt=0.1))
    env.reset(seed=0)
    for k in range(1, env.config.n_steps + 1):
        obs, rew, term, trunc, infos = env.step(_zeros(env))
        assert not any(trunc.values())
        assert all(v == (k == env.config.n_steps) for v in term.values())
    assert env.agents == []
    assert all(o[7] == 0.0 for o in obs.values())  # time to go: s_T is terminal
    assert all(i["terminal"] > 0 for i in infos.values())  # the terminal cost is paid


def test_max_cycles_truncates_before_the_horizon() -> None:
    """A step limit outside the game (PettingZoo's max_cycles) truncates; one at or
    beyond K never fires (the game terminates first)."""
    env = parallel_env(paper_example(dt=0.1), max_cycles=7)
    for _ in range(2):  # and again after a reset
        env.reset(seed=0)
        for k in range(1, 8):
            _, _, term, trunc, _ = env.step(_zeros(env))
            assert not any(term.values())
            assert all(v == (k == 7) for v in trunc.values())
        assert env.agents == []
    env = parallel_env(paper_example(dt=0.1, terminate_on_collision=True), max_cycles=90)
    rec = rollout(env, np.zeros((100, 4)))  # collides before step 90: a termination
    assert all(rec["term"].values()) and not any(rec["trunc"].values())
    env = parallel_env(paper_example(dt=0.1), max_cycles=100)
    rec = rollout(env, np.zeros((100, 4)))
    assert all(rec["term"].values()) and not any(rec["trunc"].values())
    with pytest.raises(ValueError, match="max_cycles must be an integer >= 1"):
        parallel_env(max_cycles=0)
    import pettingzoo

    par = pettingzoo.make("parallel", "platoon_env/platoon-v0", max_cycles=3)
    assert par.max_cycles == 3


def test_aec_form_terminates_at_the_horizon() -> None:
    aec = platoon_env.env(paper_example(dt=0.5))
    aec.reset(seed=0)
    ends = []
    for agent in aec.agent_iter():
        _, _, term, trunc, _ = aec.last()
        if term or trunc:
            ends.append((agent, term, trunc))
            aec.step(None)
        else:
            aec.step(np.zeros(1, np.float32))
    assert [a for a, *_ in ends] == aec.possible_agents
    assert all(term and not trunc for _, term, trunc in ends)
    assert all(aec.terminations.get(a, True) for a in aec.possible_agents)
    # with a step limit outside the game, the AEC form truncates instead
    aec = platoon_env.env(paper_example(dt=0.5), max_cycles=4)
    aec.reset(seed=0)
    ends = []
    for _agent in aec.agent_iter():
        _, _, term, trunc, _ = aec.last()
        if term or trunc:
            ends.append((term, trunc))
            aec.step(None)
        else:
            aec.step(np.zeros(1, np.float32))
    assert ends and all(trunc and not term for term, trunc in ends)


def test_registered_defaults_are_rl_ready() -> None:
    """pettingzoo.make, parallel_env() and env() give the paper example with actions in
    [-1, 1] mapped to u = RL_U_MAX * a; an explicit config is used as given."""
    import pettingzoo

    for par in (pettingzoo.make("parallel", "platoon_env/platoon-v0"), parallel_env(),
                platoon_env.env().unwrapped):
        cfg = par.config
        assert cfg == paper_example(action_scale="normalized", u_max=RL_U_MAX)
        for a in par.possible_agents:
            box = par.action_space(a)
            np.testing.assert_array_equal([box.low[0], box.high[0]], [-1.0, 1.0])
        par.reset(seed=0)
        _, _, _, _, infos = par.step({a: np.full(1, -2.0, np.float32) for a in par.agents})
        assert all(i["u"] == -RL_U_MAX and i["clipped"] for i in infos.values())
    assert parallel_env(paper_example()).config == paper_example()
    assert parallel_env(u_max=5.0).config.u_max == 5.0  # overrides win
    assert parallel_env(action_scale="absolute").config.action_scale == "absolute"


def test_each_agent_owns_its_spaces() -> None:
    env = parallel_env()
    a1, a2 = env.possible_agents[:2]
    assert env.observation_space(a1) is not env.observation_space(a2)
    assert env.action_space(a1) is not env.action_space(a2)
    env.action_space(a1).seed(0)
    env.observation_space(a1).seed(0)
    s1 = env.action_space(a1).sample()
    o1 = env.observation_space(a1).sample()
    env.action_space(a1).seed(0)
    env.observation_space(a1).seed(0)
    env.action_space(a2).seed(123)  # must not reseed vehicle_1's spaces
    env.observation_space(a2).seed(123)
    np.testing.assert_array_equal(env.action_space(a1).sample(), s1)
    np.testing.assert_array_equal(env.observation_space(a1).sample(), o1)
    # and the cached objects are still returned after a reset
    before = (env.observation_space(a1), env.action_space(a1))
    env.reset(seed=1)
    assert (env.observation_space(a1), env.action_space(a1)) == before
    assert env.observation_space(a1) is before[0]


@pytest.mark.parametrize("scenario", ["leader_braking", "paper_random", "closing_in"])
def test_observations_within_their_finite_bounds(scenario: str) -> None:
    """Over episodes with clipped random actions (and a braking leader), every
    observation lies in its agent's Box, the bounded fields hit their bounds' sides, and
    the global state lies in state_space."""
    cfg = platoon_env.make_config(scenario, action_scale="normalized", u_max=6.0)
    env = parallel_env(cfg)
    rng = np.random.default_rng(0)
    seen_pred = np.zeros(cfg.n_followers)
    for ep in range(2):
        obs, _ = env.reset(seed=ep)
        while env.agents:
            for i, a in enumerate(env.possible_agents):
                assert env.observation_space(a).contains(obs[a]), (a, obs[a])
                seen_pred[i] = max(seen_pred[i], abs(float(obs[a][8])))
            assert env.state_space.contains(env.state())
            acts = {a: rng.uniform(-1.5, 1.5, 1).astype(np.float32) for a in env.agents}
            obs, *_ = env.step(acts)
    # clipped followers' inputs reach exactly u_max, the upper end of the box
    np.testing.assert_array_equal(seen_pred[1:], 6.0)


# ---------------------------------------------------------------- issue 13, item 8
def _rng_state(env: PlatoonParallelEnv) -> dict:  # type: ignore[type-arg]
    assert env.np_random is not None
    return env.np_random.bit_generator.state


@pytest.mark.parametrize("bad, message", [
    (np.array([0.5 + 1j]), "complex128"),
    (True, r"True \(bool\)"),
    (np.array([True]), r"\(bool_?\)"),  # numpy 1.x names np.bool_ "bool_"
    (np.zeros((1, 1)), r"must have shape \(1,\) or be a scalar, got shape \(1, 1\)"),
    (None, r"got None"),
    ("0.5", r"got '0.5' \(str\)"),
])
def test_non_real_and_misshapen_actions_are_refused(bad, message) -> None:  # type: ignore[no-untyped-def]
    """Complex actions lost their imaginary part, True was 1, (1, 1) was accepted and
    None was reported as nan: now each is refused naming the agent, state untouched."""
    env = parallel_env(paper_example(dt=0.1))
    env.reset(seed=0)
    env.step({a: np.zeros(1, np.float32) for a in env.agents})
    snap, rng = _snapshot(env), _rng_state(env)
    good = {a: np.zeros(1, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match=rf"action of vehicle_2 .*{message}"):
        env.step({**good, "vehicle_2": bad})
    _assert_unchanged(env, snap)
    assert _rng_state(env) == rng and env.agents == env.possible_agents
    env.step(good)  # the env goes on as if the refused call had not happened


def test_aec_form_checks_each_action_when_given() -> None:
    """The AEC conversion queued actions until the cycle's last agent, so a bad action of
    vehicle_2 was reported at vehicle_4 and stayed queued: every later cycle failed."""
    aec = platoon_env.env(paper_example(dt=0.1))
    aec.reset(seed=0)
    snap = [np.array(f, copy=True) for f in aec.unwrapped.sim_state]
    aec.step(np.zeros(1, np.float32))
    assert aec.agent_selection == "vehicle_2"
    for bad in (np.array([np.nan]), np.array([1j]), True, np.zeros((1, 1)), None):
        with pytest.raises(ValueError, match="action of vehicle_2"):
            aec.step(bad)
        assert aec.agent_selection == "vehicle_2"  # refused: still vehicle_2's turn
    for _ in range(3):
        aec.step(np.zeros(1, np.float32))
    assert aec.agent_selection == "vehicle_1"
    after = aec.unwrapped.sim_state
    assert int(after.k[0]) == 1 and not np.array_equal(after.x, snap[0])
    # the cycle ran with the good actions only: the same state as a ParallelEnv's
    par = parallel_env(paper_example(dt=0.1))
    par.reset(seed=0)
    par.step({a: np.zeros(1, np.float32) for a in par.agents})
    np.testing.assert_array_equal(after.x, par.sim_state.x)
    # dead agents still step with None (the AEC protocol)
    aec = platoon_env.env(paper_example(dt=5.0))
    aec.reset(seed=0)
    for agent in aec.agent_iter():
        _, _, term, trunc, _ = aec.last()
        aec.step(None if term or trunc else np.zeros(1, np.float32))
        assert agent.startswith("vehicle_")


def test_reset_initial_state_none_is_the_configs_start() -> None:
    """``{"initial_state": None}`` used to start from a generic platoon (the config's
    default initial state for its spacing), not the config's start: it is now the same
    as leaving the option out."""
    cfg = paper_example(dt=0.1)
    env = parallel_env(cfg)
    env.reset(seed=0, options={"initial_state": None})
    np.testing.assert_array_equal(env.sim_state.x[0], cfg.x0)
    noisy = parallel_env(paper_random())
    a, _ = noisy.reset(seed=3, options={"initial_state": None})
    b, _ = parallel_env(paper_random()).reset(seed=3)
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_refused_reset_leaves_the_env_as_it_was() -> None:
    """An explicit start inside the safe distance is refused as the config refuses it
    (naming the pair), before the generator is reseeded or the episode replaced."""
    cfg = paper_example(dt=0.1)
    env = parallel_env(cfg)
    env.reset(seed=0)
    env.step({a: np.zeros(1, np.float32) for a in env.agents})
    snap, rng = _snapshot(env), _rng_state(env)
    inside = np.array(cfg.x0)
    inside[3, 0] = inside[2, 0] - 0.5 * cfg.safe_distance[2]
    with pytest.raises(ValueError, match="vehicles 2 and 3 start inside the safe distance"):
        env.reset(seed=5, options={"initial_state": inside})
    with_bool = np.array(cfg.x0, dtype=object)
    with_bool[1, 2] = True
    for bad in (with_bool, cfg.x0 + 0j, "x0", np.zeros((4, 3)), cfg.x0[::-1]):
        with pytest.raises(ValueError, match="initial_state"):
            env.reset(seed=5, options={"initial_state": bad})
    _assert_unchanged(env, snap)
    assert _rng_state(env) == rng and env.agents == env.possible_agents
    on_the_edge = np.array(cfg.x0)
    on_the_edge[3, 0] = on_the_edge[2, 0] - cfg.safe_distance[2]  # gap == r: refused too
    with pytest.raises(ValueError, match="inside the safe distance"):
        env.reset(options={"initial_state": on_the_edge})


def test_state_values_relative_to_the_leader() -> None:
    """state() was only checked for dtype and membership in an unbounded box, so
    absolute positions passed (issue 13, item 10): every entry against the raw state."""
    from platoon_env import make_config

    cfg = make_config("leader_braking", dt=0.1)  # the leader moves and brakes
    env = parallel_env(cfg)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for k in range(1, 13):
        act = {a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.agents}
        _, _, _, _, infos = env.step(act)
        s, x = env.state(), env.sim_state.x[0]
        assert x[0, 0] != 0.0  # so absolute and relative positions differ
        ref = [1.0 - k / cfg.n_steps]
        for j in range(cfg.n_vehicles):
            u = cfg.leader_accel[k - 1] if j == 0 else infos[f"vehicle_{j}"]["u"]
            ref += [x[j, 0] - x[0, 0], x[j, 1], x[j, 2], u]
        np.testing.assert_array_equal(s, np.array(ref, dtype=np.float32))
    aec = platoon_env.env(cfg)
    aec.reset(seed=0)
    np.testing.assert_array_equal(aec.state()[1::4],
                                  (cfg.x0[:, 0] - cfg.x0[0, 0]).astype(np.float32))


# ---------------------------------------------------------------- the float path
#: Configs covering every branch of the core: rewards (terminal, shaped), collision
#: avoidance (terminal, running), efforts, lags (shared, per vehicle), a braking leader,
#: penalties, collisions that terminate, clipping (normalised and absolute actions), the
#: information options (noise, delay, loss, topologies) and max_cycles.
FLOAT_PATH_CONFIGS = {
    "paper_random": dict(scenario="paper_random"),
    "shaped_terminal_ca": dict(scenario="paper_random", reward_mode="shaped",
                               collision_avoidance="terminal"),
    "hetero_running_relative": dict(scenario="heterogeneous_lags",
                                    collision_avoidance="running", effort="relative",
                                    reward_mode="shaped"),
    "braking_penalty": dict(scenario="leader_braking", collision_penalty=3.0,
                            collision_avoidance="running", horizon=3.0),
    "closing_terminates": dict(scenario="closing_in", terminate_on_collision=True,
                               action_scale="normalized", u_max=5.0),
    "noise_delay_loss": dict(scenario="paper_random", sensor_noise=(0.1, 0.05, 0.02),
                             v2v_delay=2, packet_loss=0.3, horizon=3.0),
    "leader_topology": dict(scenario="leader_braking", topology="predecessor_leader",
                            packet_loss=0.2, v2v_delay=1, reward_mode="shaped",
                            horizon=3.0),
    "two_predecessor": dict(scenario="heterogeneous_lags", topology="two_predecessor",
                            sensor_noise=(0.2, 0.0, 0.1), horizon=3.0),
}


def _float_path_pair(name: str, max_cycles: int | None = None
                     ) -> tuple[PlatoonParallelEnv, PlatoonParallelEnv]:
    from platoon_env import make_config

    kw = dict(FLOAT_PATH_CONFIGS[name])
    cfg = make_config(kw.pop("scenario"), **kw)
    fast = PlatoonParallelEnv(cfg, max_cycles=max_cycles)
    core = PlatoonParallelEnv(cfg, max_cycles=max_cycles)
    core._fast = False  # the batched core (a batch of one), as for large platoons
    return fast, core


def _same_bits(a: object, b: object, what: str) -> None:
    """a and b equal bit for bit (the sign of zero included), containers recursively."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), what
        for key in a:
            _same_bits(a[key], b[key], f"{what}[{key!r}]")
        return
    assert type(a) is type(b), (what, type(a), type(b))
    if isinstance(a, tuple):
        assert len(a) == len(b), what  # type: ignore[arg-type]
        for i, (x, y) in enumerate(zip(a, b, strict=True)):  # type: ignore[call-overload]
            _same_bits(x, y, f"{what}[{i}]")
        return
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, what  # type: ignore[union-attr]
        assert a.tobytes() == b.tobytes(), what  # type: ignore[union-attr]
    elif isinstance(a, float):
        assert np.float64(a).tobytes() == np.float64(b).tobytes(), (what, a, b)
    else:
        assert a == b, (what, a, b)


@pytest.mark.parametrize("name", list(FLOAT_PATH_CONFIGS))
def test_float_path_equals_the_batched_core(name: str) -> None:
    """A small platoon steps on Python floats (sim_one.one_step); the batched core (a
    batch of one) must give the same bits: observations, rewards, flags, infos, the
    global state, the core state and the information state, over several episodes of
    random actions (clipping included), through resets and the episode ends."""
    fast, core = _float_path_pair(name)
    rng = np.random.default_rng(3)
    for episode in range(3):
        _same_bits(fast.reset(seed=episode), core.reset(seed=episode), "reset")
        assert fast._one is not None and core._one is None  # each on its own path
        hi = float(fast.action_space("vehicle_1").high[0])
        while fast.agents:
            scale = min(1.3 * hi, 4.0)
            actions = {a: rng.uniform(-scale, scale, 1).astype(np.float32)
                       for a in fast.agents}
            if rng.random() < 0.2:  # plain floats too
                actions = {a: float(v[0]) for a, v in actions.items()}
            _same_bits(fast.step(actions), core.step(actions), f"{name} step")
            _same_bits(fast.state(), core.state(), "state()")
            _same_bits(fast.observe(), core.observe(), "observe()")
            for f, c in zip(fast.sim_state, core.sim_state, strict=True):
                _same_bits(f, c, "sim_state")
            if fast.info_state is not None:
                for f, c in zip(fast.info_state, core.info_state, strict=True):  # type: ignore[arg-type]
                    _same_bits(f, c, "info_state")
        assert not core.agents


def test_float_path_with_max_cycles_and_explicit_starts() -> None:
    fast, core = _float_path_pair("braking_penalty", max_cycles=7)
    x0 = fast.config.x0.copy()
    x0[1:, 1] += 0.3
    for env in (fast, core):
        env.reset(seed=1, options={"initial_state": x0})
    zero = {a: 0.25 for a in fast.possible_agents}
    for _ in range(7):
        _same_bits(fast.step(zero), core.step(zero), "step")
    assert not fast.agents and not core.agents


def test_float_path_state_layout_and_size_switch() -> None:
    """The core state the float path hands out is C-contiguous, as the batched core's
    (baselines compute from it; a layout can change a matrix product's last bits);
    platoons above FLOAT_PATH_MAX_FOLLOWERS use the batched core."""
    from platoon_env import PlatoonConfig
    from platoon_env.envs.parallel import FLOAT_PATH_MAX_FOLLOWERS

    env = small_random()
    env.reset(seed=0)
    env.step({a: 0.1 for a in env.possible_agents})
    assert env._one is not None
    assert all(f.flags.c_contiguous for f in env.sim_state)
    big = PlatoonParallelEnv(PlatoonConfig(n_followers=FLOAT_PATH_MAX_FOLLOWERS + 1))
    big.reset(seed=0)
    assert big._one is None and not big._fast
    big.step({a: 0.0 for a in big.possible_agents})
    assert big.sim_state.x.shape == (1, FLOAT_PATH_MAX_FOLLOWERS + 2, 3)


def test_inputs_of_equals_the_array_path() -> None:
    """ActionMap.inputs_of (the float path's action check) is inputs(from_dict(...)):
    the same inputs and flags bit for bit, the same errors word for word."""
    from platoon_env.envs.spaces import ActionMap

    rng = np.random.default_rng(0)
    for cfg in (paper_random(), paper_random(action_scale="normalized")):
        amap = ActionMap.of(cfg)
        for _ in range(200):
            a = rng.uniform(-1.5, 1.5, 4) * amap.bound
            a[rng.random(4) < 0.2] = amap.bound * rng.choice([-1.0, 1.0])  # on the edge
            acts = {f"vehicle_{i + 1}": (float(v) if i % 2 else np.array([v], np.float32))
                    for i, v in enumerate(a)}
            u, clipped = amap.inputs(amap.from_dict(acts)[None])
            u1, clipped1 = amap.inputs_of(acts)
            assert np.array(u1).tobytes() == u[0].tobytes()
            assert clipped1 == clipped[0].tolist()
        for bad in (np.nan, np.inf, -np.inf):
            acts = {f"vehicle_{i}": 0.0 for i in range(1, 5)}
            acts["vehicle_3"] = bad
            with pytest.raises(ValueError) as ref:
                amap.inputs(amap.from_dict(acts)[None])
            with pytest.raises(ValueError) as got:
                amap.inputs_of(acts)
            assert str(got.value) == str(ref.value)


def test_observation_spaces_equal_the_per_vehicle_spaces() -> None:
    from platoon_env import make_config
    from platoon_env.envs.spaces import (
        joint_observation_space,
        observation_space,
        observation_spaces,
    )

    for cfg in (paper_random(), make_config("heterogeneous_lags", topology="two_predecessor"),
                make_config("leader_braking", topology="predecessor_leader")):
        boxes = observation_spaces(cfg)
        assert len(boxes) == cfg.n_followers and len({id(b) for b in boxes}) == len(boxes)
        for i, box in enumerate(boxes, 1):
            assert box == observation_space(cfg, i)
        joint = joint_observation_space(cfg)
        np.testing.assert_array_equal(joint.low, np.concatenate([b.low for b in boxes]))
        np.testing.assert_array_equal(joint.high, np.concatenate([b.high for b in boxes]))
