"""Policy specs -> policies: the one place that knows both ``baselines`` and
``platoon_env.rl``.

A *spec* names a joint policy (:class:`platoon_env.analysis.rollout.Policy`) for a config:

* a baseline name of the registry (``platoon_env.baselines.make_baseline(name, config)``; see
  ``platoon_env.baselines.available_baselines()``);
* the path of a saved RL model (``*.zip`` or its numpy export ``*.npz``, or an existing
  path with a directory part): run in numpy (:func:`platoon_env.rl.numpy_actor.load_agent`, no
  torch) when its export ``<stem>.npz`` exists and was exported from that zip, else
  loaded with SB3 (:func:`platoon_env.rl.load_policy`, needs the ``rl`` extra);
* :data:`SHIPPED_POLICY` (``"ppo_shipped"``), the agent shipped in ``platoon_env/assets``
  (resolved as a model path: numpy when its export is fresh);
* :data:`GENERALIST_POLICY` (``"generalist"``), the V2V generalist shipped beside it
  (``platoon_env/assets/generalist.npz``, numpy; trained by :mod:`platoon_env.jax.apg`);
* a callable ``factory(config) -> policy``, or a policy object (used as is).

The layers below (``platoon_env.analysis``, ``platoon_env.rl``) take policies and
factories, never names: :func:`as_factory` turns a spec into a factory, and
:func:`evaluate` is :func:`platoon_env.analysis.evaluation.evaluate` on specs.
``baselines`` and ``platoon_env.rl`` are imported on first use, so importing this
module imports neither torch nor scipy's optimisers.

Example:
    >>> from platoon_env import paper_example
    >>> from platoon_env.zoo.specs import make_policy
    >>> policy = make_policy("nash_discrete", paper_example())
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from platoon_env.analysis.evaluation import EvaluationTable
from platoon_env.analysis.evaluation import evaluate as _evaluate
from platoon_env.analysis.rollout import is_policy, policy_name
from platoon_env.core.config import PlatoonConfig

__all__ = [
    "GENERALIST_POLICY",
    "SHIPPED_AGENTS",
    "SHIPPED_POLICY",
    "SpecFactory",
    "as_factory",
    "default_policies",
    "evaluate",
    "is_model_path",
    "make_policy",
    "spec_label",
]

#: Name under which the shipped RL agent is known to :func:`make_policy`.
SHIPPED_POLICY = "ppo_shipped"

#: Name of the shipped generalist agent (V2V observation, every named scenario family).
GENERALIST_POLICY = "generalist"

#: The names of the shipped agents (:func:`shipped_path` gives their files).
SHIPPED_AGENTS = (SHIPPED_POLICY, GENERALIST_POLICY)


def shipped_path(name: str) -> Path:
    """The model file of a shipped agent (:data:`SHIPPED_AGENTS`)."""
    from platoon_env.rl.sb3_policy import ASSETS, shipped_model_path

    if name == SHIPPED_POLICY:
        return shipped_model_path()
    if name == GENERALIST_POLICY:
        return ASSETS / "generalist.npz"
    raise ValueError(f"unknown shipped agent {name!r}; known: {', '.join(SHIPPED_AGENTS)}")


def is_model_path(spec: str) -> bool:
    """``spec`` names a saved model: ends in ``.zip`` or ``.npz``, or is an existing path
    with a directory part."""
    return spec.endswith((".zip", ".npz")) or (os.path.sep in spec and os.path.exists(spec))


def make_policy(spec: Any, config: PlatoonConfig) -> Any:
    """A policy for ``config`` from a spec (module docstring).

    Returns:
        a :class:`~platoon_env.analysis.rollout.Policy`; typed ``Any`` because callers use the
        extras of the concrete class (e.g. an open-loop baseline's ``predicted_inputs``).

    Raises:
        ValueError: an unknown baseline name (the message lists the known ones).
        FileNotFoundError: a model path that does not exist.
        platoon_env.rl.numpy_actor.ModelFileError: a model file that is truncated,
            damaged or of another kind (the message names it).
        TypeError: ``spec`` is none of the above.
    """
    if isinstance(spec, str):
        if spec in SHIPPED_AGENTS or is_model_path(spec):
            return _load_model(spec, config)
        from platoon_env.baselines import make_baseline

        return make_baseline(spec, config)
    if is_policy(spec):
        return spec
    if callable(spec):
        return spec(config)
    raise TypeError(f"cannot make a policy from {spec!r}")


def _load_model(spec: str, config: PlatoonConfig) -> Any:
    """A saved agent: its fresh numpy export if there is one, else the SB3 model."""
    from platoon_env.rl.numpy_actor import (
        StaleExportError,
        export_command,
        export_status,
        load_agent,
        verify_model_file,
    )
    shipped = spec in SHIPPED_AGENTS
    path = shipped_path(spec) if shipped else Path(spec)
    name = spec if shipped else None
    verify_model_file(path)
    status = export_status(path)
    if status == "fresh":
        return load_agent(path, config=config, name=name)
    if path.suffix == ".npz":  # an explicit export whose zip changed
        raise StaleExportError(f"{path} is stale: re-export with `{export_command(path)}`")
    from platoon_env.rl import load_policy

    try:
        return load_policy(path, config=config, name=name)
    except ImportError as e:
        raise ImportError(
            f"{path}: no usable numpy export ({status}: `{export_command(path)}` writes it, "
            "where the rl extra is installed) and the SB3 model needs the rl extra "
            f"(pip install 'platoon-env[rl]'): {e}") from e


def spec_label(spec: Any) -> str:
    """The table label of a spec: the name itself, a model's file stem (its folder's name
    for ``.../model.zip``), or the object's ``name`` / ``__name__``."""
    if isinstance(spec, str):
        if is_model_path(spec):
            return Path(spec).stem if Path(spec).stem != "model" else Path(spec).parent.name
        return spec
    return policy_name(spec, getattr(spec, "__name__", "policy"))


def default_policies(include_closed_loop: bool = False, include_rl: bool = True) -> list[str]:
    """Every baseline by name (``platoon_env.baselines.available_baselines``) and the shipped agent
    when it can run: its numpy export is fresh (no torch needed), or the ``rl`` extra
    is installed and the asset exists."""
    from platoon_env.baselines import available_baselines

    names = list(available_baselines(closed_loop=include_closed_loop))
    if include_rl:
        from platoon_env.rl.numpy_actor import usable_export
        from platoon_env.rl.sb3_policy import shipped_model_path

        path = shipped_model_path()
        if usable_export(path) is not None:
            names.append(SHIPPED_POLICY)
        elif path.exists():
            try:
                import stable_baselines3  # noqa: F401
            except ImportError:
                return names
            names.append(SHIPPED_POLICY)
    return names


class SpecFactory:
    """``config -> make_policy(spec, config)``: a spec as the factory that
    :func:`platoon_env.analysis.evaluation.evaluate` takes, named as :func:`spec_label`
    names the spec (picklable, so a Ray worker can make the policy itself)."""

    def __init__(self, spec: Any) -> None:
        self.spec = spec
        self.name = spec_label(spec)

    def __call__(self, config: PlatoonConfig) -> Any:
        return make_policy(self.spec, config)

    def __repr__(self) -> str:
        return f"SpecFactory({self.spec!r})"


def as_factory(spec: Any) -> Any:
    """A policy or a factory as it is; any other spec (a name, a path) as a
    :class:`SpecFactory`."""
    if is_policy(spec) or (callable(spec) and not isinstance(spec, str)):
        return spec
    return SpecFactory(spec)


def evaluate(policies: Sequence[Any], *args: Any, **kwargs: Any) -> EvaluationTable:
    """:func:`platoon_env.analysis.evaluation.evaluate` on specs: baseline names, model
    paths and :data:`SHIPPED_POLICY` beside policies and factories (``(label, spec)``
    pairs too). The other arguments are that function's."""
    entries = [(e[0], as_factory(e[1])) if isinstance(e, tuple) else as_factory(e)
               for e in policies]
    return _evaluate(entries, *args, **kwargs)
