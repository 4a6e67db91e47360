"""The module paths of 0.1.x import for one release, as the very module at the new path,
with a DeprecationWarning that names the new path (platoon_env/_deprecated.py)."""

from __future__ import annotations

import importlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

import platoon_env
from platoon_env._deprecated import MOVED


@pytest.mark.parametrize("old", sorted(MOVED))
def test_every_new_path_exists_and_no_old_file_is_left(old: str) -> None:
    assert importlib.util.find_spec(MOVED[old]) is not None, MOVED[old]
    spec = importlib.util.find_spec(old)
    # the old name resolves only through the alias finder, never to a file of its own
    assert spec is not None and spec.origin is None, spec


def test_an_old_path_is_the_new_module_with_a_warning() -> None:
    # a fresh interpreter: the alias must not depend on what this test session imported
    code = (
        "import warnings, sys\n"
        "warnings.simplefilter('error')\n"
        "import platoon_env.core.sim as new\n"
        "try:\n"
        "    import platoon_env.sim\n"
        "except DeprecationWarning as w:\n"
        "    print('warned:', w)\n"
        "warnings.simplefilter('ignore')\n"
        "import platoon_env.sim as old\n"
        "from platoon_env.policy import rollout\n"
        "from platoon_env.analysis.rollout import rollout as new_rollout\n"
        "print(old is new, rollout is new_rollout, old.__spec__.name)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out[0].startswith("warned: platoon_env.sim moved to platoon_env.core.sim")
    assert out[1] == "True True platoon_env.core.sim"


def test_the_old_module_can_be_reloaded() -> None:
    with pytest.warns(DeprecationWarning, match="platoon_env.baselines.collision.policy moved"):
        old = importlib.import_module("platoon_env.baselines.collision.policy")
    assert old is importlib.import_module("platoon_env.baselines.collision.controller")
    assert importlib.reload(old) is old


def test_env_stays_the_factory_function() -> None:
    # no alias may rebind platoon_env.env to a module
    assert "platoon_env.env" not in MOVED
    assert callable(platoon_env.env) and not isinstance(platoon_env.env, type(sys))
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("platoon_env.env")
    assert callable(platoon_env.env)


def test_unknown_names_are_left_to_the_import_system() -> None:
    with pytest.raises(ModuleNotFoundError, match="platoon_env.no_such_module"):
        importlib.import_module("platoon_env.no_such_module")


def test_the_old_top_level_baselines_is_the_package_from_a_checkout() -> None:
    # the checkout's baselines/ folder on the path (as when run from the repository root):
    # the old name binds to platoon_env.baselines, its submodules follow, nothing loads twice
    root = Path(__file__).resolve().parents[1]
    code = (
        "import sys, warnings\n"
        f"sys.path.insert(0, {str(root)!r})\n"
        "warnings.simplefilter('error')\n"
        "try:\n"
        "    import baselines\n"
        "except DeprecationWarning as w:\n"
        "    print('warned:', w)\n"
        "warnings.simplefilter('ignore')\n"
        "import baselines, platoon_env.baselines as new\n"
        "import baselines.collision.solve as old_solve\n"
        "from baselines.collision.policy import CollisionNash\n"
        "from platoon_env.baselines.collision import controller, solve\n"
        "print(baselines is new, old_solve is solve, CollisionNash is controller.CollisionNash,\n"
        "      sorted(m for m in sys.modules if m.startswith('baselines.')\n"
        "             and sys.modules[m] is not sys.modules.get('platoon_env.' + m)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd="/").stdout.splitlines()
    assert out[0].startswith("warned: the package 'baselines' is 'platoon_env.baselines'")
    assert out[1] == "True True True []"


def test_another_projects_baselines_is_left_alone(tmp_path: Path) -> None:
    # a different top-level ``baselines`` (OpenAI's, say) keeps its own submodules
    pkg = tmp_path / "baselines"
    (pkg / "common").mkdir(parents=True)
    (pkg / "__init__.py").write_text("NAME = 'other'\n")
    (pkg / "common" / "__init__.py").write_text("X = 1\n")
    code = (
        "import sys\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        "import platoon_env.baselines, baselines, baselines.common\n"
        "print(baselines.NAME, baselines.common.X, baselines is platoon_env.baselines)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd="/").stdout.split()
    assert out == ["other", "1", "False"]
