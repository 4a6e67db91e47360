"""The RL agent's observation and action convention (platoon_env.rl.agent_spec) and its
training wrapper (platoon_env.rl.vec_env.VecAgent) under information topologies:
widths, the positions of the topology's fields (information.obs_fields) against the
true state, and the base fields against the default env of the same seed (with no
noise, delay or loss a topology changes only what is appended)."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import PlatoonParallelEnv, make_config
from platoon_env.core.config import PlatoonConfig
from platoon_env.core.information import EXTRA_FIELDS, obs_fields
from platoon_env.rl.agent_spec import AgentIO, AgentSpec, feature_space

TOPOLOGIES = ["predecessor_leader", "two_predecessor"]
SEED = 4


def _obs(cfg: PlatoonConfig, seed: int = SEED, steps: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(1, N, D) observations after ``steps`` steps of constant inputs, and the true
    state (N+1, 3) and last inputs (N+1,) they were observed in."""
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        obs, *_ = env.step({a: np.array([0.2], np.float32) for a in env.possible_agents})
    s = env.sim_state
    return np.stack([obs[a] for a in env.possible_agents])[None], (s.x[0], s.u_prev[0])


def _remote_reference(cfg: PlatoonConfig, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(N, 4) the topology's fields from the true state (no delay, loss or noise):
    p_j - p_i - (d_{j+1} + ... + d_i), v_j - v_i, a_j - a_i, u_j."""
    d = np.asarray(cfg.spacing)
    out = np.empty((cfg.n_followers, 4))
    for i in range(1, cfg.n_followers + 1):
        j = 0 if cfg.topology == "predecessor_leader" else max(i - 2, 0)
        out[i - 1] = [x[j, 0] - x[i, 0] - d[j:i].sum(), x[j, 1] - x[i, 1],
                      x[j, 2] - x[i, 2], u[j]]
    return out


def test_spec_widths_and_json() -> None:
    dims = {(obs, topo): AgentSpec(3.0, obs, topology=topo).obs_dim
            for obs in ("plain", "v2v") for topo in EXTRA_FIELDS}
    assert dims == {("plain", "predecessor"): 12, ("v2v", "predecessor"): 15,
                    ("plain", "predecessor_leader"): 16, ("v2v", "predecessor_leader"): 19,
                    ("plain", "two_predecessor"): 16, ("v2v", "two_predecessor"): 19}
    # the default agent's JSON is what it was before topologies
    assert "topology" not in AgentSpec(3.0, residual="lq_hold").to_dict()
    spec = AgentSpec(3.0, "v2v", "lq_hold", topology="two_predecessor")
    assert spec.to_dict()["topology"] == "two_predecessor"
    assert AgentSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match="topology"):
        AgentSpec(3.0, topology="ring")


@pytest.mark.parametrize("topology", TOPOLOGIES)
@pytest.mark.parametrize("observation", ["plain", "v2v"])
def test_features_under_a_topology(topology: str, observation: str) -> None:
    base = make_config("paper_random")
    cfg = base.replace(topology=topology)
    o, (x, u) = _obs(cfg)
    o_ref, _ = _obs(base)
    spec = AgentSpec(3.0, observation, "lq_hold", topology=topology)
    io, io_ref = AgentIO(spec, cfg), AgentIO(AgentSpec(3.0, observation, "lq_hold"), base)
    f, f_ref = io.features(o), io_ref.features(o_ref)
    assert f.shape == (1, 4, spec.obs_dim) and f.dtype == np.float32
    assert feature_space(cfg, spec).shape == (spec.obs_dim,)
    # the env's observation as it is, the topology's fields at their documented places
    names = obs_fields(cfg)
    assert names[12:] == EXTRA_FIELDS[topology]
    np.testing.assert_array_equal(f[..., :16], o)
    np.testing.assert_allclose(f[0, :, [names.index(n) for n in EXTRA_FIELDS[topology]]].T,
                               _remote_reference(cfg, x, u), atol=2e-5)
    # the base fields, the V2V plan and the law are those of the default env
    np.testing.assert_array_equal(f[..., :12], f_ref[..., :12])
    np.testing.assert_array_equal(f[..., 16:], f_ref[..., 12:])
    a = np.linspace(-1, 1, 4)[None]
    np.testing.assert_array_equal(io.inputs(o, a), io_ref.inputs(o_ref, a))


def test_agents_and_configs_of_other_topologies() -> None:
    base = make_config("paper_random")
    leader = base.replace(topology="predecessor_leader")
    # a predecessor-topology agent reads the 12 base fields of a topology's observation
    o, _ = _obs(leader)
    o_ref, _ = _obs(base)
    old = AgentIO(AgentSpec(3.0, "v2v", "lq_hold"), leader)
    np.testing.assert_array_equal(
        old.features(o), AgentIO(AgentSpec(3.0, "v2v", "lq_hold"), base).features(o_ref))
    assert feature_space(leader, old.spec).shape == (15,)
    assert AgentSpec(3.0).read(o[0]).shape == (4, 12)
    # an agent of a topology needs that topology's fields
    spec = AgentSpec(3.0, topology="two_predecessor")
    for cfg in (base, leader):
        with pytest.raises(ValueError, match="two_predecessor"):
            AgentIO(spec, cfg)
        with pytest.raises(ValueError, match="two_predecessor"):
            feature_space(cfg, spec)
    with pytest.raises(ValueError, match="16 fields"):
        spec.read(o_ref)
    with pytest.raises(ValueError, match=r"\(B, 4, 16\)"):
        AgentIO(AgentSpec(3.0, topology="predecessor_leader"), leader).features(o_ref)


@pytest.mark.parametrize("topology", TOPOLOGIES)
def test_vec_agent_under_a_topology(topology: str) -> None:
    """The training stack's observations: the agent's features of the ParallelEnvs seeded
    s + b, D = 16 raw fields kept for the shaping, terminal observations as features."""
    pytest.importorskip("stable_baselines3")
    from platoon_env.rl.vec_env import PlatoonSB3VecEnv, VecAgent

    cfg = make_config("paper_random", topology=topology, action_scale="normalized",
                      u_max=3.0, horizon=0.5)
    n = cfg.n_followers
    for spec in (AgentSpec(3.0, "v2v", "lq_hold", topology=topology),
                 AgentSpec(3.0, "plain", None)):
        venv = VecAgent(PlatoonSB3VecEnv(num_platoons=2, config=cfg), cfg, spec)
        assert venv.observation_space.shape == (spec.obs_dim,)
        venv.seed(SEED)
        feats = venv.reset()
        assert feats.shape == (2 * n, spec.obs_dim) and venv.raw_obs.shape == (2 * n, 16)
        io = AgentIO(spec, cfg)
        refs = [PlatoonParallelEnv(cfg) for _ in range(2)]
        ref = np.stack([np.stack(list(e.reset(seed=SEED + b)[0].values()))
                        for b, e in enumerate(refs)])
        np.testing.assert_array_equal(feats, io.features(ref).reshape(2 * n, -1))
        for _ in range(cfg.n_steps):
            a = np.full((2 * n, 1), 0.1, np.float32)
            feats, _, dones, infos = venv.step(a)
            u = io.inputs(ref, a.reshape(2, n))
            steps = [e.step({ag: np.array([u[b, i] / 3.0], np.float32)
                             for i, ag in enumerate(e.possible_agents)})
                     for b, e in enumerate(refs)]
            ref = np.stack([np.stack(list(s[0].values())) for s in steps])
        assert dones.all()
        term = np.stack([infos[j]["terminal_observation"] for j in range(2 * n)])
        np.testing.assert_allclose(term, io.features(ref).reshape(2 * n, -1),
                                   rtol=1e-5, atol=1e-6)


def test_prediction_space_spec() -> None:
    spec = AgentSpec(8.0, "v2v", "lq_hold", residual_space="prediction",
                     prediction_scale=(50, 5, 0.5))
    assert (spec.obs_dim, spec.action_dim) == (18, 3)
    assert AgentSpec(8.0, "plain", "lq_hold", residual_space="prediction").obs_dim == 15
    d = spec.to_dict()
    assert d["residual_space"] == "prediction" and d["prediction_scale"] == [50.0, 5.0, 0.5]
    assert AgentSpec.from_dict(d) == spec
    # an input-space agent's JSON is what it was before prediction-space agents
    assert set(AgentSpec(3.0, "v2v", "lq_hold").to_dict()) == {
        "action_bound", "observation", "residual", "residual_scale"}
    for kw, field in [({"residual_space": "outcome"}, "residual_space"),
                      ({"residual_space": "prediction", "residual": "lq_v2v"}, "lq_hold"),
                      ({"residual_space": "prediction", "residual": "lq_hold",
                        "prediction_scale": (1.0, 0.0, 1.0)}, "prediction_scale")]:
        with pytest.raises(ValueError, match=field):
            AgentSpec(3.0, **kw)
