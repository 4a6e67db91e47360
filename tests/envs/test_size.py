"""Large platoons: per-agent spaces are built on first use (equal to the eager ones,
one object per agent), and a platoon that cannot fit in memory is refused up front."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from gymnasium import spaces

from platoon_env.core import model as model_module
from platoon_env.core.scenarios import make_config
from platoon_env.envs import spaces as spaces_module
from platoon_env.envs.parallel import PlatoonParallelEnv
from platoon_env.envs.spaces import action_space, observation_spaces


def _count_boxes(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    count = [0]
    real = spaces.Box.__init__

    def counting(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        count[0] += 1
        real(self, *args, **kwargs)

    monkeypatch.setattr(spaces.Box, "__init__", counting)
    return count


def test_constructing_an_env_builds_no_per_agent_space(monkeypatch):
    cfg = make_config("paper_random", n_followers=200)
    count = _count_boxes(monkeypatch)
    env = PlatoonParallelEnv(cfg)
    assert count[0] <= 2  # the state space, not 2N per-agent Boxes
    env.observation_space("vehicle_7")
    env.action_space("vehicle_7")
    assert count[0] <= 4


@pytest.mark.parametrize("scenario", ["paper_random", "heterogeneous_lags", "leader_braking_plf"])
def test_lazy_spaces_equal_the_eager_ones_one_object_per_agent(scenario):
    cfg = make_config(scenario)
    env = PlatoonParallelEnv(cfg)
    eager = observation_spaces(cfg)
    for i, agent in enumerate(env.possible_agents):
        obs = env.observation_space(agent)
        assert obs == eager[i]
        assert obs.dtype == eager[i].dtype and obs.shape == eager[i].shape
        assert env.observation_space(agent) is obs  # cached: the same object each call
        assert env.observation_spaces[agent] is obs
        act = env.action_space(agent)
        assert act == action_space(cfg) and env.action_space(agent) is act
    a, b = env.possible_agents[:2]
    assert env.observation_space(a) is not env.observation_space(b)
    assert env.action_space(a) is not env.action_space(b)
    assert list(env.observation_spaces) == env.possible_agents
    assert len(env.action_spaces) == cfg.n_followers
    assert "vehicle_0" not in env.observation_spaces
    with pytest.raises(KeyError):
        env.observation_space("vehicle_0")


def test_seeding_one_agents_space_leaves_the_others_alone():
    env = PlatoonParallelEnv(make_config("paper_random"))
    a, b = env.possible_agents[:2]
    env.action_space(a).seed(1)
    env.action_space(b).seed(1)
    first = env.action_space(a).sample()
    env.action_space(a).seed(1)
    np.testing.assert_array_equal(env.action_space(a).sample(), first)
    np.testing.assert_array_equal(env.action_space(b).sample(), first)


def test_an_env_with_lazy_spaces_pickles_and_deepcopies():
    env = PlatoonParallelEnv(make_config("paper_random"))
    built = env.observation_space("vehicle_2")
    for other in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        assert other.observation_space("vehicle_2") == built
        assert other.observation_space("vehicle_3") == env.observation_space("vehicle_3")


def test_a_platoon_larger_than_the_machines_memory_is_refused_naming_n_followers(
        monkeypatch):
    monkeypatch.setattr(model_module, "machine_memory_bytes", lambda: 64 * 2**20)
    cfg = make_config("paper_random", n_followers=20_000)  # ~80 MB at 4 kB per vehicle
    with pytest.raises(MemoryError, match=r"n_followers = 20000 needs about .* GiB"):
        PlatoonParallelEnv(cfg)
    with pytest.raises(MemoryError, match="n_followers"):
        model_module.make_model(cfg)
    small = make_config("paper_random", n_followers=100)
    PlatoonParallelEnv(small)  # well within 64 MiB


def test_machine_memory_is_read_from_the_os():
    mem = model_module.machine_memory_bytes()
    assert mem is None or mem > 2**26


def test_agent_spaces_mapping_builds_each_space_once():
    calls: list[int] = []

    def build(k: int) -> spaces.Box:
        calls.append(k)
        return spaces.Box(-1.0, 1.0, (1,), np.float32)

    m = spaces_module.AgentSpaces(["x", "y"], build)
    assert calls == []
    assert m["y"] is m["y"]
    assert calls == [1]
    assert dict(m)["x"] is m["x"] and calls == [1, 0]
