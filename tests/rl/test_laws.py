"""The fixed LQ laws of platoon_env.rl.laws, the batched rollout they run in, and the LQ
shaping potential: references are the exact discrete Nash equilibrium (baselines) and
the ParallelEnv rollout."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("baselines")

from platoon_env import make_config  # noqa: E402
from platoon_env.analysis.rollout import rollout, rollout_batch  # noqa: E402
from platoon_env.baselines import make_baseline  # noqa: E402
from platoon_env.envs.parallel import PlatoonParallelEnv  # noqa: E402
from platoon_env.rl import LQLawPolicy, LQPotential, TrainConfig, make_training_env  # noqa: E402
from platoon_env.rl.agent_spec import AgentIO, AgentSpec  # noqa: E402
from platoon_env.rl.laws import LQTables, lq_hold_inputs, lq_v2v_plan  # noqa: E402

SEEDS = [3, 4, 5]


@pytest.mark.parametrize("scenario", ["paper_random", "heterogeneous_lags", "leader_braking"])
def test_the_v2v_law_is_the_exact_discrete_nash(scenario: str) -> None:
    # each vehicle plans its LQ best response to its predecessor's broadcast plan: the
    # recursion of the open-loop equilibrium, so the PIs and inputs are nash_discrete's
    cfg = make_config(scenario)
    law = LQLawPolicy(cfg, "lq_v2v")
    seeds = SEEDS if scenario == "paper_random" else [0]
    batch = rollout_batch(cfg, law.inputs_batch, seeds)
    for b, s in enumerate(seeds):
        ref = rollout(cfg, make_baseline("nash_discrete", cfg), seed=s)
        np.testing.assert_allclose(batch.pi[b], ref.pi, rtol=1e-6)
        np.testing.assert_allclose(batch.u[b], ref.u, atol=1e-5)


def test_the_hold_law_is_exact_for_vehicle_1_and_worse_behind() -> None:
    # the leader never accelerates on paper_random, so holding its (zero) input is its
    # plan: vehicle 1 plays its equilibrium input; the others do not know their
    # predecessor's plan and pay more
    cfg = make_config("paper_random")
    hold = rollout_batch(cfg, LQLawPolicy(cfg, "lq_hold").inputs_batch, SEEDS)
    nash = np.array([rollout(cfg, make_baseline("nash_discrete", cfg), seed=s).pi
                     for s in SEEDS])
    np.testing.assert_allclose(hold.pi[:, 0], nash[:, 0], rtol=1e-6)
    assert hold.pi[:, 1:].sum() > nash[:, 1:].sum()


def test_rollout_batch_is_the_parallel_env_rollout() -> None:
    cfg = make_config("paper_random")
    law = LQLawPolicy(cfg, "lq_hold")
    batch = rollout_batch(cfg, law.inputs_batch, SEEDS)
    for b, s in enumerate(SEEDS):
        r = rollout(cfg, law, seed=s)  # the dict path: actions rounded to float32
        np.testing.assert_array_equal(batch.x[b, 0], r.x[0])
        np.testing.assert_allclose(batch.pi[b], r.pi, rtol=1e-5)
        np.testing.assert_allclose(batch.u[b], r.u, atol=1e-5)
        for key, val in r.components.items():
            np.testing.assert_allclose(batch.components[key][b], val, rtol=1e-4, atol=1e-9)
    assert batch.steps.tolist() == [cfg.n_steps] * len(SEEDS)


def test_rollout_batch_stops_episodes_that_end_on_a_collision() -> None:
    cfg = make_config("paper_random", terminate_on_collision=True)
    zero = rollout_batch(cfg, lambda o: np.zeros(o.shape[:2]), [0, 1])
    for b, s in enumerate([0, 1]):
        r = rollout(cfg, make_baseline("zero", cfg), seed=s)
        assert zero.steps[b] == r.u.shape[0] < cfg.n_steps
        np.testing.assert_allclose(zero.pi[b], r.pi, rtol=1e-9)


def test_the_v2v_features_are_the_predecessor_plan_effect() -> None:
    cfg = make_config("paper_random")
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=2)
    o = np.stack([obs[a] for a in env.possible_agents])[None]
    io = AgentIO(AgentSpec(3.0, "v2v", "lq_hold"), cfg)
    feats = io.features(o)
    assert feats.shape == (1, 4, 15)
    np.testing.assert_array_equal(feats[..., :12], o)
    t = LQTables(cfg)
    u, e, P = lq_v2v_plan(t, o)
    np.testing.assert_allclose(feats[0, :, 12:], P[0], rtol=1e-6)
    assert np.all(P[0, 0] == 0)  # the leader's input is 0: nothing to add for vehicle 1
    # vehicle 2 adds what vehicle 1's plan moves it by: (omega_1/dt) W_1(0) e_1
    np.testing.assert_allclose(P[0, 1], cfg.omega[0] / cfg.dt * t.W_pred[1, 0] @ e[0, 0])
    # a residual agent with a zero correction sends the law's inputs
    np.testing.assert_allclose(io.inputs(o, np.zeros((1, 4))),
                               np.clip(lq_hold_inputs(t, o), -3, 3))


def test_lq_potential_is_the_exact_cost_to_go_of_vehicle_1() -> None:
    # the leader never accelerates, so vehicle 1's potential is its exact LQ cost-to-go:
    # in the discrete Nash equilibrium J_1 = -Phi_1(0), and along it Phi_1(k) equals the
    # remaining cost at every step
    cfg = make_config("paper_random")
    pot = LQPotential(cfg)
    env = PlatoonParallelEnv(cfg)
    obs, infos = env.reset(seed=1)
    nash = make_baseline("nash_discrete", cfg, precise=True)
    nash.reset(env)
    phis, spent = [], []
    while env.agents:
        phis.append(pot(obs["vehicle_1"][None], np.array([0]))[0])
        spent.append(infos["vehicle_1"]["pi"])
        obs, _, _, _, infos = env.step(nash.act(obs))
    J1 = infos["vehicle_1"]["pi"]
    np.testing.assert_allclose(-np.array(phis), J1 - np.array(spent), rtol=1e-5)
    assert pot(obs["vehicle_1"][None], np.array([0]))[0] == 0.0


def test_lq_shaped_return_telescopes() -> None:
    tc = TrainConfig(n_platoons=2, normalize_reward=False, normalize_obs=False,
                     residual=None, eval_seeds=[0])
    venv = make_training_env(tc)
    shaped = venv.venv  # VecLQShaping
    obs = venv.reset()
    phi0 = shaped.potential(np.asarray(obs), shaped.vehicle)
    rng = np.random.default_rng(1)
    total = np.zeros(venv.num_envs)
    for _ in range(tc.training_config().n_steps):
        obs, rew, dones, infos = venv.step(rng.uniform(-0.2, 0.2, (venv.num_envs, 1)))
        total += rew
    assert dones.all()
    J = np.array([info["pi"] for info in infos])
    np.testing.assert_allclose(total, -J - phi0, rtol=1e-4, atol=1e-4)


def test_the_laws_take_any_leading_axes() -> None:
    # the per-step formulas broadcast over leading axes: one platoon (N, D), as the JAX
    # trainer calls them under vmap, or a grid (A, B, N, D) give the batch's rows
    from platoon_env.rl.laws import lq_potential

    cfg = make_config("heterogeneous_lags")
    env = PlatoonParallelEnv(cfg)
    rows = []
    for s in range(6):
        obs, _ = env.reset(seed=s)
        for _ in range(7 * s):
            obs, *_ = env.step({a: np.array([0.3], np.float32) for a in env.agents})
        rows.append(np.stack([obs[a] for a in env.possible_agents]))
    o = np.stack(rows)  # (6, N, D), steps 0, 7, ..., 35
    t = LQTables(cfg)
    n = cfg.n_followers
    u = lq_hold_inputs(t, o)
    assert u.shape == (6, n)
    np.testing.assert_array_equal(lq_hold_inputs(t, o.reshape(2, 3, n, -1)), u.reshape(2, 3, n))
    np.testing.assert_array_equal(lq_hold_inputs(t, o[4]), u[4])
    for grid, flat in zip(lq_v2v_plan(t, o.reshape(3, 2, n, -1)), lq_v2v_plan(t, o),
                          strict=True):
        np.testing.assert_array_equal(grid, flat.reshape(3, 2, *flat.shape[1:]))
    phi = LQPotential(cfg)(o.reshape(-1, o.shape[-1]), np.tile(np.arange(n), 6))
    np.testing.assert_array_equal(lq_potential(t, o, np.arange(n)), phi.reshape(6, n))
    assert np.all(phi < 0)


@pytest.mark.parametrize("scenario", ["paper_random", "leader_braking", "heterogeneous_lags"])
def test_the_corrected_plan_spans_the_hold_and_the_v2v_laws(scenario: str) -> None:
    """lq_corrected_inputs with no correction is lq_hold; corrected by the V2V message's
    P_i - H u_{i-1} it is lq_v2v; a prediction-space agent's zero action is lq_hold."""
    from platoon_env.rl.laws import hold_effect, lq_corrected_inputs

    cfg = make_config(scenario)
    t = LQTables(cfg)
    env = PlatoonParallelEnv(cfg)
    obs, _ = env.reset(seed=1)
    law = LQLawPolicy(cfg, "lq_v2v")
    rows = []
    for _ in range(30):  # observations along the equilibrium path
        rows.append(np.stack([obs[a] for a in env.possible_agents]))
        obs, *_ = env.step(law.act(obs))
    o = np.stack(rows).astype(np.float64)
    np.testing.assert_array_equal(lq_corrected_inputs(t, o, np.zeros((*o.shape[:2], 3))),
                                  lq_hold_inputs(t, o))
    H = hold_effect(t, o)
    k = t.step_index(o)
    np.testing.assert_allclose(H, o[..., 8, None] * t.H[np.arange(4), k], rtol=0)
    u_v2v, _, P = lq_v2v_plan(t, o)
    np.testing.assert_allclose(lq_corrected_inputs(t, o, P - H), u_v2v, rtol=1e-12, atol=1e-12)
    io = AgentIO(AgentSpec(8.0, "v2v", "lq_hold", residual_space="prediction"), cfg)
    f = io.features(o.astype(np.float32))
    assert f.shape == (30, 4, 18)
    np.testing.assert_allclose(f[..., 15:], H, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(io.inputs(o, np.zeros((30, 4, 3))),
                               np.clip(lq_hold_inputs(t, o), -8, 8))
    c = np.clip((P - H) / np.asarray(io.spec.prediction_scale), -1, 1)
    if np.all(np.abs((P - H) / np.asarray(io.spec.prediction_scale)) <= 1):
        np.testing.assert_allclose(io.inputs(o, c), np.clip(u_v2v, -8, 8), atol=1e-10)
