"""platoon_env.jax against the numpy ParallelEnv: the same start, actions and information
draws give the numpy env's float64 states, rewards, PIs and observation fields to RTOL
(plus an absolute tolerance of ATOL times the quantity's scale near zero) and its float32
observations within one ulp, for every effort, collision mode, reward mode, action scale,
terminate_on_collision and information option; the JAX draws' statistics against the
numpy samplers'; vmap over a batch of lags; the JaxMARL interface and auto-reset."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest

jax = pytest.importorskip("jax")

import jax.numpy as jnp  # noqa: E402
from gymnasium.utils import seeding  # noqa: E402

from platoon_env.core import information, sim  # noqa: E402
from platoon_env.core.config import PlatoonConfig  # noqa: E402
from platoon_env.core.initial_states import sample_initial_states  # noqa: E402
from platoon_env.core.model import model_of  # noqa: E402
from platoon_env.core.scenarios import paper_example, paper_random  # noqa: E402
from platoon_env.envs.parallel import PlatoonParallelEnv  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _x64():
    """float64 for the parity tests, set by the test (never by an import)."""
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)


RTOL = 1e-9
ATOL = 1e-12  # times the scale of the compared quantity (its largest magnitude, >= 1)
COMBOS = list(itertools.product(("absolute", "relative"), ("off", "terminal", "running"),
                                ("terminal", "shaped")))
INFO_OPTIONS = (
    {},
    {"sensor_noise": (0.2, 0.1, 0.05)},
    {"v2v_delay": 2},
    {"packet_loss": 0.4},
    {"topology": "predecessor_leader", "v2v_delay": 1, "packet_loss": 0.3},
    {"topology": "two_predecessor", "sensor_noise": (0.1, 0.1, 0.1), "packet_loss": 0.5},
)


def _config(i: int, effort: str, ca: str, reward: str) -> PlatoonConfig:
    """A short (K = 12) paper-example game of the given modes; the action scale,
    terminate_on_collision, a penalty, distinct lags and the information options vary
    with ``i``."""
    info = INFO_OPTIONS[i % len(INFO_OPTIONS)]
    return paper_example(
        horizon=1.2, dt=0.1, effort=effort, collision_avoidance=ca, reward_mode=reward,
        action_scale="normalized" if i % 2 else "absolute", u_max=6.0,
        terminate_on_collision=bool(i % 3 == 1), collision_penalty=0.0 if i % 4 else 2.0,
        tau=(0.5, 0.3, 0.7, 0.5) if i % 5 == 2 else 0.5,
        leader_accel=tuple(np.linspace(-1, 1, 12)) if i % 2 == 0 else None,
        reward_scale=100.0 if i % 3 == 2 else 1.0, **info)


def _draws(d: information.Draws, static) -> tuple[jnp.ndarray, jnp.ndarray]:
    n, L = static.n_followers, static.n_links
    loss = np.zeros((n, L)) if d.loss is None else d.loss[0]
    noise = np.zeros((n, 3)) if d.noise is None else d.noise[0]
    return information.Draws(jnp.asarray(loss), jnp.asarray(noise))


def _close(name: str, got, want, worst: dict[str, float]) -> None:
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    scale = max(1.0, float(np.max(np.abs(want))) if want.size else 1.0)
    err = np.abs(got - want)
    assert np.all(err <= RTOL * np.abs(want) + ATOL * scale), (name, got, want)
    rel = err / np.maximum(np.abs(want), ATOL * scale / RTOL)
    worst[name] = max(worst.get(name, 0.0), float(rel.max()) if rel.size else 0.0)


def _ulps(a: np.ndarray, b: np.ndarray) -> int:
    ia = a.astype(np.float32).view(np.int32).astype(np.int64)
    ib = b.astype(np.float32).view(np.int32).astype(np.int64)
    ia = np.where(ia < 0, np.int64(-2**31) - ia, ia)  # monotone in the float's value
    ib = np.where(ib < 0, np.int64(-2**31) - ib, ib)
    return int(np.max(np.abs(ia - ib)))


def _numpy_fields(model, state_before, u, info_after, x_after, k_after) -> np.ndarray:
    """(N, D) float64 observation fields of the numpy core after the step."""
    _, F = sim.step_observe(model, state_before, u[None])
    if info_after is not None:
        F = information.observe_into(model, x_after[None], np.array([k_after]), info_after,
                                     F.copy())
    n1 = model.n_followers + 1
    return F.reshape(F.shape[0], 1, n1)[:, 0, :-1].T


def _pair(cfg: PlatoonConfig, seed: int, worst: dict[str, float]) -> int:
    """Step the numpy env and the JAX env side by side for an episode from the same
    start, actions and draws; returns the ulp distance of the float32 observations."""
    from platoon_env.jax import make_env, pi_of

    jenv = make_env(cfg)
    model = model_of(cfg)
    rng = np.random.default_rng(seed + 100)
    x0 = np.array(cfg.x0)
    x0[1:, 1] += rng.uniform(-2, 4, cfg.n_followers)  # some close in and collide
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=seed, options={"initial_state": x0})
    replay, _ = seeding.np_random(seed)  # the env's own draws, replayed
    d0 = (information.draw(model, replay, step=False) if cfg.imperfect_information
          else information.Draws(None, None))
    state = jenv.reset_to(x0, _draws(d0, jenv.static))
    transition = jax.jit(jenv.transition)
    ulps = _ulps(np.stack([obs[a] for a in env.possible_agents]),
                 np.asarray(jenv.observations_of(state)))
    bound = jenv.static.action_bound
    while env.agents:
        a = rng.uniform(-1.3 * bound, 1.3 * bound, cfg.n_followers).astype(np.float32)
        before = env.sim_state
        obs, rew, term, _, infos = env.step({ag: a[i:i + 1] for i, ag in
                                             enumerate(env.possible_agents)})
        d = (information.draw(model, replay) if cfg.imperfect_information
             else information.Draws(None, None))
        state, r = transition(state, jnp.asarray(a), _draws(d, jenv.static))
        s = env.sim_state
        _close("x", state.x, s.x[0], worst)
        _close("reward", r, [rew[ag] for ag in env.possible_agents], worst)
        for f in ("effort", "terminal", "collision_cost", "penalty", "min_gap"):
            _close(f, getattr(state, f), getattr(s, f)[0], worst)
        _close("u", state.u_prev, s.u_prev[0], worst)
        assert np.array_equal(np.asarray(state.collided), s.collided[0])
        assert np.array_equal(np.asarray(state.clipped),
                              [infos[ag]["clipped"] for ag in env.possible_agents])
        assert bool(state.done) == bool(term[env.possible_agents[0]])
        want = _numpy_fields(model, before, s.u_prev[0][1:], env.info_state, s.x[0],
                             int(s.k[0]))
        _close("fields", jenv.obs_fields_of(state), want, worst)
        ulps = max(ulps, _ulps(np.stack([obs[ag] for ag in env.possible_agents]),
                               np.asarray(jenv.observations_of(state))))
    _close("pi", pi_of(state), [infos[ag]["pi"] for ag in env.possible_agents], worst)
    _close("shaping_offset", state.shaping_offset,
           [infos[ag]["shaping_offset"] for ag in env.possible_agents], worst)
    return ulps


def test_parity_with_the_numpy_env():
    """Every effort x collision mode x reward mode, twice (the action scale,
    terminate_on_collision, penalty, lags and information options rotating)."""
    worst: dict[str, float] = {}
    ulps = 0
    i = 0
    for _rep in range(2):
        for effort, ca, reward in COMBOS:
            ulps = max(ulps, _pair(_config(i, effort, ca, reward), seed=i, worst=worst))
            i += 1
    assert ulps <= 1, ulps
    print("worst relative error per quantity:", {k: f"{v:.1e}" for k, v in worst.items()},
          "float32 observations within", ulps, "ulp")


def test_vmap_over_a_batch_of_lags():
    """One jitted reset + scan serves a batch of configs differing in tau; each row is
    the numpy env of its own tau."""
    from platoon_env.jax import make_env, pi_of, stack_params

    taus = (0.3, 0.5, 0.8)
    cfgs = [paper_example(horizon=2.0, tau=t, leader_tau=t) for t in taus]
    static, params = stack_params(cfgs)
    jenv = make_env(cfgs[0])
    K = cfgs[0].n_steps
    u = np.linspace(-1, 1, K)[:, None] * np.array([1.0, -0.5, 0.3, 0.2])  # (K, N)

    def episode(p):
        st = jenv.reset_to(p.x0, None, p)

        def body(st, a):
            st, r = jenv.transition(st, a, jenv_draws, p)
            return st, r

        st, rs = jax.lax.scan(body, st, jnp.asarray(u))
        return pi_of(st), rs.sum(0), st.x

    jenv_draws = jax.tree.map(jnp.zeros_like, _draws(information.Draws(None, None),
                                                     jenv.static))
    pis, rets, xs = jax.jit(jax.vmap(episode))(params)
    for b, cfg in enumerate(cfgs):
        env = PlatoonParallelEnv(cfg)
        env.reset(seed=0)
        for k in range(cfg.n_steps):
            _, _, _, _, infos = env.step({a: np.array([u[k, i]]) for i, a in
                                          enumerate(env.possible_agents)})
        np.testing.assert_allclose(np.asarray(pis[b]),
                                   [infos[a]["pi"] for a in env.possible_agents], rtol=RTOL)
        np.testing.assert_allclose(np.asarray(xs[b]), env.sim_state.x[0], rtol=RTOL,
                                   atol=1e-12 * 100)
    assert static.n_followers == 4
    with pytest.raises(ValueError, match="'effort'"):
        stack_params([cfgs[0], cfgs[1].replace(effort="relative")])


def test_initial_state_statistics_match_the_numpy_sampler():
    """Keys map to other draws than numpy seeds; the distribution is the same
    (mean and std of the accepted starts, rejection included)."""
    from platoon_env.jax import make_env

    cfg = paper_random(init_noise=(0.6, 0.5, 0.2))  # noisy enough to reject some draws
    n = 4000
    want = sample_initial_states(cfg, np.random.default_rng(0), n)
    jenv = make_env(cfg)
    got = np.asarray(jax.jit(jax.vmap(jenv.sample_initial_state))(
        jax.random.split(jax.random.PRNGKey(0), n)))
    sigma = np.array(cfg.init_noise)
    se = sigma / np.sqrt(n)
    assert np.all(np.abs(got.mean(0) - want.mean(0))[1:] <= 6 * se * np.sqrt(2))
    np.testing.assert_allclose(got.std(0)[1:], want.std(0)[1:], rtol=0.1)
    assert np.all(sim.game.gaps(got) > np.array(cfg.safe_distance))
    np.testing.assert_array_equal(got[:, 0], want[:, 0])  # the leader is not perturbed


def test_information_draws_statistics():
    """The JAX env's own draws: losses at rate p, noise of std sigma."""
    from platoon_env.jax import make_env
    from platoon_env.jax.imperfect import key_draws

    cfg = paper_example(packet_loss=0.3, sensor_noise=(0.2, 0.1, 0.05))
    jenv = make_env(cfg)
    d = jax.vmap(lambda k: key_draws(jenv.static, k, jnp.float64))(
        jax.random.split(jax.random.PRNGKey(1), 20000))
    assert abs(float((d.loss < 0.3).mean()) - 0.3) < 0.01
    np.testing.assert_allclose(np.asarray(d.noise).std(axis=(0, 1)), 1.0, rtol=0.02)
    _, st = jenv.reset(jax.random.PRNGKey(2))
    assert np.all(np.abs(np.asarray(st.info.noise)) < 6 * np.array(cfg.sensor_noise))


def test_jaxmarl_interface_and_auto_reset():
    """JaxMARL's MultiAgentEnv contract: names, spaces, dict structures, jit and vmap,
    auto-reset at T with the finished step's infos."""
    from platoon_env.jax import make_env

    jenv = make_env(horizon=0.5, dt=0.1)
    assert jenv.agents == [f"vehicle_{i}" for i in range(1, 5)]
    assert jenv.num_agents == 4 and jenv.agent_classes == {"followers": jenv.agents}
    sp = jenv.observation_space("vehicle_1")
    assert sp.shape == (12,) and sp.dtype == jnp.float32
    act = jenv.action_space("vehicle_1")
    assert act.shape == (1,) and float(act.high[0]) == 1.0
    a = act.sample(jax.random.PRNGKey(0))
    assert a.shape == (1,) and bool(act.contains(a))
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    obs, st = jax.vmap(jenv.reset)(keys)
    assert set(obs) == set(jenv.agents) and obs["vehicle_1"].shape == (8, 12)
    step = jax.jit(jax.vmap(jenv.step))
    acts = {ag: jnp.full((8, 1), 0.1) for ag in jenv.agents}
    for _ in range(5):
        obs, st, rew, done, infos = step(keys, st, acts)
        assert set(done) == set(jenv.agents) | {"__all__"}
    assert bool(done["__all__"].all())  # K = 5 steps
    assert np.all(np.asarray(st.k) == 0)  # reset
    assert np.all(np.asarray(infos["pi"]) > 0) and np.all(np.asarray(infos["t"]) == 0.5)
    assert np.all(np.asarray(obs["vehicle_1"])[:, 7] == 1.0)  # the new episode's time to go


def test_jaxmarl_style_log_wrapper():
    """A LogWrapper written as JaxMARL's (episode returns and lengths kept in a state
    wrapper, written into the infos) runs on the env under jit."""
    from typing import NamedTuple

    from platoon_env.jax import make_env

    class LogState(NamedTuple):
        env_state: object
        episode_returns: jnp.ndarray
        episode_lengths: jnp.ndarray
        returned_episode_returns: jnp.ndarray

    class LogWrapper:
        def __init__(self, env):
            self._env = env

        def reset(self, key):
            obs, st = self._env.reset(key)
            z = jnp.zeros(self._env.num_agents)
            return obs, LogState(st, z, jnp.zeros((), jnp.int32), z)

        def step(self, key, state, action):
            obs, st, rew, done, info = self._env.step(key, state.env_state, action)
            r = jnp.stack([rew[a] for a in self._env.agents])
            ep_ret = state.episode_returns + r
            ep_len = state.episode_lengths + 1
            d = done["__all__"]
            new = LogState(st, ep_ret * (1 - d), ep_len * (1 - d),
                           jnp.where(d, ep_ret, state.returned_episode_returns))
            info = {**info, "returned_episode_returns": new.returned_episode_returns,
                    "returned_episode": jnp.full(self._env.num_agents, d)}
            return obs, new, rew, done, info

    env = LogWrapper(make_env(horizon=0.5, dt=0.1, reward_mode="terminal"))
    obs, st = env.reset(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    acts = {a: jnp.zeros(1) for a in env._env.agents}
    for _ in range(5):
        obs, st, rew, done, info = step(jax.random.PRNGKey(1), st, acts)
    assert bool(info["returned_episode"].all())
    # terminal reward mode: the return is -J_i
    np.testing.assert_allclose(np.asarray(info["returned_episode_returns"]),
                               -np.asarray(info["pi"]), rtol=1e-12)


def test_importing_platoon_env_does_not_import_jax():
    code = "import sys, platoon_env; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_make_env_refuses_a_non_config():
    from platoon_env.jax import make_env

    with pytest.raises(TypeError, match="PlatoonConfig"):
        make_env("paper_example")  # type: ignore[arg-type]


def test_under_jaxmarls_own_log_wrapper() -> None:
    """Where jaxmarl is installed (docs/jax.md: a venv of its own), its LogWrapper runs
    the env and its returns are -J_i in terminal reward mode."""
    baselines = pytest.importorskip("jaxmarl.wrappers.baselines")
    from platoon_env.jax import make_env

    env = baselines.LogWrapper(make_env(horizon=0.5, dt=0.1))
    obs, st = env.reset(jax.random.PRNGKey(0))
    acts = {a: jnp.zeros(1) for a in env._env.agents}
    for _ in range(5):
        obs, st, rew, done, info = env.step(jax.random.PRNGKey(1), st, acts)
    assert bool(info["returned_episode"].all())
    np.testing.assert_allclose(np.asarray(info["returned_episode_returns"]),
                               -np.asarray(info["pi"]), rtol=1e-6)
