"""Baselines by string name: ``make_baseline("nash_discrete", config)``.

Names (``available_baselines()``); append ``_cl`` to any analytic one for its
closed-loop variant, re-solved from the current state every step (override with
``resolve_every=k``):

==============================  =======================================================
``zero``                        u = 0
``linear``                      linear constant-spacing feedback (lag-compensating gains)
``cacc``                        ``linear`` plus the received predecessor input (CACC)
``paper_nash``                  Theorem 1 as published (eq. sol-xi, eq. notion-u)
``paper_estimated_nash``        Theorem 2 as published (eq. sol-xi-col, eq. Nash-est)
``paper_estimated_nash_tv``     eq. (Nash-est-t) as published
``nash_continuous[_E]``         exact open-loop Nash of the continuous game
``nash_discrete[_E]``           exact Nash of the env's discretised game
``nash_discrete_terminal_ca[_E]``  same with the terminal collision term (numerical 3-D)
``nash_continuous_terminal_ca[_E]``  continuous-time counterpart
``collision_nash_terminal[_E]``  numerical equilibrium of the terminal-CA game
                                (``platoon_env.baselines.collision``; = nash_discrete_terminal_ca)
``collision_nash_running[_E]``  numerical equilibrium of the running-CA game
==============================  =======================================================

``_E`` is ``_absolute`` or ``_relative``; without it the effort is ``config.effort``.
Keyword arguments go to the constructor (e.g. ``precise=True``, ``know_leader=False``),
except ``information`` (``"auto"``, ``"measured"`` or ``"true"``), which sets the
policy's :attr:`~platoon_env.baselines.base.BaselinePolicy.information`: where it reads the state
under imperfect information.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from platoon_env.baselines.base import INFORMATION_MODES, BaselinePolicy
from platoon_env.baselines.classical import CACC, LinearFeedback, ZeroInput
from platoon_env.baselines.nash import ExactNash
from platoon_env.baselines.paper import PaperEstimatedNash, PaperEstimatedNashTimeVarying, PaperNash
from platoon_env.core.config import PlatoonConfig

Factory = Callable[..., BaselinePolicy]


def _nash(time_model: str, effort: str | None, collision: str) -> Factory:
    def make(config: PlatoonConfig, **kw: Any) -> BaselinePolicy:
        eff = kw.pop("effort", None)
        if effort is not None and eff is not None and eff != effort:
            raise ValueError(f"this name fixes effort={effort!r}; got effort={eff!r}")
        return ExactNash(config, effort=effort if effort is not None else eff,
                         time_model=time_model, collision=collision, **kw)

    return make


def _registry() -> dict[str, Factory]:
    reg: dict[str, Factory] = {
        "zero": ZeroInput,
        "linear": LinearFeedback,
        "cacc": CACC,
        "paper_nash": PaperNash,
        "paper_estimated_nash": PaperEstimatedNash,
        "paper_estimated_nash_tv": PaperEstimatedNashTimeVarying,
    }
    for tm in ("continuous", "discrete"):
        for ca, ca_name in (("off", ""), ("terminal", "_terminal_ca")):
            reg[f"nash_{tm}{ca_name}"] = _nash(tm, None, ca)
            for eff in ("absolute", "relative"):
                reg[f"nash_{tm}{ca_name}_{eff}"] = _nash(tm, eff, ca)
    # the safe (hard-constrained) variants are CollisionNash(..., safe=True): not listed,
    # their SLSQP solves are too slow for a default evaluation sweep
    for mode in ("terminal", "running"):
        name = f"collision_nash_{mode}"
        reg[name] = _collision(mode, None, False)
        for eff in ("absolute", "relative"):
            reg[f"{name}_{eff}"] = _collision(mode, eff, False)
    return reg


def _collision(mode: str, effort: str | None, safe: bool) -> Factory:
    """The numerical equilibrium of the collision-avoidance game
    (:class:`platoon_env.baselines.collision.CollisionNash`), imported on first use."""

    def make(config: PlatoonConfig, **kw: Any) -> BaselinePolicy:
        from platoon_env.baselines.collision import CollisionNash

        eff = kw.pop("effort", None)
        if effort is not None and eff is not None and eff != effort:
            raise ValueError(f"this name fixes effort={effort!r}; got effort={eff!r}")
        policy: BaselinePolicy = CollisionNash(
            config, mode=mode, effort=effort if effort is not None else eff, safe=safe, **kw
        )
        return policy

    return make


BASELINES: dict[str, Factory] = _registry()
#: Names that accept ``resolve_every`` (and so have a ``_cl`` variant).
ANALYTIC = tuple(n for n in BASELINES if n not in ("zero", "linear", "cacc"))


def available_baselines(closed_loop: bool = True) -> list[str]:
    """All registered names (with the ``_cl`` variants unless ``closed_loop=False``)."""
    names = list(BASELINES)
    if closed_loop:
        names += [f"{n}_cl" for n in ANALYTIC]
    return names


def make_baseline(name: str, config: PlatoonConfig, **kwargs: Any) -> BaselinePolicy:
    """Construct the baseline called ``name`` for ``config`` (module docstring)."""
    base = name
    if name.endswith("_cl") and name[:-3] in ANALYTIC:
        base = name[:-3]
        kwargs.setdefault("resolve_every", 1)
    try:
        factory = BASELINES[base]
    except KeyError:
        raise ValueError(
            f"unknown baseline {name!r}; known: {available_baselines()}"
        ) from None
    information = kwargs.pop("information", None)
    if information is not None and information not in INFORMATION_MODES:
        raise ValueError(f"information must be one of {INFORMATION_MODES}, got {information!r}")
    policy = factory(config, **kwargs)
    if information is not None:
        policy.information = information
    return policy
