"""platoon_env.rl.br_training and br_vec: the best-response env (Gymnasium checker,
a zero deviation reproduces the baseline), the batched VecEnv against it, the
evaluation against the exact best response of platoon_env.analysis.nashconv."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("baselines")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from platoon_env import PlatoonParallelEnv, make_config  # noqa: E402
from platoon_env.analysis.rollout import rollout  # noqa: E402
from platoon_env.baselines import make_baseline  # noqa: E402
from platoon_env.core.information import obs_fields  # noqa: E402
from platoon_env.rl import BestResponseEnv, BRSpec  # noqa: E402
from platoon_env.rl.br_training import BRJointPolicy, evaluate_best_response  # noqa: E402
from platoon_env.rl.br_vec_env import (  # noqa: E402
    BestResponseVecEnv,
    baseline_pool,
    predecessor_effect,
)
from platoon_env.zoo import as_factory  # noqa: E402


@pytest.mark.parametrize("observation", ["plain", "strategy"])
def test_best_response_env(observation: str) -> None:
    cfg = make_config("paper_random")
    spec = BRSpec(3.0, observation, 0.5)
    env = BestResponseEnv(cfg, vehicle=2, baseline=as_factory("nash_discrete"), spec=spec)
    check_env(env, skip_render_check=True)
    # a residual learner with a zero deviation plays the baseline's own action
    obs, info = env.reset(seed=9)
    assert obs.shape == (spec.obs_dim,)
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(np.zeros(1))
        done = term or trunc
    assert term and not trunc
    ref = rollout(cfg, make_baseline("nash_discrete", cfg), seed=9)
    assert info["pi"] == pytest.approx(ref.pi[1], rel=1e-5)


class _ZeroLearner:
    """u_i = 0 (any deviation is at most as good as the exact BR)."""

    def inputs(self, features, u_base):  # type: ignore[no-untyped-def]
        return np.zeros(len(np.atleast_2d(features)))


@pytest.mark.parametrize("baseline", ["nash_discrete", "paper_nash"])
def test_best_response_evaluation(baseline: str) -> None:
    cfg = make_config("paper_random")
    res = evaluate_best_response(cfg, as_factory(baseline), _ZeroLearner(), 4, seeds=[0, 1, 2])
    if baseline == "nash_discrete":
        assert abs(res["exact_gain"]) < 1e-9
    else:
        assert res["exact_gain"] > 1e-6
    assert res["J_exact_best_response"] <= res["J_rl"]
    assert res["rl_gain"] <= res["exact_gain"] + 1e-9
    assert res["rl_gain_noise"] > 0
    joint = BRJointPolicy(make_baseline(baseline, cfg), _ZeroLearner(), 4)
    r = rollout(cfg, joint, seed=0)
    assert np.all(r.u[:, 4] == 0)
    ref = rollout(cfg, make_baseline(baseline, cfg), seed=0)
    np.testing.assert_array_equal(r.u[:, :4], ref.u[:, :4])


def test_predecessor_effect_is_the_plan_effect_on_the_terminal_state() -> None:
    # vehicle 3's effect P_3(0) = x_2(T) - (x_2's free response to T), the predecessor's
    # whole input sequence moved through its own ZOH dynamics
    cfg = make_config("paper_random")
    r = rollout(cfg, make_baseline("paper_nash", cfg), seed=5)
    P = predecessor_effect(cfg, 3, r.u[None])[0]
    from platoon_env.core.dynamics import expA

    free = expA(cfg.tau[1], cfg.horizon) @ r.x[0, 2]
    np.testing.assert_allclose(P[0], r.x[-1, 2] - free, atol=1e-9)
    assert np.all(P[-1] == 0)


@pytest.mark.parametrize(("baseline", "spec", "topology"), [
    ("paper_nash", BRSpec(3.0, "strategy", 0.5), "predecessor"),
    # a closed-loop baseline's own action reacts to the deviation in the Gymnasium env
    # but replays its path in the batched one: compare a plain learner there
    ("linear", BRSpec(3.0, "plain", None), "predecessor"),
    # under a topology the learner sees the env's 16 fields, then u_base and P_i
    ("paper_nash", BRSpec(3.0, "strategy", 0.5), "two_predecessor"),
])
def test_batched_best_response_env_matches_the_gymnasium_one(baseline: str, spec: BRSpec,
                                                             topology: str) -> None:
    cfg = make_config("paper_random", topology=topology)
    seeds = [41, 42, 43]
    # the pool: an open-loop plan's input table (paper_nash) or a rollout (linear)
    x0, u = baseline_pool(cfg, as_factory(baseline), seeds)
    for j, s in enumerate(seeds):
        r = rollout(cfg, make_baseline(baseline, cfg), seed=s)
        np.testing.assert_array_equal(r.x[0], x0[j])
        np.testing.assert_allclose(r.u, u[j], atol=1e-6)  # float32 action dicts
    vec = BestResponseVecEnv(cfg, 3, as_factory(baseline), num_envs=3, pool_seeds=seeds, spec=spec)
    vec.seed(0)
    obs = vec.reset()
    gym_env = BestResponseEnv(cfg, vehicle=3, baseline=as_factory(baseline), spec=spec)
    gym_obs = gym_env.reset(seed=seeds[vec.entries[0]])[0]
    np.testing.assert_allclose(obs[0], gym_obs, rtol=1e-5, atol=1e-6)
    D = len(obs_fields(cfg))
    assert obs.shape == (3, vec.learner_spec.obs_dim) == (3, D + spec.obs_dim - 12)
    assert gym_env.observation_space.shape == vec.observation_space.shape == (obs.shape[1],)
    par = PlatoonParallelEnv(cfg.replace(reward_mode="terminal", action_scale="absolute"))
    np.testing.assert_array_equal(gym_obs[:D], par.reset(seed=seeds[vec.entries[0]])[0][
        "vehicle_3"])
    rng = np.random.default_rng(3)
    acts = rng.uniform(-1, 1, (cfg.n_steps, 3, 1))
    ret_vec = np.zeros(3)
    ret_gym = 0.0
    for k in range(cfg.n_steps):
        obs, rew, dones, infos = vec.step(acts[k])
        ret_vec += rew
        g_obs, r_gym, term, trunc, info = gym_env.step(acts[k, 0])
        ret_gym += r_gym
        if k < cfg.n_steps - 1:
            np.testing.assert_allclose(obs[0], g_obs, rtol=1e-4, atol=1e-5)
    assert dones.all() and term
    assert infos[0]["pi"] == pytest.approx(info["pi"], rel=1e-5)
    assert ret_vec[0] == pytest.approx(ret_gym, rel=1e-5, abs=1e-6)
