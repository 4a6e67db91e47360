"""Tianshou recipe (platoon_env.frameworks.tianshou_env): PettingZooEnv on the AEC form,
vectorised collection; the returns are the env's -J_i and episodes end by termination.

Skipped when tianshou is not installed (the ``tianshou`` extra; it runs in the ray
step, ``bash .ci/ray.sh``)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("tianshou")

from tianshou.algorithm.multiagent.marl import MultiAgentPolicy  # noqa: E402

from platoon_env import make_config  # noqa: E402
from platoon_env.analysis.rollout import FunctionPolicy, rollout  # noqa: E402
from platoon_env.frameworks import tianshou_env as ts  # noqa: E402


def test_env_spaces_and_first_observation() -> None:
    env = ts.make_env()
    assert env.agents == [f"vehicle_{i}" for i in range(1, 5)]
    obs, info = env.reset(seed=3)
    assert obs["agent_id"] == "vehicle_1"
    assert obs["obs"].shape == (12,) and obs["obs"].dtype == np.float32
    assert env.observation_space.contains(obs["obs"])
    assert info["pi"] == 0.0


def test_vectorised_collection_returns_are_minus_pi() -> None:
    # deterministic start (paper_example), zero input: every episode is the env's
    cfg = make_config("paper_example", dt=0.2, action_scale="normalized", u_max=50.0)
    K, n = cfg.n_steps, cfg.n_followers
    venv = ts.make_vector_env(2, cfg)
    probe = ts.make_env(cfg)
    zero = ts.ConstantPolicy(probe.action_space, 0.0)
    stats, buf = ts.collect(MultiAgentPolicy({a: zero for a in probe.agents}), venv, 4)
    assert stats.n_collected_episodes == 4
    assert stats.lens.tolist() == [K * n] * 4  # one AEC step per agent and game step
    ref = rollout(cfg, FunctionPolicy(lambda o: {a: np.zeros(1) for a in o})).pi
    np.testing.assert_allclose(stats.returns, np.tile(-ref, (4, 1)), rtol=1e-9)
    b = buf.sample(0)[0]
    assert int(b.terminated.sum()) == 4 and not b.truncated.any()
    assert np.allclose(b.info.t[b.terminated], cfg.horizon)


def test_random_policy_vectorised_paper_random() -> None:
    cfg = make_config("paper_random", horizon=2.0, action_scale="normalized", u_max=3.0)
    venv = ts.make_vector_env(3, cfg, seeds=[1, 2, 3])
    stats, buf = ts.collect(ts.random_policy(ts.make_env(cfg)), venv, 6)
    assert stats.n_collected_episodes == 6
    assert np.all(np.isfinite(stats.returns)) and (stats.returns < 0).all()
    assert len(buf) == 6 * cfg.n_steps * cfg.n_followers
