"""One observation space and one action space for every follower (parameter sharing):
equal bounds that hold every agent's observation, distinct objects per agent."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import platoon_env  # noqa: F401  (registers the ids)
from platoon_env import PlatoonParallelEnv, make_config, parallel_env
from platoon_env.core.scenarios import SCENARIOS
from platoon_env.envs.spaces import agent_observation_spaces


def _episode_observations(env: PlatoonParallelEnv, seed: int, zero: bool
                          ) -> list[np.ndarray]:
    """(N, D) observations of every step of one episode (random or zero actions)."""
    obs, _ = env.reset(seed=seed)
    for k, a in enumerate(env.possible_agents):
        env.action_space(a).seed(seed + k)
    rows = [np.stack([obs[a] for a in env.possible_agents])]
    while env.agents:
        act = {a: (np.zeros(1, np.float32) if zero else env.action_space(a).sample())
               for a in env.agents}
        obs, *_ = env.step(act)
        rows.append(np.stack([obs[a] for a in env.possible_agents]))
    return rows


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_observation_lies_in_every_agents_space(name: str) -> None:
    """Over a random-action and a zero-input episode of every named scenario, every
    agent's observation lies in every agent's observation space."""
    env = PlatoonParallelEnv(make_config(name))
    agents = env.possible_agents
    boxes = [env.observation_space(a) for a in agents]
    for zero, seed in ((False, 3), (True, 4)):
        for rows in _episode_observations(env, seed, zero):
            for box in boxes:  # every agent's space ...
                inside = (rows >= box.low) & (rows <= box.high)  # ... every agent's obs
                assert inside.all(), (name, np.argwhere(~inside)[:3])
        for o in rows:  # and through gymnasium's own check (dtype, shape)
            assert all(box.contains(o) for box in boxes)


@pytest.mark.parametrize("name", ["paper_random", "heterogeneous_lags", "long_platoon",
                                  "leader_braking_plf"])
def test_spaces_are_equal_distinct_and_pickle(name: str) -> None:
    env = parallel_env(make_config(name))
    agents = env.possible_agents
    assert len(env.observation_spaces._built) == 0  # type: ignore[attr-defined]  # lazy
    obs = [env.observation_space(a) for a in agents]
    act = [env.action_space(a) for a in agents]
    for boxes in (obs, act):
        assert all(b == boxes[0] for b in boxes)
        assert len({id(b) for b in boxes}) == len(boxes)
        assert all(b is env.observation_spaces[a] or b is env.action_spaces[a]
                   for a, b in zip(agents, boxes, strict=True))
        assert (boxes[0].low < boxes[0].high).all()  # no degenerate field
    # seeding one agent's space leaves another's alone
    obs[0].seed(0)
    first = obs[0].sample()
    obs[0].seed(0)
    obs[1].seed(99)
    obs[1].sample()
    np.testing.assert_array_equal(obs[0].sample(), first)
    back = pickle.loads(pickle.dumps(env))
    for a in agents:
        assert back.observation_space(a) == env.observation_space(a)
        assert back.action_space(a) == env.action_space(a)
    assert back.observation_space(agents[0]) is not back.observation_space(agents[1])
    spaces = agent_observation_spaces(env.config, agents)
    again = pickle.loads(pickle.dumps(spaces))
    assert again[agents[-1]] == spaces[agents[0]]


@pytest.mark.parametrize("gid", ["platoon_env:Platoon-v0", "platoon_env:PlatoonPaper-v0",
                                 "platoon_env:Platoon-v1", "platoon_env:PlatoonPaper-v1"])
def test_gym_make_warns_nothing(gid: str) -> None:
    """No space warning; a -v0 id only warns that it is out of date (Gymnasium's own
    DeprecationWarning: a newer version is registered)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        if gid.endswith("-v0"):
            warnings.filterwarnings("ignore", ".*The environment .* is out of date",
                                    DeprecationWarning)
        env = gym.make(gid)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()


def test_parallel_api_test_with_shared_spaces() -> None:
    parallel_api_test(parallel_env(make_config("leader_braking_plf", horizon=2.0)),
                      num_cycles=20)


def test_supersuit_vector_env_accepts_the_env() -> None:
    """SuperSuit's Markov vector env (one shared policy over all agents) asserts that
    every agent has the same spaces; it takes the env as it is."""
    ss = pytest.importorskip("supersuit")
    cfg = make_config("paper_random", action_scale="normalized", u_max=3.0)
    venv = ss.pettingzoo_env_to_vec_env_v1(parallel_env(cfg))
    assert venv.num_envs == cfg.n_followers
    assert venv.observation_space == PlatoonParallelEnv(cfg).observation_space("vehicle_2")
    vec = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="gymnasium")
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (2 * cfg.n_followers, 12)
    ref = PlatoonParallelEnv(cfg)
    total = np.zeros(2 * cfg.n_followers)
    for _ in range(cfg.n_steps):
        obs, rew, term, trunc, _ = vec.step(np.zeros((vec.num_envs, 1), np.float32))
        assert all(vec.observation_space.contains(o) for o in obs)
        total += rew
    assert term.all() and not trunc.any()
    # each vehicle's return is -J_i of the zero-input episode of its platoon's seed
    # (to float32: SuperSuit stores the rewards as float32)
    ref_obs, _ = ref.reset(seed=0)
    while ref.agents:
        *_, infos = ref.step({a: np.zeros(1, np.float32) for a in ref.agents})
    pi = np.array([infos[a]["pi"] for a in ref.possible_agents])
    np.testing.assert_allclose(-total[:cfg.n_followers], pi, rtol=1e-6)


def test_shared_observation_space_is_a_deprecated_no_op() -> None:
    from platoon_env.frameworks.common import SharedObservationSpace

    env = platoon_env.env()
    with pytest.warns(DeprecationWarning, match="SharedObservationSpace is deprecated"):
        assert SharedObservationSpace(env) is env
