"""Game-theoretic and classical baselines for the platoon game, and an exact NashConv.

Every baseline is a joint policy for all followers with one interface
(:class:`~baselines.base.Policy`): ``reset(env)`` (or ``reset(obs, infos)``) then
``act(obs) -> actions``, in the env's action convention. Analytic ones also give
``predicted_trajectory()`` and ``predicted_pi()``. See ``docs/baselines.md``.

Example::

    from platoon_env import PlatoonParallelEnv, paper_example
    from baselines import make_baseline, nash_conv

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

from baselines.base import AnalyticPolicy, BaselinePolicy, PlanPolicy, Policy
from baselines.classical import (
    LinearFeedback,
    ReplayInputs,
    ZeroInput,
    pole_placement_gains,
    string_gain_peak,
)
from baselines.nash import ContinuousNash, DiscreteNash, ExactNash, solve_open_loop_nash
from baselines.nashconv import (
    BestResponse,
    NashConvResult,
    Rollout,
    best_response,
    nash_conv,
    rollout,
)
from baselines.paper import PaperEstimatedNash, PaperEstimatedNashTimeVarying, PaperNash
from baselines.plan import ExpPlan
from baselines.registry import BASELINES, available_baselines, make_baseline

__all__ = [
    "BASELINES",
    "AnalyticPolicy",
    "BaselinePolicy",
    "BestResponse",
    "ContinuousNash",
    "DiscreteNash",
    "ExactNash",
    "ExpPlan",
    "LinearFeedback",
    "NashConvResult",
    "PaperEstimatedNash",
    "PaperEstimatedNashTimeVarying",
    "PaperNash",
    "PlanPolicy",
    "Policy",
    "ReplayInputs",
    "Rollout",
    "ZeroInput",
    "available_baselines",
    "best_response",
    "make_baseline",
    "nash_conv",
    "pole_placement_gains",
    "rollout",
    "solve_open_loop_nash",
    "string_gain_peak",
]
