"""The module paths of 0.1.x, kept importable for one release.

0.2 moved the flat modules of the package into layers (``core``, ``envs``, ``analysis``,
``rl``, ``zoo``, ``reports``, ``cli``, ...; see ``docs/dev/architecture.md``). Code that
imports an old path, ``import platoon_env.sim`` or ``from platoon_env.env import
PlatoonParallelEnv``, gets the module at its new path, the very same module object, and
one :class:`DeprecationWarning` naming the new path. The aliases go in the release after
0.2. ``platoon_env.env`` has no alias: it is the PettingZoo-style factory function, and
its module is :mod:`platoon_env.envs.parallel`.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType

#: old module path -> the module's path since 0.2
MOVED: dict[str, str] = {
    "platoon_env.config": "platoon_env.core.config",
    "platoon_env.scenarios": "platoon_env.core.scenarios",
    "platoon_env.dynamics": "platoon_env.core.dynamics",
    "platoon_env.game": "platoon_env.core.game",
    "platoon_env.model": "platoon_env.core.model",
    "platoon_env.information": "platoon_env.core.information",
    "platoon_env.initial_states": "platoon_env.core.initial_states",
    "platoon_env.terminal_ca": "platoon_env.core.terminal_ca",
    "platoon_env.sim": "platoon_env.core.sim",
    "platoon_env.sim_one": "platoon_env.core.sim_scalar",
    "platoon_env.gym_env": "platoon_env.envs.centralized",
    "platoon_env.vector": "platoon_env.envs.vector",
    "platoon_env.spaces": "platoon_env.envs.spaces",
    "platoon_env.batch": "platoon_env.envs.batch",
    "platoon_env.render": "platoon_env.envs.render",
    "platoon_env.policy": "platoon_env.analysis.rollout",
    "platoon_env.best_response": "platoon_env.analysis.best_response",
    "platoon_env.nashconv": "platoon_env.analysis.nashconv",
    "platoon_env.evaluation": "platoon_env.analysis.evaluation",
    "platoon_env.agent": "platoon_env.rl.numpy_actor",
    "platoon_env.rl.agent": "platoon_env.rl.agent_spec",
    "platoon_env.rl.policy": "platoon_env.rl.sb3_policy",
    "platoon_env.rl.best_response": "platoon_env.rl.br_training",
    "platoon_env.rl.br_vec": "platoon_env.rl.br_vec_env",
    "platoon_env.rl.bench": "platoon_env.bench.learning",
    "platoon_env.rl.cli": "platoon_env.cli.train",
    "platoon_env.policies": "platoon_env.zoo.specs",
    "platoon_env.distributed": "platoon_env.frameworks.ray_eval",
    "platoon_env.report": "platoon_env.reports.reproduction",
    "platoon_env.baselines_report": "platoon_env.reports.baselines_table",
    "platoon_env.plots": "platoon_env.reports.plots",
    "platoon_env.robustness": "platoon_env.reports.robustness",
    "platoon_env.cli_args": "platoon_env.cli.args",
    "platoon_env.evaluate_cli": "platoon_env.cli.evaluate",
    "platoon_env.bench.nashconv": "platoon_env.bench.nashconv_speed",
    "platoon_env.baselines.collision.game": "platoon_env.baselines.collision.problem",
    "platoon_env.baselines.collision.policy": "platoon_env.baselines.collision.controller",
    "platoon_env.baselines.collision.report": "platoon_env.reports.collision",
    "platoon_env.baselines.collision.bench": "platoon_env.bench.collision_solver",
}


class _Alias(importlib.abc.Loader):
    """Loads an old path as the module at its new path (one object under two names)."""

    def __init__(self, new: str) -> None:
        self.new = new
        self.spec: importlib.machinery.ModuleSpec | None = None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(
            f"{spec.name} moved to {self.new} in platoon_env 0.2; the old path goes in the "
            "next release", DeprecationWarning, stacklevel=2)
        module = importlib.import_module(self.new)
        self.spec = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        # The module ran under its new name already. The import system has just set its
        # __spec__ to the alias's; give it back its own (reload and pickle read it).
        module.__spec__ = self.spec


class _CheckoutFinder(importlib.abc.MetaPathFinder):
    """``baselines.X`` as ``platoon_env.baselines.X`` once ``import baselines`` has bound
    the old top-level name to ``platoon_env.baselines`` (only a checkout has a
    ``baselines`` folder of this project on the path; another project's ``baselines``
    is never touched). First on ``sys.meta_path``, so that the folder's files are not
    loaded a second time under the old names."""

    def find_spec(self, fullname: str, path: object = None,
                  target: object = None) -> importlib.machinery.ModuleSpec | None:
        if not fullname.startswith("baselines."):
            return None
        package = sys.modules.get("platoon_env.baselines")
        if package is None or sys.modules.get("baselines") is not package:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Alias("platoon_env." + fullname))


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: object = None,
                  target: object = None) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Alias(new))


def install() -> None:
    """Put the finder on ``sys.meta_path`` once (idempotent)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())
    if not any(isinstance(f, _CheckoutFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _CheckoutFinder())
