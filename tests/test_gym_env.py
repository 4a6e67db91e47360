"""Gymnasium views: registration without a prior import, check_env, semantics."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import platoon_env  # noqa: F401  (registers the ids)
from platoon_env.gym_env import CentralizedPlatoonEnv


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
    assert trunc and not term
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
