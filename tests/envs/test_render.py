"""Rendering is optional: the core install passes the upstream checkers without
matplotlib, rendering without it names the extra to install, and a human render with no
display warns once per env instead of drawing nothing silently."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

NO_MATPLOTLIB = textwrap.dedent("""
    import sys
    sys.modules["matplotlib"] = None  # the core install: the plot extra is missing
    import warnings
    warnings.simplefilter("ignore")
    import gymnasium as gym
    from gymnasium.error import DependencyNotInstalled
    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
    import platoon_env
    from platoon_env.envs.centralized import CentralizedPlatoonEnv
    from platoon_env.envs.parallel import env, parallel_env
    from platoon_env.envs.vector import PlatoonVectorEnv

    check_env(CentralizedPlatoonEnv(horizon=2.0))
    check_env(gym.make("platoon_env:Platoon-v0", horizon=2.0).unwrapped)
    parallel_api_test(parallel_env(horizon=2.0), num_cycles=5)
    parallel_seed_test(lambda: parallel_env(horizon=2.0))
    api_test(env(horizon=2.0), num_cycles=5)
    for make in (lambda: parallel_env(render_mode="rgb_array"),
                 lambda: parallel_env(render_mode="human"),
                 lambda: CentralizedPlatoonEnv(render_mode="rgb_array"),
                 lambda: PlatoonVectorEnv(num_envs=2, render_mode="rgb_array")):
        e = make()
        e.reset(seed=0)
        try:
            e.render()
        except DependencyNotInstalled as exc:
            assert "pip install 'platoon-env[plot]'" in str(exc), exc
        else:
            raise AssertionError("rendered without matplotlib")
    assert "matplotlib" not in [m for m in sys.modules if sys.modules[m] is not None]
    print("OK")
""")


@pytest.mark.slow
def test_the_core_install_passes_the_checkers_without_matplotlib():
    out = subprocess.run([sys.executable, "-c", NO_MATPLOTLIB], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("OK")


NO_DISPLAY = textwrap.dedent("""
    import warnings
    import numpy as np
    from platoon_env.envs.parallel import parallel_env
    for _ in range(2):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            e = parallel_env(render_mode="human", horizon=1.0, dt=0.25)
            e.reset(seed=0)
            for _ in range(3):
                e.step({a: np.zeros(1, np.float32) for a in e.agents})
            e.render()
            e.close()
        said = [str(w.message) for w in caught if "render_mode='human'" in str(w.message)]
        assert len(said) == 1, said
        assert "not interactive" in said[0]
    print("OK")
""")


def test_a_human_render_with_no_display_warns_once_per_env():
    pytest.importorskip("matplotlib")
    env = {"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", NO_DISPLAY], capture_output=True, text=True,
                         timeout=300, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("OK")


def test_an_rgb_frame_does_not_switch_matplotlibs_backend():
    pytest.importorskip("matplotlib")
    code = textwrap.dedent("""
        import matplotlib
        matplotlib.use("template")
        from platoon_env.envs.parallel import parallel_env
        e = parallel_env(render_mode="rgb_array")
        e.reset(seed=0)
        assert e.render().ndim == 3
        print(matplotlib.get_backend())
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().lower() == "template"
