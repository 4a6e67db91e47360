"""Gymnasium views: registration without a prior import, check_env, semantics."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import platoon_env  # noqa: F401  (registers the ids)
from platoon_env.core.config import RL_U_MAX
from platoon_env.envs.centralized import CentralizedPlatoonEnv


def test_gym_make_without_prior_import() -> None:
    code = (
        "import gymnasium as gym\n"
        "e = gym.make('platoon_env:Platoon-v0')\n"
        "o, _ = e.reset(seed=0)\n"
        "print(o.shape, e.action_space)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert "(48,)" in out.stdout


@pytest.mark.parametrize("gid", ["platoon_env:Platoon-v0", "platoon_env:PlatoonPaper-v0"])
def test_check_env_passes(gid: str) -> None:
    env = gym.make(gid, horizon=2.0) if gid.endswith("Platoon-v0") else gym.make(gid)
    check_env(env.unwrapped, skip_render_check=True)
    if importlib.util.find_spec("matplotlib") is not None:  # the plot extra renders
        check_env(gym.make(gid, render_mode="rgb_array", dt=0.5), skip_render_check=False)


def test_centralized_reward_is_sum_and_info_arrays() -> None:
    env = CentralizedPlatoonEnv(scenario="paper_example", dt=0.1)
    obs, info = env.reset(seed=0)
    assert obs.shape == (48,) and obs.dtype == np.float32
    total = 0.0
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(np.full(4, 0.1, np.float32))
        total += r
        done = term or trunc
    assert term and not trunc  # T is part of the game
    np.testing.assert_allclose(total, -info["pi"].sum(), rtol=1e-10)
    assert info["pi"].shape == (4,)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.reset()
        env.step(np.zeros(3, np.float32))


def test_gym_reset_seeding_reproducible() -> None:
    a = gym.make("platoon_env:Platoon-v0")
    b = gym.make("platoon_env:Platoon-v0")
    np.testing.assert_array_equal(a.reset(seed=5)[0], b.reset(seed=5)[0])
    assert not np.array_equal(a.reset(seed=5)[0], a.reset(seed=6)[0])


GYM_IDS = ["platoon_env:Platoon-v0", "platoon_env:PlatoonPaper-v0"]


@pytest.mark.parametrize("gid", GYM_IDS)
def test_registered_ids_terminate_at_the_horizon(gid: str) -> None:
    """T is part of the game: terminated=True, truncated=False at step K, not before;
    actions in [-1, 1] mapped to u = RL_U_MAX * a."""
    env = gym.make(gid, dt=0.5)  # K = 20 steps
    assert env.unwrapped.config.u_max == RL_U_MAX
    assert env.unwrapped.config.action_scale == "normalized"
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    env.reset(seed=0)
    K = env.unwrapped.config.n_steps
    for k in range(1, K + 1):
        obs, _, term, trunc, info = env.step(np.zeros(4, np.float32))
        assert not trunc
        assert term == (k == K)
    assert np.all(obs[7::12] == 0.0) and np.all(info["terminal"] > 0)


@pytest.mark.parametrize("gid", GYM_IDS)
def test_time_limit_shorter_than_horizon_truncates(gid: str) -> None:
    """A limit outside the game still truncates: Gymnasium's TimeLimit via
    max_episode_steps < K gives truncated=True, terminated=False."""
    env = gym.make(gid, dt=0.5, max_episode_steps=5)
    env.reset(seed=0)
    for k in range(1, 6):
        _, _, term, trunc, _ = env.step(np.zeros(4, np.float32))
        assert not term and trunc == (k == 5)
    # a limit beyond the horizon never fires: the game terminates at K
    env = gym.make(gid, dt=0.5, max_episode_steps=50)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.zeros(4, np.float32))
        done = term or trunc
    assert term and not trunc


def test_joint_observation_bounds_are_per_vehicle() -> None:
    env = CentralizedPlatoonEnv(scenario="paper_example", dt=0.1)
    par = env.par
    for i, a in enumerate(par.possible_agents):
        box = par.observation_space(a)
        np.testing.assert_array_equal(env.observation_space.low[12 * i:12 * (i + 1)], box.low)
        np.testing.assert_array_equal(env.observation_space.high[12 * i:12 * (i + 1)], box.high)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        assert env.observation_space.contains(obs)
        obs, *_ = env.step(np.full(4, 1.5, np.float32))  # clipped


def test_centralized_refuses_misshapen_and_non_real_actions() -> None:
    """(1, N) and (N, 1) actions were flattened, complex ones lost their imaginary part,
    bools became 0/1 and None was reported as nan (issue 13, item 8)."""
    env = CentralizedPlatoonEnv()
    env.reset(seed=0)
    snap = [np.array(f, copy=True) for f in env.par.sim_state]
    with_none = np.zeros(4, dtype=object)
    with_none[2] = None
    cases = [
        (np.zeros((1, 4)), r"actions must have shape \(4,\), got \(1, 4\)"),
        (np.zeros((4, 1)), r"actions must have shape \(4,\), got \(4, 1\)"),
        (np.array([0.5 + 1j, 0, 0, 0]), "action of vehicle_1 is not numeric.*complex"),
        (np.array([True, False, False, False]), r"vehicle_1 is not numeric.*\(bool_?\)"),
        (with_none, "action of vehicle_3 is not numeric: got None"),
        ([0.0, 0.0, 0.0, True], "action of vehicle_4 is not numeric: got True"),
        (np.array([0.0, np.nan, 0.0, 0.0]), "action of vehicle_2 must be finite"),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            env.step(bad)
    for a, b in zip(env.par.sim_state, snap, strict=True):
        np.testing.assert_array_equal(a, b)
    env.step(np.zeros(4, np.float32))
    wrapped = gym.make("platoon_env:Platoon-v0")  # through gymnasium's checker wrappers
    wrapped.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        wrapped.step(np.zeros((1, 4), np.float32))


@pytest.mark.parametrize("topology", ["predecessor", "predecessor_leader"])
def test_centralized_infos_carry_the_information_keys(topology: str) -> None:
    """Under imperfect information the info also holds the ParallelEnv's information
    keys, stacked over the vehicles, equal to a ParallelEnv's of the same seed at the
    reset and every step; the observation is the N observations of D fields each."""
    from platoon_env import PlatoonParallelEnv, make_config
    from platoon_env.core.information import INFO_KEYS as INFORMATION_KEYS
    from platoon_env.core.information import obs_fields
    from platoon_env.envs.centralized import INFO_KEYS

    cfg = make_config("paper_random", horizon=1.0, action_scale="normalized", v2v_delay=1,
                      packet_loss=0.3, sensor_noise=(0.1, 0.1, 0.2), topology=topology)
    env = CentralizedPlatoonEnv(cfg)
    ref = PlatoonParallelEnv(cfg)
    agents = ref.possible_agents
    obs, info = env.reset(seed=5)
    ref_obs, ref_info = ref.reset(seed=5)
    assert obs.shape == env.observation_space.shape == (4 * len(obs_fields(cfg)),)
    rng = np.random.default_rng(1)
    for k in range(cfg.n_steps + 1):
        assert set(info) == {*INFO_KEYS, *INFORMATION_KEYS}
        assert np.array_equal(obs, np.concatenate([ref_obs[a] for a in agents]))
        for key in (*INFO_KEYS, *INFORMATION_KEYS):
            assert np.array_equal(info[key], np.array([ref_info[a][key] for a in agents]))
        if k == cfg.n_steps:
            break
        a = rng.uniform(-1, 1, 4).astype(np.float32)
        obs, _, _, _, info = env.step(a)
        ref_obs, _, _, _, ref_info = ref.step({ag: a[i:i + 1] for i, ag in enumerate(agents)})
    assert info["v2v_lost_total"].sum() > 0 and info["sensor_noise"].std() > 0


def test_centralized_infos_have_no_information_keys_by_default() -> None:
    from platoon_env.envs.centralized import INFO_KEYS

    env = CentralizedPlatoonEnv()
    _, info = env.reset(seed=0)
    assert set(info) == set(INFO_KEYS)
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    assert set(info) == set(INFO_KEYS)
