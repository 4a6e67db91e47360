"""The declared floors: .ci/floors.py pins every floor of pyproject.toml, and in the
floors environment (``make test``'s second run, PLATOON_FLOORS = its constraints file)
the installed versions are exactly those floors."""

from __future__ import annotations

import importlib.metadata as md
import importlib.util
import os
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _floors():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("ci_floors", ROOT / ".ci" / "floors.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _release(v: str) -> tuple[int, ...]:
    parts = [int(p) for p in re.findall(r"\d+", v.split("+")[0])[:3]]
    return tuple(parts + [0] * (3 - len(parts)))


def test_every_dependency_declares_a_floor() -> None:
    floors = _floors()
    project = floors._load(ROOT / "pyproject.toml")["project"]
    groups = [project["dependencies"], *project["optional-dependencies"].values()]
    for reqs in groups:
        for r in reqs:
            floors.floor(r)  # raises for a requirement without name>=version
    pins = dict(c.split("==") for c in floors.constraints(ROOT / "pyproject.toml"))
    assert {"numpy", "scipy", "gymnasium", "pettingzoo", "array-api-compat", "matplotlib",
            "pytest", "pytest-xdist", "hypothesis"} == set(pins)
    # the Python floor is no lower than the floors' own (pettingzoo 1.27 needs 3.10)
    assert project["requires-python"] == ">=3.10"
    assert min(floors.PYTHONS) == (3, 10)
    with pytest.raises(ValueError, match="no floor"):
        floors.floor("numpy")
    with pytest.raises(ValueError, match="no floor"):
        floors.floor("numpy<3")
    assert floors.floor("Stable_Baselines3[extra] >= 2.6, <3 ; python_version>'3'") == (
        "stable-baselines3", "2.6")
    assert floors.floor("torchrl==0.15.0") == ("torchrl", "0.15.0")


@pytest.mark.skipif(not os.environ.get("PLATOON_FLOORS"), reason="not the floors environment")
def test_the_floors_environment_has_exactly_the_floors() -> None:
    pins = [line.split("==") for line in Path(os.environ["PLATOON_FLOORS"]).read_text()
            .splitlines() if line and not line.startswith("#")]
    assert len(pins) >= 8
    for name, version in pins:
        assert _release(md.version(name)) == _release(version), name
    assert sys.version_info[:2] in _floors().PYTHONS
    assert importlib.util.find_spec("torch") is None  # the floors env has no torch


#: numpy 2 prints np.True_ and names the type "bool"; numpy 1.x prints True, "bool_".
BOOL_MESSAGE = r"is not numeric: got (np\.)?(True|False)_? \(bool_?\)"


def test_bool_actions_are_refused_whatever_numpy_calls_them() -> None:
    """The bool cases of the three tests that the floors run deselects (Makefile
    FLOORS_DESELECT: their messages are matched in numpy 2's spelling), checked in either
    spelling: ActionMap, the ParallelEnv and the centralised Gymnasium env refuse bool
    actions naming the agent, and go on afterwards."""
    import numpy as np

    from platoon_env import paper_example, paper_random
    from platoon_env.envs.centralized import CentralizedPlatoonEnv
    from platoon_env.envs.parallel import parallel_env
    from platoon_env.envs.spaces import ActionMap

    m = ActionMap.of(paper_random())
    for bad in (True, np.bool_(False), np.array([True]), [True]):
        with pytest.raises(ValueError, match="action of vehicle_3 " + BOOL_MESSAGE):
            m.scalar("vehicle_3", bad)
        with pytest.raises(ValueError, match="action of vehicle_3 " + BOOL_MESSAGE):
            m.from_dict({"vehicle_1": 0.0, "vehicle_2": 0.0, "vehicle_3": bad,
                         "vehicle_4": 0.0})
    env = parallel_env(paper_example(dt=0.1))
    env.reset(seed=0)
    good = {a: np.zeros(1, np.float32) for a in env.agents}
    for bad in (True, np.array([True])):
        with pytest.raises(ValueError, match="action of vehicle_2 " + BOOL_MESSAGE):
            env.step({**good, "vehicle_2": bad})
    env.step(good)
    cen = CentralizedPlatoonEnv()
    cen.reset(seed=0)
    with pytest.raises(ValueError, match="action of vehicle_1 " + BOOL_MESSAGE):
        cen.step(np.array([True, False, False, False]))
    cen.step(np.zeros(4, np.float32))
