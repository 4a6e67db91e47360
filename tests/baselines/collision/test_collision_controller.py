"""Tests of the CollisionNash baseline policy (platoon_env.baselines.collision.controller):
open loop vs receding horizon in the env, and re-planning against an unknown leader."""

from __future__ import annotations

import numpy as np
import pytest

from platoon_env import PlatoonConfig, PlatoonParallelEnv
from platoon_env.baselines.collision import CollisionNash
from platoon_env.core.scenarios import SCENARIOS
from platoon_env.zoo import evaluate
from tests.baselines.collision.helpers import RESIDUAL


@pytest.mark.parametrize("mode", ["terminal", "running"])
def test_policy_open_loop_and_receding_horizon(mode: str) -> None:
    """In the nominal game the receding-horizon re-solves stay on the open-loop
    equilibrium path (time consistency); PIs agree with the prediction."""
    cfg = SCENARIOS["closing_in"](collision_avoidance=mode, dt=0.2)
    out = []
    for kw in ({}, {"resolve_every": 2}):
        pol = CollisionNash(cfg, precise=True, **kw)
        env = PlatoonParallelEnv(cfg)
        obs, infos = env.reset(seed=0)
        pol.reset(env)
        while env.agents:
            obs, _, _, _, infos = env.step(pol.act(obs))
        pi = np.array([infos[a]["pi"] for a in env.possible_agents])
        np.testing.assert_allclose(pi, pol.predicted_pi()["total"], rtol=1e-9)
        assert pol.max_residual < RESIDUAL
        out.append(pi)
    assert len(pol.solutions) == cfg.n_steps // 2
    np.testing.assert_allclose(out[0], out[1], rtol=1e-7)


def test_policy_reacts_to_unknown_leader() -> None:
    """know_leader=False plans with u_0 = 0; the receding-horizon variant then re-plans
    from the observed leader and ends closer to the desired spacing than the open loop."""
    cfg = SCENARIOS["leader_braking"](collision_avoidance="terminal", dt=0.2)
    term = []
    for kw in ({}, {"resolve_every": 1}):
        pol = CollisionNash(cfg, know_leader=False, **kw)
        env = PlatoonParallelEnv(cfg)
        obs, infos = env.reset(seed=0)
        pol.reset(env)
        while env.agents:
            obs, _, _, _, infos = env.step(pol.act(obs))
        term.append(sum(infos[a]["terminal"] for a in env.possible_agents))
    assert term[1] < 1e-2 * term[0]


def test_policy_in_evaluate_on_the_edge_scenarios() -> None:
    """issue 13: evaluate() on the far-apart, stiff and tiny-box starts gives no error row
    for collision_nash_*; where the terminal form is played it realises the PI of
    nash_discrete_terminal_ca (the same equilibrium, another solver); with the tiny
    box the env clips the plan's steps outside the box, as for the other baselines."""
    far = [[4e3, 2, 0], [3e3, 2, 0], [2e3, 2, 0], [1e3, 2, 0], [0, 2, 0]]
    cfgs = [PlatoonConfig(initial_state=far, name="far"),
            PlatoonConfig(tau=100.0, mu=1e12, omega=5000.0, name="stiff"),
            PlatoonConfig(u_max=1e-3, name="tiny_box")]
    names = ["nash_discrete_terminal_ca", "collision_nash_terminal", "collision_nash_running"]
    tab = evaluate(names, cfgs, range(1), nashconv=False)
    assert not tab.errors
    for cfg in cfgs:
        ref = tab.row("nash_discrete_terminal_ca", cfg.name)
        mine = tab.row("collision_nash_terminal", cfg.name)
        assert mine["J_sum"] == pytest.approx(ref["J_sum"], rel=1e-8)
    pol = CollisionNash(cfgs[2])
    env = PlatoonParallelEnv(cfgs[2])
    obs, infos = env.reset(seed=0)
    pol.reset(env)
    clipped = np.zeros(cfgs[2].n_followers, dtype=int)
    while env.agents:
        obs, _, _, _, infos = env.step(pol.act(obs))
        clipped += [infos[a]["clipped"] for a in env.possible_agents]
    assert np.all(pol.steps_outside_box > 0)
    np.testing.assert_array_equal(clipped, pol.steps_outside_box)
    assert tab.row("collision_nash_terminal", "tiny_box")["clipped_steps"] == clipped.sum()
