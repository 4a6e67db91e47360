"""Imperfect information (platoon_env.core.information): sensor noise, V2V delay and packet
loss, topologies. References: the true core state (sim.SimState, the inputs actually
applied), hand-written delay/hold rules, the free-response formula of the noise, and
independent ParallelEnvs for the batched adapters (platoon b == the env seeded s + b)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

import platoon_env  # noqa: F401  (registers the ids)
from platoon_env import PlatoonParallelEnv, make_config, paper_random
from platoon_env.core import information, initial_states, sim
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.information import (
    INFO_KEYS,
    delay_steps,
    draw,
    init,
    obs_fields,
)
from platoon_env.core.model import model_of
from platoon_env.envs.spaces import observation_space
from platoon_env.envs.vector import PlatoonVectorEnv
from tests.envs.test_batch import parallel_envs, stacked

SEED = 11
NOISE = (0.1, 0.1, 0.2)


def _cfg(**kw: Any) -> PlatoonConfig:
    return paper_random(**{"horizon": 3.0, **kw})


def _run(cfg: PlatoonConfig, seed: int, steps: int | None = None, action_seed: int = 0
         ) -> dict[str, list[Any]]:
    """One episode under random inputs: observations, infos, true states and inputs."""
    env = PlatoonParallelEnv(cfg)
    obs, infos = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    agents = env.possible_agents
    rec: dict[str, list[Any]] = {"obs": [np.stack([obs[a] for a in agents])],
                                 "infos": [infos], "x": [env.sim_state.x[0].copy()],
                                 "u": [], "rew": []}
    for _ in range(steps or cfg.n_steps):
        act = {a: rng.uniform(-0.5, 0.5, 1).astype(np.float32) for a in agents}
        obs, rew, _, _, infos = env.step(act)
        rec["obs"].append(np.stack([obs[a] for a in agents]))
        rec["infos"].append(infos)
        rec["x"].append(env.sim_state.x[0].copy())
        rec["u"].append(env.sim_state.u_prev[0].copy())
        rec["rew"].append([rew[a] for a in agents])
        if not env.agents:
            break
    return rec


# ------------------------------------------------------------------ config
def test_config_fields_defaults_and_validation() -> None:
    c = paper_random()
    assert c.sensor_noise == (0.0, 0.0, 0.0) and c.v2v_delay == 0
    assert c.packet_loss == 0.0 and c.topology == "predecessor"
    assert not c.imperfect_information
    for kw in (dict(sensor_noise=[0, 0, 0.1]), dict(v2v_delay=1), dict(packet_loss=0.1),
               dict(topology="two_predecessor")):
        assert paper_random(**kw).imperfect_information
    bad = [
        (dict(sensor_noise=(0.1, 0.1)), "sensor_noise"),
        (dict(sensor_noise=(0.1, -1, 0)), "sensor_noise"),
        (dict(sensor_noise=(0.1, float("nan"), 0)), "sensor_noise"),
        (dict(v2v_delay=1.5), "v2v_delay"),
        (dict(v2v_delay=True), "v2v_delay"),
        (dict(v2v_delay=-1), "v2v_delay"),
        (dict(v2v_delay=101), "v2v_delay"),
        (dict(packet_loss=1.5), "packet_loss"),
        (dict(packet_loss="0.1"), "packet_loss"),
        (dict(topology="leader"), "topology"),
    ]
    for kw, field in bad:
        with pytest.raises(ValueError, match=field):
            paper_random(**kw)
    c = paper_random(sensor_noise=[0.1, 0.2, 0.3], v2v_delay=2, packet_loss=0.25,
                     topology="predecessor_leader")
    assert PlatoonConfig(**c.to_dict()) == c


def test_delay_steps_rounds_to_the_grid() -> None:
    assert delay_steps(0.1, 0.1) == 1 and delay_steps(0.3, 0.1) == 3
    assert delay_steps(0.05, 0.1) == 1 and delay_steps(0.049, 0.1) == 0
    assert delay_steps(0.1, 0.01) == 10 and delay_steps(0.0, 0.01) == 0
    with pytest.raises(ValueError, match="seconds"):
        delay_steps(-0.1, 0.1)


# ------------------------------------------------------------------ bit identity
def test_defaults_take_the_perfect_information_path_and_draw_nothing() -> None:
    """Default options: no information state, no info keys, no random draw after the
    reset (the generator is where the initial state left it)."""
    env = PlatoonParallelEnv(_cfg())
    _, infos = env.reset(seed=SEED)
    assert env.info_state is None
    assert not set(INFO_KEYS) & set(infos["vehicle_1"])
    state = env.np_random.bit_generator.state  # type: ignore[union-attr]
    while env.agents:
        env.step({a: np.zeros(1, np.float32) for a in env.agents})
    assert env.np_random.bit_generator.state == state  # type: ignore[union-attr]


@pytest.mark.parametrize("topology", ["predecessor_leader", "two_predecessor"])
def test_null_effects_reproduce_the_default_env_bit_for_bit(topology: str) -> None:
    """The information path with no noise, delay or loss (a topology switches it on)
    gives the default env's 12 fields, rewards and infos bit for bit, and the same
    observation as the core's perfect-information observe()."""
    ref = _run(_cfg(), SEED)
    got = _run(_cfg(topology=topology), SEED)
    assert len(got["obs"]) == len(ref["obs"])
    for o_ref, o in zip(ref["obs"], got["obs"], strict=True):
        assert o.shape == (4, 16) and o.dtype == np.float32
        assert np.array_equal(o[:, :12], o_ref)
    assert np.array_equal(np.array(got["rew"]), np.array(ref["rew"]))
    for i_ref, i in zip(ref["infos"], got["infos"], strict=True):
        for a in i_ref:
            assert {k: v for k, v in i[a].items() if k not in INFO_KEYS} == i_ref[a]
    # the core function itself: a null information state changes nothing
    model = model_of(_cfg())
    x0 = initial_states.sample_initial_states(model.config, np.random.default_rng(0), 3)
    s = sim.init(model, x0)
    info = init(model, x0, draw(model, np.random.default_rng(0), 3, step=False))
    assert np.array_equal(sim.observe(model, s, info), sim.observe(model, s))


# ------------------------------------------------------------------ delay and loss
@pytest.mark.parametrize("d", [1, 3])
def test_delayed_fields_are_shifted_exactly(d: int) -> None:
    """predecessor_input at step k is u_{i-1}(k-1-d) (0 while k - d < 1); the leader's
    state in the predecessor-leader fields is x_0(k - d) (x_0(0) while k - d < 1)."""
    cfg = _cfg(v2v_delay=d, topology="predecessor_leader")
    rec = _run(cfg, SEED)
    u = np.array(rec["u"])  # (K, N+1): u[k] applied on step k
    x = np.array(rec["x"])  # (K+1, N+1, 3)
    D = np.cumsum(cfg.spacing)
    for k, o in enumerate(rec["obs"]):
        j = k - d
        want_u = u[j - 1, :-1] if j >= 1 else np.zeros(4)
        assert np.array_equal(o[:, 8], want_u.astype(np.float32)), k
        src = x[max(j, 0), 0]
        want = np.stack([src[0] - x[k, 1:, 0] - D, src[1] - x[k, 1:, 1],
                         src[2] - x[k, 1:, 2], (u[j - 1, 0] if j >= 1 else 0.0)
                         * np.ones(4)], axis=1)
        np.testing.assert_allclose(o[:, 12:], want, rtol=1e-6, atol=1e-5)
        age = rec["infos"][k]["vehicle_2"]["v2v_age"]
        assert list(age) == [min(k, d) if j < 1 else d] * 2
    # the true state, rewards and PIs do not depend on the delay
    ref = _run(_cfg(), SEED)
    assert np.array_equal(np.array(rec["x"]), np.array(ref["x"]))
    assert np.array_equal(np.array(rec["rew"]), np.array(ref["rew"]))


def test_two_predecessor_fields() -> None:
    cfg = _cfg(topology="two_predecessor")
    rec = _run(cfg, SEED, steps=5)
    x, u = rec["x"][5], rec["u"][4]
    o = rec["obs"][5]
    d = np.array(cfg.spacing)
    for i in range(1, 5):
        j = max(i - 2, 0)
        assert obs_fields(cfg)[12:] == ("pred2_gap_error", "pred2_rel_velocity",
                                        "pred2_rel_acceleration", "pred2_input")
        np.testing.assert_allclose(o[i - 1, 12], x[j, 0] - x[i, 0] - d[j:i].sum(), atol=1e-5)
        np.testing.assert_allclose(o[i - 1, 13:15], x[j, 1:] - x[i, 1:], atol=1e-5)
        assert o[i - 1, 15] == np.float32(u[j])


def test_packet_loss_holds_the_last_value_and_is_reproducible() -> None:
    p = 0.3
    cfg = _cfg(packet_loss=p, topology="predecessor_leader", horizon=10.0)
    a, b = _run(cfg, SEED), _run(cfg, SEED)
    for oa, ob in zip(a["obs"], b["obs"], strict=True):
        assert np.array_equal(oa, ob)
    c = _run(cfg, SEED + 1)
    assert not all(np.array_equal(x, y) for x, y in zip(a["obs"], c["obs"], strict=True))
    u = np.array(a["u"])
    agents = list(a["infos"][0])
    n_lost = n_due = 0
    for k in range(1, len(a["obs"])):
        for i, ag in enumerate(agents):
            info = a["infos"][k][ag]
            lost = info["v2v_lost"]
            if i == 0:  # vehicle 1: both links are the leader's one reception
                assert lost[0] == lost[1]
            expected = a["obs"][k - 1][i, 8] if lost[0] else np.float32(u[k - 1, i])
            assert a["obs"][k][i, 8] == expected
            prev_age = a["infos"][k - 1][ag]["v2v_age"]
            for li in range(2):  # fresh (d = 0) when received, one step older when lost
                assert info["v2v_age"][li] == (prev_age[li] + 1 if lost[li] else 0)
            n_lost += int(lost[0])
            n_due += 1
        assert list(a["infos"][k]["vehicle_3"]["v2v_lost_total"]) == [
            sum(int(a["infos"][m]["vehicle_3"]["v2v_lost"][li]) for m in range(1, k + 1))
            for li in range(2)]
    # binomial(n_due, p): 4.5 standard deviations
    assert abs(n_lost - p * n_due) < 4.5 * np.sqrt(n_due * p * (1 - p))


def test_total_loss_never_delivers() -> None:
    rec = _run(_cfg(packet_loss=1.0), SEED)
    assert all(np.all(o[:, 8] == 0) for o in rec["obs"])
    assert rec["infos"][-1]["vehicle_2"]["v2v_age"][0] == len(rec["obs"]) - 1


# ------------------------------------------------------------------ noise
def test_sensor_noise_enters_measured_and_derived_fields_only() -> None:
    """obs - (the perfect observation of the same true state) is exactly the noise
    model: n on the measured errors and the safety margin, the free response of the
    measurement on pred_*; reproducible under a seed, with the configured std."""
    cfg = _cfg(sensor_noise=NOISE, horizon=10.0)
    model = model_of(cfg)
    rec = _run(cfg, SEED)
    again = _run(cfg, SEED)
    assert all(np.array_equal(x, y) for x, y in zip(rec["obs"], again["obs"], strict=True))
    agents = list(rec["infos"][0])
    noises = []
    for k, o in enumerate(rec["obs"]):
        x = rec["x"][k][None]
        s = sim.init(model, x)._replace(k=np.array([k]))
        if k:
            s = s._replace(u_prev=rec["u"][k - 1][None])
        perfect = sim.observe(model, s)[0].astype(float)
        n = np.stack([rec["infos"][k][a]["sensor_noise"] for a in agents])  # (N, 3)
        noises.append(n)
        tt = cfg.horizon - cfg.dt * k
        c = model.free_row(k)[:, :-1]  # (3, N): predecessors' e^{sA} entries
        want = perfect.copy()
        want[:, 0] += n[:, 0]
        want[:, 1] += n[:, 1]
        want[:, 2] += n[:, 2]
        want[:, 3] += n[:, 0] + tt * n[:, 1] + c[0] * n[:, 2]
        want[:, 4] += n[:, 1] + c[1] * n[:, 2]
        want[:, 5] += c[2] * n[:, 2]
        want[:, 6] += n[:, 0]
        np.testing.assert_allclose(o, want, rtol=2e-6, atol=2e-5)
        np.testing.assert_array_equal(o[:, 7:], perfect[:, 7:].astype(np.float32))
    z = np.array(noises).reshape(-1, 3) / np.array(NOISE)
    m = z.shape[0]
    assert np.all(np.abs(z.mean(axis=0)) < 4.5 / np.sqrt(m))
    assert np.all(np.abs(z.var(axis=0) - 1) < 4.5 * np.sqrt(2 / m))


def test_seeding_contract_draw_order() -> None:
    """Initial state first, then per step the loss draws, then the noise: an env's
    observation noise at step k is reproducible from a generator seeded alike."""
    cfg = _cfg(sensor_noise=NOISE, packet_loss=0.2)
    env = PlatoonParallelEnv(cfg)
    env.reset(seed=SEED)
    rng = gym.utils.seeding.np_random(SEED)[0]
    initial_states.sample_initial_states(cfg, rng, 1)
    model = model_of(cfg)
    first = draw(model, rng, step=False)
    assert first.loss is None
    np.testing.assert_array_equal(env.info_state.noise[0],  # type: ignore[union-attr]
                                  first.noise[0] * np.array(NOISE))  # type: ignore[index]
    env.step({a: np.zeros(1, np.float32) for a in env.agents})
    nxt = draw(model, rng)
    np.testing.assert_array_equal(env.info_state.noise[0],  # type: ignore[union-attr]
                                  nxt.noise[0] * np.array(NOISE))  # type: ignore[index]


# ------------------------------------------------------------------ spaces
@pytest.mark.parametrize("topology", ["predecessor", "predecessor_leader", "two_predecessor"])
def test_observation_space_follows_the_layout(topology: str) -> None:
    cfg = make_config("leader_braking", topology=topology, v2v_delay=2, packet_loss=0.5,
                      sensor_noise=NOISE)
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=0)
    assert len(obs_fields(cfg)) == (12 if topology == "predecessor" else 16)
    while env.agents:
        for a, o in obs.items():
            assert env.observation_space(a).contains(o), (a, o)
        obs, *_ = env.step({a: np.full(1, 3.0, np.float32) for a in env.agents})
    if topology != "predecessor":
        # the remote input is bounded by the largest input bound of any vehicle, the
        # same for every vehicle (one space for all: parameter sharing)
        lead = float(np.max(np.abs(cfg.leader_accel)))  # type: ignore[arg-type]
        bound = np.float32(max(lead, cfg.u_max))
        assert observation_space(cfg, 1).high[15] == bound
        assert observation_space(cfg, 4).high[15] == bound
        assert observation_space(cfg, 4).low[15] == -bound


# ------------------------------------------------------------------ batched adapters
OPTIONS = dict(sensor_noise=NOISE, v2v_delay=2, packet_loss=0.3)


@pytest.mark.parametrize("topology", ["predecessor", "two_predecessor"])
def test_vector_env_honours_the_options(topology: str) -> None:
    """PlatoonVectorEnv == gym's SyncVectorEnv of CentralizedPlatoonEnvs (each a
    ParallelEnv seeded s + b) step for step over several episodes, noise and losses
    included; its infos carry the information keys."""
    cfg = _cfg(topology=topology, action_scale="normalized", horizon=1.0, **OPTIONS)
    B = 3
    ours = gym.make_vec("platoon_env:Platoon-v0", num_envs=B, config=cfg)
    ref = gym.make_vec("platoon_env:Platoon-v0", num_envs=B, config=cfg,
                       vectorization_mode="sync")
    assert ours.single_observation_space == ref.single_observation_space
    obs, infos = ours.reset(seed=SEED)
    assert data_equivalence(obs, ref.reset(seed=SEED)[0], exact=True)
    assert obs.shape == (B, 4 * len(obs_fields(cfg)))
    assert infos["v2v_age"].shape == (B, 4, 1 if topology == "predecessor" else 2)
    rng = np.random.default_rng(0)
    for _ in range(3 * cfg.n_steps + 2):
        a = rng.uniform(-1, 1, (B, 4)).astype(np.float32)
        o, r, te, tr, inf = ours.step(a)
        o2, r2, te2, tr2, _ = ref.step(a)
        assert data_equivalence((o, r, te, tr), (o2, r2, te2, tr2), exact=True)
        assert inf["sensor_noise"].shape == (B, 4, 3) and inf["_sensor_noise"].all()


def test_vector_env_equals_parallel_envs_with_information_infos() -> None:
    cfg = _cfg(action_scale="normalized", horizon=1.0, **OPTIONS)
    B = 2
    venv = PlatoonVectorEnv(num_envs=B, config=cfg)
    venv.reset(seed=SEED)
    refs, _ = parallel_envs(cfg, B, SEED)
    agents = refs[0].possible_agents
    for _ in range(cfg.n_steps):
        a = np.full((B, 4), 0.1, np.float32)
        _, _, _, _, inf = venv.step(a)
        for b, e in enumerate(refs):
            _, _, _, _, ri = e.step({ag: a[b, i:i + 1] for i, ag in enumerate(agents)})
            for key in INFO_KEYS:
                assert np.array_equal(inf[key][b], np.stack([ri[ag][key] for ag in agents]))


def _info_part(info: dict[str, Any]) -> dict[str, Any]:
    return {k: info[k] for k in INFO_KEYS if k in info}


@pytest.mark.parametrize("topology", ["predecessor", "predecessor_leader", "two_predecessor"])
def test_sb3_vec_env_honours_the_options(topology: str) -> None:
    """Per vehicle: the SB3 VecEnv's observations (same-step autoreset, so several
    episodes; 16 fields under a topology) and its information infos, per step, at each
    episode end (its last step) and in reset_infos (the next episode's start), equal
    those of ParallelEnvs seeded s + b, noise and losses included."""
    pytest.importorskip("stable_baselines3")
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    cfg = _cfg(action_scale="normalized", horizon=1.0, topology=topology, **OPTIONS)
    B, n = 2, 4
    venv = PlatoonSB3VecEnv(num_platoons=B, config=cfg)
    assert venv.observation_space.shape == (len(obs_fields(cfg)),)
    venv.seed(SEED)
    obs = venv.reset()
    refs, resets = parallel_envs(cfg, B, SEED)
    ref_obs = [o for o, _ in resets]
    agents = refs[0].possible_agents

    def same_infos(got: dict[str, Any], ref: dict[str, Any]) -> bool:
        g, r = _info_part(got), _info_part(ref)
        return set(g) == set(INFO_KEYS) and set(g) == set(r) and all(
            np.array_equal(g[k], r[k]) for k in INFO_KEYS)

    assert obs.shape == (B * n, len(obs_fields(cfg)))
    assert np.array_equal(obs, stacked(ref_obs, agents))
    for b, (_, ri) in enumerate(resets):
        assert all(same_infos(venv.reset_infos[b * n + i], ri[ag]) for i, ag in enumerate(agents))
    rng = np.random.default_rng(3)
    ends = 0
    for _ in range(3 * cfg.n_steps):
        a = rng.uniform(-1, 1, (B * n, 1)).astype(np.float32)
        obs, rew, dones, infos = venv.step(a)
        for b, e in enumerate(refs):
            o, r, te, tr, ri = e.step({ag: a[b * n + i] for i, ag in enumerate(agents)})
            assert np.array_equal(rew[b * n:(b + 1) * n], [r[ag] for ag in agents])
            for i, ag in enumerate(agents):
                assert same_infos(infos[b * n + i], ri[ag])
            if te[agents[0]] or tr[agents[0]]:
                ends += 1
                for i, ag in enumerate(agents):
                    assert np.array_equal(infos[b * n + i]["terminal_observation"], o[ag])
                o, ri = e.reset()
                for i, ag in enumerate(agents):
                    assert same_infos(venv.reset_infos[b * n + i], ri[ag])
            ref_obs[b] = o
        assert np.array_equal(obs, stacked(ref_obs, agents))
    assert ends == 3 * B


def test_sb3_vec_env_infos_unchanged_with_perfect_information() -> None:
    """No information key anywhere in the SB3 VecEnv's infos by default: empty per-step
    infos, the PI components at an episode end, three keys in reset_infos."""
    pytest.importorskip("stable_baselines3")
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv

    cfg = _cfg(action_scale="normalized", horizon=0.3)
    venv = PlatoonSB3VecEnv(num_platoons=2, config=cfg)
    venv.reset()
    assert all(set(r) == {"platoon", "vehicle", "shaping_offset"} for r in venv.reset_infos)
    for k in range(cfg.n_steps):
        _, _, dones, infos = venv.step(np.zeros((8, 1), np.float32))
        assert dones.all() == (k == cfg.n_steps - 1)
        if not dones.any():
            assert infos == [{}] * 8
    assert all(not set(INFO_KEYS) & set(i) and "pi" in i for i in infos)


# ------------------------------------------------------- one model, numpy and JAX arrays

INFO_OPTIONS = (
    {},
    {"sensor_noise": (0.2, 0.1, 0.05)},
    {"v2v_delay": 2},
    {"packet_loss": 0.4},
    {"topology": "predecessor_leader", "v2v_delay": 1, "packet_loss": 0.3},
    {"topology": "two_predecessor", "sensor_noise": (0.1, 0.1, 0.1), "packet_loss": 0.5},
    {"topology": "two_predecessor", "v2v_delay": 3, "sensor_noise": (0.1, 0.0, 0.3)},
)


def _option_id(opts: dict[str, Any]) -> str:
    return ",".join(opts) or "perfect"


def _episode(cfg: PlatoonConfig, B: int, seed: int) -> Any:
    """(x, u, k, draws) of the steps of an episode of B platoons under random states and
    inputs, the reset's states and draws first (u, k None)."""
    model = model_of(cfg)
    rng = np.random.default_rng(seed)
    n = cfg.n_followers
    x = np.asarray(cfg.x0) + rng.normal(size=(B, n + 1, 3))
    yield x, None, None, draw(model, rng, B, step=False)
    for t in range(cfg.n_steps + 1):  # one step past K: k is clipped there
        u = np.concatenate([np.zeros((B, 1)), rng.normal(size=(B, n))], axis=1)
        x = x + 0.1 * rng.normal(size=x.shape)
        yield x, u, np.minimum(np.full(B, t + 1), cfg.n_steps), draw(model, rng, B)


@pytest.mark.parametrize("opts", INFO_OPTIONS, ids=_option_id)
def test_observe_into_is_observe_fields_on_the_flat_layout(opts: dict[str, Any]) -> None:
    """observe_into (in place on the sim's flat rows) against observe_fields (new arrays
    on (B, N, 12)), bit for bit, over an episode."""
    cfg = paper_random(horizon=1.2, dt=0.1, tau=(0.5, 0.3, 0.7, 0.5), **opts)
    model = model_of(cfg)
    B, n1 = 4, cfg.n_followers + 1
    steps = _episode(cfg, B, 3)
    x, _, _, d0 = next(steps)
    info = init(model, x, d0)
    state = sim.init(model, x)
    rng = np.random.default_rng(4)
    for x, u, k, d in steps:
        info = information.step(model, info, x, u, k, d)
        state = state._replace(x=x, k=k, u_prev=u)
        _, flat = sim.step_observe(model, state, rng.normal(size=(B, n1 - 1)))
        F = flat.reshape(flat.shape[0], B, n1)[:, :, :-1].transpose(1, 2, 0).copy()
        into = information.observe_into(model, state.x, state.k, info, flat.copy())
        want = into.reshape(into.shape[0], B, n1)[:, :, :-1].transpose(1, 2, 0)
        got = information.observe_fields(model, state.x, state.k, info, F)
        assert got.shape == (B, n1 - 1, information.obs_dim(cfg))
        assert got.tobytes() == np.ascontiguousarray(want).tobytes()


@pytest.mark.parametrize("opts", INFO_OPTIONS, ids=_option_id)
def test_functions_give_numpy_and_jax_the_same_results(opts: dict[str, Any]) -> None:
    """init, step, observe_fields and info_columns on jax.numpy float64 arrays against
    the same calls on numpy arrays, on the same draws, over an episode: on a batch with
    the numpy model, and per platoon, jitted, with the JAX env's traced constants
    (platoon_env.jax.imperfect.info_params). The same values: floats to 1e-14
    relative, counters and flags exactly."""
    jax = pytest.importorskip("jax")
    jnp = jax.numpy
    from platoon_env.jax.imperfect import info_params
    from platoon_env.jax.params import make_params, static_of

    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        cfg = paper_random(horizon=1.2, dt=0.1, tau=(0.5, 0.3, 0.7, 0.5), **opts)
        model = model_of(cfg)
        jmodel = info_params(static_of(cfg), make_params(cfg))
        B, n = 3, cfg.n_followers
        L = 1 if cfg.topology == "predecessor" else 2

        def on_jax(d: information.Draws, b: Any = slice(None)) -> information.Draws:
            """The draws as JAX arrays (zeros where numpy draws nothing: the JAX env's
            draws always exist), of platoon b or all."""
            loss = np.zeros((B, n, L)) if d.loss is None else d.loss
            noise = np.zeros((B, n, 3)) if d.noise is None else d.noise
            return information.Draws(jnp.asarray(loss[b]), jnp.asarray(noise[b]))

        def same(got: Any, want: Any) -> None:
            got, want = np.asarray(got), np.asarray(want)
            assert got.shape == want.shape
            if want.dtype.kind == "f":
                np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)
            else:
                np.testing.assert_array_equal(got, want)

        jstep = jax.jit(lambda i, x, u, k, d: information.step(jmodel, i, x, u, k, d))
        jobserve = jax.jit(lambda x, k, i, F: information.observe_fields(jmodel, x, k, i, F))
        rng = np.random.default_rng(6)
        steps = _episode(cfg, B, 5)
        x, _, _, d0 = next(steps)
        info = init(model, x, d0)
        batch = init(model, jnp.asarray(x), on_jax(d0))
        one = [init(jmodel, jnp.asarray(x[b]), on_jax(d0, b)) for b in range(B)]
        for x, u, k, d in steps:
            info = information.step(model, info, x, u, k, d)
            batch = information.step(model, batch, jnp.asarray(x), jnp.asarray(u),
                                     jnp.asarray(k), on_jax(d))
            F = rng.normal(size=(B, n, 12))
            fields = information.observe_fields(model, x, k, info, F)
            cols = information.info_columns(model, info, k)
            for got, want in zip(batch, info, strict=True):
                same(got, want)
            same(information.observe_fields(model, jnp.asarray(x), jnp.asarray(k), batch,
                                            jnp.asarray(F)), fields)
            for b in range(B):
                kb = jnp.asarray(k[b], jnp.int32)
                one[b] = jstep(one[b], jnp.asarray(x[b]), jnp.asarray(u[b]), kb, on_jax(d, b))
                for got, want in zip(one[b], info, strict=True):
                    same(got, want[b])
                same(jobserve(jnp.asarray(x[b]), kb, one[b], jnp.asarray(F[b])), fields[b])
                jcols = information.info_columns(jmodel, one[b], kb)
                assert list(jcols) == list(cols) == list(INFO_KEYS)
                for key in cols:
                    same(jcols[key], cols[key][b])
    finally:
        jax.config.update("jax_enable_x64", old)
