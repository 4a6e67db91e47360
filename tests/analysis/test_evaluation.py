"""Evaluation: metrics and tables of rollouts, against independent references."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest
import scipy.linalg

from platoon_env import make_config, paper_example
from platoon_env.analysis.evaluation import (
    METRIC_COLUMNS,
    episode_metrics,
    format_csv,
    format_markdown,
    read_table,
    write_tables,
)
from platoon_env.analysis.rollout import rollout
from platoon_env.core import game
from platoon_env.core.config import PlatoonConfig
from platoon_env.envs.parallel import PlatoonParallelEnv
from platoon_env.zoo import evaluate

pytest.importorskip("baselines")
from baselines import make_baseline  # noqa: E402

SEEDS = [3, 7, 11]


def _A(tau: float) -> np.ndarray:
    """The paper's A for engine lag tau (states p, v, a)."""
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])


def _lags(config: PlatoonConfig) -> list[float]:
    return [config.leader_tau, *np.atleast_1d(config.tau).tolist()]


def _independent_pi(config: PlatoonConfig, name: str, seed: int) -> np.ndarray:
    """J_i from the baseline's own actions, integrated with scipy's expm and priced
    with game.performance_index (no env state, no info dict)."""
    env = PlatoonParallelEnv(config)
    obs, _ = env.reset(seed=seed)
    policy = make_baseline(name, config)
    policy.reset(env)
    x0 = env.sim_state.x[0].copy()
    scale = config.u_max if config.action_scale == "normalized" else 1.0
    us = []
    while env.agents:
        acts = policy.act(obs)
        a = np.array([float(np.asarray(acts[ag]).reshape(-1)[0]) for ag in env.possible_agents])
        us.append(np.clip(a, -env.action_map.bound, env.action_map.bound) * scale)
        obs, *_ = env.step(acts)
    u = np.zeros((len(us), config.n_vehicles))
    u[:, 1:] = us
    tau = np.concatenate([[config.leader_tau], config.tau])
    x = np.empty((len(us) + 1, config.n_vehicles, 3))
    x[0] = x0
    for v in range(config.n_vehicles):
        M = np.zeros((4, 4))
        M[0, 1] = M[1, 2] = 1.0
        M[2, 2] = -1.0 / tau[v]
        M[2, 3] = 1.0 / tau[v]
        E = scipy.linalg.expm(M * config.dt)
        for k in range(len(us)):
            x[k + 1, v] = E[:3, :3] @ x[k, v] + E[:3, 3] * u[k, v]
    pi = game.performance_index(
        x, u, dt=config.dt, spacing=config.spacing, safe=config.safe_distance,
        omega=config.omega, mu=config.mu, epsilon=config.epsilon, effort=config.effort,
        collision_avoidance=config.collision_avoidance,
    )
    return np.asarray(pi["total"])


@pytest.mark.parametrize("name", ["nash_discrete", "paper_nash", "linear"])
def test_baseline_pi_reproduced_exactly(name: str) -> None:
    cfg = make_config("paper_random")
    table = evaluate([name], [cfg], seeds=SEEDS, nashconv=False)
    eps = [e for e in table.episodes if e["policy"] == name]
    assert [e["seed"] for e in eps] == SEEDS
    ref = np.array([_independent_pi(cfg, name, s) for s in SEEDS])
    got = np.array([e["J"] for e in eps])
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    row = table.row(name)
    for i in range(cfg.n_followers):
        assert row[f"J_{i + 1}"] == pytest.approx(ref[:, i].mean(), rel=1e-9)
    assert row["J_sum"] == pytest.approx(ref.sum(axis=1).mean(), rel=1e-9)


def test_collision_term_included_in_pi() -> None:
    cfg = make_config("paper_random", collision_avoidance="running")
    table = evaluate(["nash_discrete"], [cfg], seeds=[5], nashconv=False)
    ref = _independent_pi(cfg, "nash_discrete", 5)
    np.testing.assert_allclose(table.episodes[0]["J"], ref, rtol=1e-9)


class _Constant:
    """A policy object that is not a baseline: every follower brakes gently."""

    name = "constant_brake"

    def reset(self, env: PlatoonParallelEnv) -> None:
        self.agents = env.possible_agents

    def act(self, obs):  # type: ignore[no-untyped-def]
        return {a: np.array([-0.2], dtype=np.float32) for a in self.agents}


def test_table_has_every_column_for_every_policy(tmp_path) -> None:  # type: ignore[no-untyped-def]
    policies = ["nash_discrete", "paper_nash", "zero", ("brake", _Constant())]
    table = evaluate(policies, ["paper_random", "paper_example"], seeds=[0, 1])
    assert len(table.rows) == 2 * len(policies)
    n = 4
    need = (["policy", "scenario", "seeds"] + [f"J_{i}" for i in range(1, n + 1)]
            + list(METRIC_COLUMNS) + ["nash_conv"] + [f"nash_conv_{i}" for i in range(1, n + 1)])
    for row in table.rows:
        for c in need:
            assert c in row, (row["policy"], c)
            if c not in ("policy", "scenario", "nash_conv_method"):
                assert math.isfinite(float(row[c])), (row["policy"], c, row[c])
    # the paper example has a fixed initial state: evaluated once
    assert table.row("zero", "paper_example")["seeds"] == 1
    assert table.row("zero", "paper_random")["seeds"] == 2
    # NashConv: ~0 for the exact equilibrium, > 0 for the others
    assert abs(table.row("nash_discrete", "paper_random")["nash_conv"]) < 1e-8
    assert table.row("zero", "paper_random")["nash_conv"] > 1.0
    assert table.row("brake", "paper_random")["nash_conv"] > 0

    md = format_markdown(table)
    lines = md.strip().splitlines()
    assert len(lines) == 2 + len(table.rows)
    for c in ("J_1", "J_sum", "collision", "min_gap", "string_stability", "nash_conv"):
        assert c in lines[0]
    parsed = list(csv.DictReader(io.StringIO(format_csv(table))))
    assert [r["policy"] for r in parsed] == [r["policy"] for r in table.rows]
    assert set(need) <= set(parsed[0])

    paths = write_tables(table, tmp_path, stem="t")
    assert all(p.exists() and p.stat().st_size > 0 for p in paths.values())
    back = read_table(paths["json"])
    assert back.rows[0]["J_sum"] == pytest.approx(table.rows[0]["J_sum"], rel=1e-15)
    assert json.loads(paths["json"].read_text())["meta"]["seeds"] == [0, 1]


def test_metrics_of_the_zero_policy() -> None:
    cfg = paper_example(dt=0.1)
    r = rollout(cfg, make_baseline("zero", cfg))
    m = episode_metrics(r)
    assert m["control_energy"] == 0.0
    # no input at all (u_0 = 0 in the paper example): x_i(T) = e^{T A_i} x_i(0), by expm
    xT = np.stack([scipy.linalg.expm(_A(tau) * cfg.horizon) @ x
                   for tau, x in zip(_lags(cfg), cfg.x0, strict=True)])
    np.testing.assert_allclose(r.x[-1], xT, rtol=1e-12, atol=1e-10)
    # free response: J_i = omega_i |e^{TA} y_i(0)|^2
    yT = game.errors(xT, cfg.spacing)
    np.testing.assert_allclose(m["J"], np.array(cfg.omega) * (yT ** 2).sum(axis=1), rtol=1e-9)
    y = r.y
    assert m["terminal_spacing_error"] == pytest.approx(np.abs(y[-1, :, 0]).max())
    assert m["string_stability"] == pytest.approx(
        np.abs(y[:, -1, 0]).max() / np.abs(y[:, 0, 0]).max())
    gaps = r.x[:, :-1, 0] - r.x[:, 1:, 0]
    assert m["min_gap"] == pytest.approx(gaps.min())
    assert m["collision"] == float((gaps < 1.0).any())
    assert m["collided_vehicles"] == float((gaps < 1.0).any(axis=0).sum())


def test_the_core_does_not_import_baselines() -> None:
    """evaluation.py takes policy objects without the top layer (platoon_env.zoo.specs);
    only specs that are names reach it."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from platoon_env import paper_example\n"
        "from platoon_env.analysis.evaluation import evaluate\n"
        "from platoon_env.analysis.rollout import FunctionPolicy\n"
        "p = FunctionPolicy(lambda obs: {a: np.zeros(1) for a in obs}, 'still')\n"
        "t = evaluate([p], [paper_example(dt=0.1)], [None], nashconv=False)\n"
        "assert t.rows[0]['policy'] == 'still'\n"
        "print(sorted(m for m in sys.modules\n"
        "             if m.split('.')[0] == 'baselines' or m == 'platoon_env.zoo.specs'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


# ---------------------------------------------------------------------- failing policies
def test_the_reported_case_gives_a_full_table() -> None:
    """Reliability item 1: on a platoon with 1 km gaps the collision_nash baselines raised
    CollisionNashError ("no stationary point found") and, before error rows, aborted the
    whole table. Now every default baseline gives a finite row, and collision_nash_* are
    the equilibrium nash_discrete_terminal_ca computes by another method (the error rows
    themselves are tested with a policy that raises, below)."""
    from platoon_env.zoo.specs import default_policies

    cfg = PlatoonConfig(initial_state=[[4e3, 2, 0], [3e3, 2, 0], [2e3, 2, 0], [1e3, 2, 0],
                                       [0, 2, 0]])
    names = default_policies(include_rl=False)
    table = evaluate(names, [cfg], range(2))
    assert [r["policy"] for r in table.rows] == names
    assert table.errors == []
    for r in table.rows:
        assert "error_type" not in r and math.isfinite(r["J_sum"]), r["policy"]
    for variant in ("", "_absolute", "_relative"):
        ca = table.row("collision_nash_terminal" + variant)
        ref = table.row("nash_discrete_terminal_ca" + variant)
        assert ca["J_sum"] == pytest.approx(ref["J_sum"], rel=1e-9), variant
        assert ca["min_gap"] == pytest.approx(ref["min_gap"], rel=1e-6), variant
    ok = table.row("collision_nash_terminal")
    assert ok["seeds"] == 1 and abs(ok["nash_conv"]) < 1e-9 * ok["J_sum"]


class _FailsOnSecondEpisode:
    """Acts like the zero input, but raises on the first step of its second episode."""

    name = "flaky"

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc
        self.episodes = 0

    def reset(self, env: PlatoonParallelEnv) -> None:
        self.episodes += 1
        self.agents = env.possible_agents

    def act(self, obs):  # type: ignore[no-untyped-def]
        if self.episodes == 2:
            raise self.exc
        return {a: np.zeros(1, dtype=np.float32) for a in self.agents}


def _factory_that_raises(config):  # type: ignore[no-untyped-def]
    raise ValueError("no policy for you\nsecond line")


def test_a_policy_that_raises_on_a_seed_or_when_made(tmp_path) -> None:  # type: ignore[no-untyped-def]
    cfg = make_config("paper_random")
    policies = [("flaky", _FailsOnSecondEpisode(RuntimeError("act | failed"))),
                ("unmade", _factory_that_raises), "zero"]
    table = evaluate(policies, [cfg], seeds=[4, 5, 6], nashconv=False)
    flaky, unmade, zero = table.rows
    assert (flaky["error_type"], flaky["error_stage"], flaky["error_seed"]) == (
        "RuntimeError", "rollout", 5)
    assert flaky["error_message"] == "act | failed" and flaky["seeds"] == 1
    assert math.isnan(flaky["J_sum"])
    assert (unmade["error_type"], unmade["error_stage"], unmade["error_seed"]) == (
        "ValueError", "construction", None)
    assert unmade["error_message"] == "no policy for you" and unmade["seeds"] == 0
    assert zero["seeds"] == 3 and "error_type" not in zero
    assert [e["seed"] for e in table.episodes if e["policy"] == "flaky"] == [4]
    assert table.errors == [flaky, unmade]
    # every format carries the error rows
    md = format_markdown(table)
    assert "act \\| failed" in md and len(md.strip().splitlines()) == 2 + 3
    paths = write_tables(table, tmp_path, stem="t")
    back = read_table(paths["json"])
    assert back.rows[0]["error_seed"] == 5 and math.isnan(back.rows[0]["J_sum"])
    parsed = list(csv.DictReader(io.StringIO(format_csv(table))))
    assert parsed[1]["error_stage"] == "construction" and parsed[2]["error_type"] == ""


def test_nash_conv_failure_keeps_the_metrics(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.analysis import evaluation

    def fail(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise ArithmeticError("best response diverged")

    monkeypatch.setattr(evaluation, "nash_conv_summary", fail)
    cfg = make_config("paper_random")
    row = evaluate(["zero"], [cfg], seeds=[0]).rows[0]
    assert math.isfinite(row["J_sum"]) and math.isnan(row["nash_conv"])
    assert (row["error_type"], row["error_stage"]) == ("ArithmeticError", "nash_conv")


def test_ctrl_c_is_not_an_error_row() -> None:
    cfg = make_config("paper_random")
    with pytest.raises(KeyboardInterrupt):
        evaluate([("flaky", _FailsOnSecondEpisode(KeyboardInterrupt()))], [cfg], seeds=[0, 1],
                 nashconv=False)


def test_no_seeds_for_a_random_scenario_is_an_argument_error() -> None:
    with pytest.raises(ValueError, match="seeds is empty, but scenario 'paper_random'"):
        evaluate(["zero"], ["paper_random"], seeds=[], nashconv=False)
    # a fixed initial state needs no seed
    assert evaluate(["zero"], [paper_example(dt=0.1)], seeds=[], nashconv=False).rows
