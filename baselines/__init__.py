"""Game-theoretic and classical baselines for the platoon game.

Every baseline is a joint policy for all followers with one interface
(:class:`platoon_env.analysis.rollout.Policy`): ``reset(env)`` (or ``reset(obs, infos)``) then
``act(obs) -> actions``, in the env's action convention. Analytic ones also give
``predicted_trajectory()`` and ``predicted_pi()``. See ``docs/baselines.md``.
Exploitability and best responses are properties of the game and live in the core:
:mod:`platoon_env.analysis.nashconv`, :mod:`platoon_env.analysis.best_response`.

Example::

    from platoon_env import PlatoonParallelEnv, paper_example
    from platoon_env.analysis.nashconv import nash_conv
    from platoon_env.baselines import make_baseline

    config = paper_example()
    policy = make_baseline("nash_discrete", config)
    env = PlatoonParallelEnv(config)
    obs, infos = env.reset(seed=0)
    policy.reset(env)
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(policy.act(obs))
    print(nash_conv(config, policy).summary())   # ~1e-15: an exact equilibrium
"""

from __future__ import annotations

if __name__ == "baselines":  # the 0.1 top-level name, found from a checkout
    import sys as _sys
    import warnings as _warnings

    import platoon_env.baselines as _package

    _warnings.warn("the package 'baselines' is 'platoon_env.baselines' since platoon_env 0.2 "
                   "(a wheel installs no top-level 'baselines'); the old name goes in the next "
                   "release", DeprecationWarning, stacklevel=2)
    # one module under both names: its submodules follow (platoon_env._deprecated)
    _sys.modules["baselines"] = _package

from platoon_env.baselines.base import AnalyticPolicy, BaselinePolicy, PlanPolicy, Policy
from platoon_env.baselines.classical import (
    LinearFeedback,
    ReplayInputs,
    ZeroInput,
    pole_placement_gains,
    string_gain_peak,
)
from platoon_env.baselines.nash import ContinuousNash, DiscreteNash, ExactNash, solve_open_loop_nash
from platoon_env.baselines.paper import PaperEstimatedNash, PaperEstimatedNashTimeVarying, PaperNash
from platoon_env.baselines.plan import ExpPlan
from platoon_env.baselines.registry import BASELINES, available_baselines, make_baseline

__all__ = [
    "BASELINES",
    "AnalyticPolicy",
    "BaselinePolicy",
    "ContinuousNash",
    "DiscreteNash",
    "ExactNash",
    "ExpPlan",
    "LinearFeedback",
    "PaperEstimatedNash",
    "PaperEstimatedNashTimeVarying",
    "PaperNash",
    "PlanPolicy",
    "Policy",
    "ReplayInputs",
    "ZeroInput",
    "available_baselines",
    "make_baseline",
    "pole_placement_gains",
    "solve_open_loop_nash",
    "string_gain_peak",
]
