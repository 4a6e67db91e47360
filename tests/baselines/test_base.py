"""The policy interface, the registry, state access and the action bound."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from platoon_env import PlatoonParallelEnv, paper_example
from platoon_env.baselines import (
    AnalyticPolicy,
    BaselinePolicy,
    Policy,
    available_baselines,
    make_baseline,
)
from platoon_env.baselines.registry import ANALYTIC
from tests.baselines.helpers import plain_loop, random_config

#: Shipped baselines that ask for more than a physical 50 m/s^2 on the paper example, as
#: published (docs/baselines.md): eq. (Nash-est-t) starts at |u_4(0)| = 689 m/s^2 (its
#: re-solve: 8.8e4), and the closed-loop re-solve of eq. (terminal-state-est) meets a
#: near-singular estimate (92 m/s^2). The default bound clips none of them.
EXCEED_PHYSICAL = {
    "paper_estimated_nash_tv", "paper_estimated_nash_tv_cl", "paper_estimated_nash_cl",
}


def _kwargs(name: str) -> dict[str, Any]:
    # numerical re-solves every step are slow; every 25 steps is the same code path
    numerical = "terminal_ca" in name or name.startswith("collision_nash")
    return {"resolve_every": 25} if numerical and name.endswith("_cl") else {}


#: At dt = 0.01 the receding-horizon numerical CA equilibria re-solve a K = 1000 game 40
#: times (minutes); their open-loop plans are the same inputs (time consistency, tested
#: in tests/test_collision_*.py), so the bound check uses those.
FINE_GRID_NAMES = [n for n in available_baselines()
                   if not (n.startswith("collision_nash") and n.endswith("_cl"))]


@pytest.mark.parametrize("name", available_baselines())
def test_every_baseline_in_a_plain_loop(name: str) -> None:
    cfg = paper_example(dt=0.1)
    pol = make_baseline(name, cfg, **_kwargs(name))
    assert isinstance(pol, Policy)
    out = plain_loop(cfg, pol)
    K, n = cfg.n_steps, cfg.n_followers
    assert out["x"].shape == (K + 1, n + 1, 3)
    act = out["actions"][0]
    assert set(act) == set(out["env"].possible_agents)
    for a in act.values():
        assert a.dtype == np.float32 and a.shape == (1,)
    if name.split("_cl")[0] in ANALYTIC:
        assert isinstance(pol, AnalyticPolicy)
        assert pol.predicted_trajectory().shape == (K + 1, n + 1, 3)
        pi = pol.predicted_pi()
        assert set(pi) == {"effort", "terminal", "collision", "total"}
        assert pi["total"].shape == (n,)
    assert pol.name.endswith("_cl") == name.endswith("_cl")


@pytest.mark.slow
@pytest.mark.parametrize("name", FINE_GRID_NAMES)
def test_default_u_max_on_the_paper_example(name: str) -> None:
    cfg = paper_example()  # dt = 0.01, u_max = DEFAULT_U_MAX
    pol = make_baseline(name, cfg, precise=True, **_kwargs(name))
    out = plain_loop(cfg, pol)
    umax = np.abs(out["u"][:, 1:]).max()
    assert umax < cfg.u_max, umax  # the default bound clips no shipped baseline
    if name in EXCEED_PHYSICAL:
        assert umax > 50.0
    else:
        # measured: linear (lag-compensating gains, k_p = 1) 7.45 m/s^2 at t = 0, cacc
        # (the same plus the predecessors' inputs fed forward) 12.68 m/s^2 at step 3,
        # every other baseline below 4.2 m/s^2
        assert umax < {"linear": 8.0, "cacc": 13.0}.get(name, 5.0)


@pytest.mark.parametrize(
    "name", ["nash_discrete_cl", "nash_continuous_relative_cl", "paper_nash", "linear",
             "paper_estimated_nash_tv_cl", "nash_discrete_absolute"],
)
def test_reset_from_observations_matches_reset_from_env(name: str) -> None:
    """reset(obs, infos) reconstructs the state from float32 observations; the actions
    agree with the exact-state ones to float32 accuracy (normalized action scale)."""
    cfg = random_config(9, n=3, heterogeneous="paper" not in name, action_scale="normalized",
                        u_max=20.0, init_noise=(0.3, 0.2, 0.1))
    a = plain_loop(cfg, make_baseline(name, cfg, precise=True), seed=4)
    b = plain_loop(cfg, make_baseline(name, cfg, precise=True), seed=4, reset_with="obs")
    ua, ub = a["u"][:, 1:], b["u"][:, 1:]
    assert np.abs(ua - ub).max() < 1e-4 * max(1.0, np.abs(ua).max())
    assert np.abs(a["x"][0] - b["x"][0]).max() == 0.0
    first = np.array([v[0] for v in a["actions"][0].values()], dtype=float)
    np.testing.assert_allclose(np.clip(first, -1, 1) * cfg.u_max, ua[0])  # scaled by u_max


def test_heterogeneous_platoon_runs_every_general_baseline() -> None:
    cfg = random_config(21, n=4)
    for name in available_baselines(closed_loop=False):
        if name.startswith("paper"):
            with pytest.raises(ValueError):
                make_baseline(name, cfg)
            continue
        out = plain_loop(cfg, make_baseline(name, cfg))
        assert np.all(np.isfinite(out["x"]))


def test_errors_name_the_problem() -> None:
    cfg = paper_example(dt=0.1)
    with pytest.raises(ValueError, match="unknown baseline"):
        make_baseline("nash", cfg)
    with pytest.raises(ValueError, match="resolve_every"):
        make_baseline("nash_discrete", cfg, resolve_every=0)
    with pytest.raises(TypeError, match="PlatoonConfig"):
        make_baseline("zero", {"n_followers": 4})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="effort"):
        make_baseline("nash_discrete", cfg, effort="quadratic")
    pol = make_baseline("nash_discrete", cfg)
    env = PlatoonParallelEnv(cfg.replace(omega=1.0))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="omega"):
        pol.reset(env)
    with pytest.raises(RuntimeError, match="reset"):
        make_baseline("paper_nash", cfg).predicted_trajectory()  # type: ignore[attr-defined]
    with pytest.raises(TypeError):
        pol.reset(42)


def test_env_may_differ_in_effort_noise_and_rewards() -> None:
    cfg = paper_example(dt=0.1)
    pol = make_baseline("nash_discrete_absolute", cfg)
    other = cfg.replace(effort="relative", reward_mode="shaped", init_noise=(0.1, 0.1, 0.1),
                        collision_avoidance="running")
    out = plain_loop(other, pol)
    assert isinstance(pol, BaselinePolicy)
    assert np.all(np.isfinite(out["pi"]))


def test_closed_loop_names() -> None:
    names = available_baselines()
    assert "nash_discrete_cl" in names and "zero_cl" not in names and "linear_cl" not in names
    pol = make_baseline("paper_nash_cl", paper_example(dt=0.1))
    assert pol.resolve_every == 1 and pol.name == "paper_nash_cl"
    pol = make_baseline("paper_nash_cl", paper_example(dt=0.1), resolve_every=10)
    assert pol.resolve_every == 10
