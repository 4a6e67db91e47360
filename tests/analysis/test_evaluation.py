"""Evaluation: metrics and tables of rollouts, against independent references."""

from __future__ import annotations

import csv
import io
import json
import math
import time
from typing import Any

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
from platoon_env.baselines import make_baseline  # noqa: E402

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


# ------------------------------------------------ aggregates against a hand aggregation
# Scenarios where the leader moves, with random initial states (so the seeds' episodes
# differ), a coarse grid and a tight input bound (so some inputs are clipped and some
# episodes collide); 4 seeds for 4 followers, so that a mean over the wrong axis keeps
# its shape and only its values can give it away.
_MOVING = ("leader_braking", "stop_and_go")
_AGG_SEEDS = [5, 0, 9, 2]
_AGG_POLICIES = ["zero", "linear", "nash_discrete"]


def _moving(name: str) -> PlatoonConfig:
    return make_config(name, dt=0.5, init_noise=(1.5, 1.0, 0.5), u_max=2.0)


def _hand_metrics(cfg: PlatoonConfig, r) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """An episode's metrics from the rollout's raw arrays, vehicle by vehicle."""
    n, d, safe = cfg.n_followers, np.atleast_1d(cfg.spacing), np.atleast_1d(cfg.safe_distance)
    x, u = r.x, r.u  # (K+1, N+1, 3), (K, N+1), leader first
    gap = [x[:, i - 1, 0] - x[:, i, 0] for i in range(1, n + 1)]  # N arrays (K+1,)
    hit = [bool((gap[i] < safe[i]).any()) for i in range(n)]
    energy = 0.0
    for i in range(1, n + 1):  # the followers' inputs only: the leader's are given
        for k in range(u.shape[0]):
            energy += cfg.dt * u[k, i] ** 2
    first = max(abs(g) for g in gap[0] - d[0])
    last = max(abs(g) for g in gap[-1] - d[-1])
    return {
        "J_sum": float(sum(r.pi)), "J_mean": float(sum(r.pi) / n),
        "collision": float(any(hit)), "collided_vehicles": float(sum(hit)),
        "min_gap": float(min(g.min() for g in gap)),
        "terminal_spacing_error": float(max(abs(gap[i][-1] - d[i]) for i in range(n))),
        "terminal_velocity_error": float(max(abs(x[-1, i - 1, 1] - x[-1, i, 1])
                                             for i in range(1, n + 1))),
        "control_energy": float(energy),
        "string_stability": float(last / first),
        "clipped_steps": float(r.clipped.sum()),
    }


@pytest.fixture(scope="module")
def moving_table():  # type: ignore[no-untyped-def]
    return evaluate(_AGG_POLICIES, [_moving(s) for s in _MOVING], _AGG_SEEDS, nashconv=True)


def test_every_aggregate_is_the_hand_aggregation_of_differing_episodes(
        moving_table) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.zoo.specs import make_policy

    table = moving_table
    assert len(table.rows) == len(_MOVING) * len(_AGG_POLICIES)
    varied: set[str] = set()
    for sname in _MOVING:
        cfg = _moving(sname)
        for spec in _AGG_POLICIES:
            row = table.row(spec, sname)
            assert row["seeds"] == len(_AGG_SEEDS) and not row.get("error_type")
            rolls = [rollout(cfg, make_policy(spec, cfg), s) for s in _AGG_SEEDS]
            hand = [_hand_metrics(cfg, r) for r in rolls]
            J = np.array([r.pi for r in rolls])  # (S, N)
            for i in range(cfg.n_followers):
                assert row[f"J_{i + 1}"] == pytest.approx(np.mean(J[:, i]), rel=1e-12)
            for c in METRIC_COLUMNS:
                vals = np.array([h[c] for h in hand])
                want = vals.min() if c == "min_gap" else vals.mean()
                assert row[c] == pytest.approx(want, rel=1e-9, abs=1e-12), (sname, spec, c)
                if np.ptp(vals) > 1e-9 * max(1.0, np.abs(vals).max()):
                    varied.add(c)
            sums = J.sum(axis=1)
            assert row["J_sum_std"] == pytest.approx(
                np.sqrt(np.mean((sums - sums.mean()) ** 2)), rel=1e-9)
            # the episodes behind the row, seed by seed
            eps = [e for e in table.episodes if (e["policy"], e["scenario"]) == (spec, sname)]
            assert [e["seed"] for e in eps] == _AGG_SEEDS
            for e, h, r in zip(eps, hand, rolls, strict=True):
                assert e["J"] == pytest.approx(r.pi.tolist(), rel=1e-12)
                for c in METRIC_COLUMNS:
                    assert e[c] == pytest.approx(h[c], rel=1e-9, abs=1e-12), (spec, c)
    # every column was checked on seeds whose values differ (no all-equal aggregate)
    assert varied == set(METRIC_COLUMNS)
    zero = table.row("zero", "leader_braking")
    assert zero["control_energy"] == 0.0  # though the leader brakes: followers' inputs only
    assert 0 < table.row("nash_discrete", "leader_braking")["collision"] < 1


def test_nash_conv_columns_are_the_means_of_the_per_seed_values(
        moving_table) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.analysis.nashconv import nash_conv
    from platoon_env.zoo.specs import make_policy

    spread = []
    for sname in _MOVING:
        cfg = _moving(sname)
        for spec in _AGG_POLICIES:
            row = moving_table.row(spec, sname)
            gains = []
            for s in _AGG_SEEDS:  # one seed at a time
                res = nash_conv(cfg, make_policy(spec, cfg), seeds=[s])
                gains.append(res.pi_policy[0] - res.pi_br[0])  # (N,)
            G = np.array(gains)  # (S, N)
            nc = G.sum(axis=1)  # (S,)
            assert row["nash_conv"] == pytest.approx(nc.mean(), rel=1e-7, abs=1e-8)
            for i in range(cfg.n_followers):
                assert row[f"nash_conv_{i + 1}"] == pytest.approx(G[:, i].mean(), rel=1e-7,
                                                                  abs=1e-8), (spec, i)
            spread.append(np.ptp(G, axis=0).max())
    assert max(spread) > 1.0  # the seeds' gains differ


# ------------------------------------------------ written against the mutation survivors
def test_parse_seeds_forms_and_errors() -> None:
    from platoon_env.analysis.evaluation import parse_seeds

    assert parse_seeds(" 3:6 ") == [3, 4, 5] and parse_seeds("-2:1") == [-2, -1, 0]
    assert parse_seeds(" 7, 2,9 ") == [7, 2, 9] and parse_seeds("5,") == [5]
    assert parse_seeds("3") == [0, 1, 2]
    for bad in ("1:3:5", "a:b", "1,x", "two", ""):
        with pytest.raises(ValueError, match=r"^invalid seeds .*: expected 'A:B' \(range\)"):
            parse_seeds(bad)
    with pytest.raises(ValueError, match=r"^no seeds in '10:5' \(A:B needs B > A\)$"):
        parse_seeds("10:5")
    with pytest.raises(ValueError, match=r"^no seeds in '0'$"):
        parse_seeds("0")


def _synthetic(y1: float, yN: float) -> Any:
    """A 2-step Rollout of N = 2 followers whose spacing errors are y1 (follower 1) and
    yN (follower 2) at every sample."""
    from platoon_env.analysis.rollout import Rollout

    cfg = make_config("paper_example", n_followers=2, dt=0.5, horizon=1.0)
    d = np.atleast_1d(cfg.spacing) * np.ones(2)
    x = np.zeros((3, 3, 3))
    x[:, 1, 0] = -d[0] - y1
    x[:, 2, 0] = x[:, 1, 0] - d[1] - yN
    z = np.zeros(2)
    return Rollout(cfg, "p", None, np.array([0.0, 0.5, 1.0]), x, np.zeros((2, 3)), z,
                   {"effort": z, "terminal": z, "collision_cost": z, "penalty": z},
                   np.full(2, 5.0), np.zeros(2, dtype=bool), np.zeros((2, 2), dtype=bool))


def test_string_stability_of_degenerate_episodes() -> None:
    """max|y_N| / max|y_1|; 0 where both are 0, inf where only the first is 0; the ratio
    itself for a first error between 0 and 1."""
    assert episode_metrics(_synthetic(0.0, 0.0))["string_stability"] == 0.0
    assert episode_metrics(_synthetic(0.0, 0.3))["string_stability"] == math.inf
    assert episode_metrics(_synthetic(0.5, 0.2))["string_stability"] == pytest.approx(0.4)
    assert episode_metrics(_synthetic(0.5, 0.0))["string_stability"] == 0.0


class _ActOnly:
    def act(self, obs: Any) -> Any:
        return {a: np.zeros(1) for a in obs}


def _still(config: PlatoonConfig) -> Any:
    from platoon_env.analysis.rollout import FunctionPolicy

    return FunctionPolicy(lambda obs: {a: np.zeros(1) for a in obs})


class _Nameless:
    def reset(self, env: Any) -> None:
        pass

    def act(self, obs: Any) -> Any:
        return {a: np.zeros(1) for a in obs}


def test_what_the_analysis_evaluate_takes_and_how_it_labels() -> None:
    """Policies and factories only, refused before any rollout with the entry's index
    (and a hint for a name); labels from the name, the factory's __name__ or 'policy'."""
    from platoon_env.analysis import evaluation as ev

    cfg = paper_example(dt=0.5)
    with pytest.raises(TypeError, match=r"^policies\[1\] = 'zero' is neither a policy "
                                        r".*config -> policy \(a name: platoon_env.zoo"):
        ev.evaluate([_still, "zero"], [cfg], nashconv=False)
    for bad in (_ActOnly(), 3):
        with pytest.raises(TypeError, match=r"^policies\[0\] = .* nor a factory config -> "
                                            r"policy$"):
            ev.evaluate([bad], [cfg], nashconv=False)
    table = ev.evaluate([_still, _Nameless()], [cfg], nashconv=False)
    assert [r["policy"] for r in table.rows] == ["_still", "policy"]
    with pytest.raises(KeyError, match="no row for policy 'x', scenario 'y'"):
        table.row("x", "y")
    # the scenario's config and seeds are in the meta data (one seed, None, when fixed)
    assert table.meta["scenarios"] == {cfg.name: {"config": cfg.to_dict(), "seeds": [None]}}


def test_rollouts_progress_and_timing(capsys) -> None:  # type: ignore[no-untyped-def]
    """``rollouts`` receives every episode under the row's label (on an error: those that
    ran); progress prints each row's line, and only when asked; eval_time_s is the
    row's wall time."""
    from platoon_env.analysis import evaluation as ev

    cfg = make_config("paper_random", dt=0.5)
    kept: dict[tuple[str, str], list[Any]] = {}
    t0 = time.perf_counter()
    table = ev.evaluate([("label", _Nameless()),
                         ("flaky", _FailsOnSecondEpisode(RuntimeError("x")))],
                        [cfg], seeds=[2, 3], nashconv=False, rollouts=kept)
    elapsed = time.perf_counter() - t0
    assert capsys.readouterr().out == ""
    assert sorted(kept) == [("flaky", cfg.name), ("label", cfg.name)]
    assert [r.seed for r in kept[("label", cfg.name)]] == [2, 3]
    assert [r.policy for r in kept[("label", cfg.name)]] == ["label", "label"]
    assert [r.seed for r in kept[("flaky", cfg.name)]] == [2]
    eps = [e for e in table.episodes if e["policy"] == "label"]
    assert [e["J"] for e in eps] == [r.pi.tolist() for r in kept[("label", cfg.name)]]
    assert all(0 < r["eval_time_s"] <= elapsed for r in table.rows)
    flaky = table.row("flaky")
    assert (flaky["policy"], flaky["scenario"]) == ("flaky", cfg.name)

    table = ev.evaluate([("label", _Nameless())], [cfg], seeds=[2], nashconv=False,
                        progress=True)
    assert capsys.readouterr().out == ev._progress_line(table.rows[0]) + "\n"


def test_progress_lines() -> None:
    from platoon_env.analysis.evaluation import _progress_line

    ok = {"scenario": "s", "policy": "p", "J_sum": 1.23456, "nash_conv": 0.5,
          "eval_time_s": 2.04}
    head = f"  {'s':>16s}  {'p':<28s}"
    assert _progress_line(ok) == f"{head} J_sum = 1.2346  NashConv = 0.5  (2.0 s)"
    err = {**ok, "error_type": "E", "error_message": "m", "error_stage": "rollout",
           "error_seed": 4}
    assert _progress_line(err) == f"{head} ERROR in rollout, seed 4: E: m  (2.0 s)"
    err["error_stage"], err["error_seed"] = "construction", None
    assert _progress_line(err) == f"{head} ERROR in construction: E: m  (2.0 s)"
    err["error_stage"] = "nash_conv"
    assert _progress_line(err) == (f"{head} J_sum = 1.2346  NashConv = 0.5  (2.0 s)  "
                                   "[NashConv failed: E: m]")


class _Raises:
    name = "raises"

    def __init__(self, exc: Exception) -> None:
        self.exc = exc

    def reset(self, env: Any) -> None:
        raise self.exc

    def act(self, obs: Any) -> Any:
        return {}


def test_error_and_no_nash_conv_rows() -> None:
    """An error row: NaN J_1..J_N, metrics and J_sum_std, and the message's first line cut
    to 300 characters (an empty message kept empty); without NashConv its columns are
    NaN, one per follower."""
    from platoon_env.analysis import evaluation as ev

    cfg = paper_example(dt=0.5)
    n = cfg.n_followers
    long = "x" * 301
    table = ev.evaluate([("empty", _Raises(RuntimeError())),
                         ("at300", _Raises(RuntimeError("y" * 300 + "\nsecond line"))),
                         ("long", _Raises(RuntimeError(long))), ("ok", _Nameless())],
                        [cfg], nashconv=False)
    empty, at300, cut, ok = table.rows
    assert empty["error_message"] == "" and at300["error_message"] == "y" * 300
    assert cut["error_message"] == "x" * 297 + "..."
    nan_keys = [f"J_{i}" for i in range(1, n + 1)] + [*METRIC_COLUMNS, "J_sum_std"]
    for row in (empty, ok):
        keys = [k for k in row if k.startswith(("J_", "nash_conv"))]
        assert [k for k in keys if k.startswith("nash_conv")] == (
            ["nash_conv"] + [f"nash_conv_{i}" for i in range(1, n + 1)])
        assert all(math.isnan(row[k]) for k in keys if k.startswith("nash_conv"))
    assert [k for k in empty if k.startswith("J_")] == [f"J_{i}" for i in range(1, n + 1)] + [
        "J_sum", "J_mean", "J_sum_std"]
    assert all(math.isnan(empty[k]) for k in nan_keys)


def test_nash_conv_reuses_the_episodes_and_names_its_method() -> None:
    """On a scenario that is its own game config, NashConv reuses the table's episodes
    (the policy is reset once per seed, not twice); the method column says exact or
    numerical."""
    from platoon_env.analysis import evaluation as ev
    from platoon_env.analysis.rollout import FunctionPolicy

    resets: list[int] = []

    class Count(FunctionPolicy):
        def reset(self, env: Any) -> None:
            resets.append(1)

    still = Count(lambda obs: {a: np.zeros(1) for a in obs}, "still")
    row = ev.evaluate([still], [make_config("paper_random", dt=0.5)], seeds=[0, 1]).rows[0]
    assert len(resets) == 2 and row["nash_conv_method"] == "closed-form LQ (exact)"
    row = ev.evaluate([still], [paper_example(dt=0.5, collision_avoidance="terminal")]).rows[0]
    assert row["nash_conv_method"].endswith(" (numerical)") and not row.get("error_type")


def test_formats_of_the_table(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """_fmt's number formats, Markdown columns (given, or every column but the skipped
    and per-vehicle NashConv ones; a missing value as '-'), CSV lines ending in \\n, JSON
    of numpy scalars, indented one space, written into a new nested folder and read back
    whole."""
    from platoon_env.analysis import evaluation as ev

    assert [ev._fmt(v) for v in (0.0, 1.0, 1.5, -2.25, 12345.0, 0.12345, 2e-4, math.nan,
                                 None, 3, "a")] == [
        "0", "1", "1.5", "-2.25", "1.23e+04", "0.1235", "0.0002", "-", "-", "3", "a"]
    table = ev.EvaluationTable(
        rows=[{"policy": "p", "scenario": "s", "J_1": 1.0, "J_mean": 2.0, "nash_conv": 0.5,
               "nash_conv_1": 0.25, "eval_time_s": 1.0, "note": None},
              {"policy": "q", "scenario": "s", "J_1": np.float64(3.0), "extra": 7}],
        episodes=[{"policy": "p", "seed": 1, "J": [1.0]}],
        meta={"seeds": [np.int64(1)], "x": np.float64(math.nan), "y": np.float32(0.5)})
    md = ev.format_markdown(table).splitlines()
    assert md[0] == "| policy | scenario | J_1 | nash_conv | note | extra |"
    assert md[2] == "| p | s | 1 | 0.5 | - | - |" and md[3] == "| q | s | 3 | - | - | 7 |"
    assert ev.format_markdown(table, ["J_mean", "policy"]).splitlines()[2] == "| 2 | p |"
    text = ev.format_csv(table)
    assert "\r" not in text and text.splitlines()[1] == "p,s,1.0,2.0,0.5,0.25,1.0,,"
    paths = ev.write_tables(table, tmp_path / "a" / "b", stem="t")
    raw = paths["json"].read_text()
    assert raw == json.dumps(ev._json_safe(table.to_dict()), indent=1)
    assert '\n "rows": [' in raw
    data = json.loads(raw)
    assert data["meta"] == {"seeds": [1], "x": None, "y": 0.5}
    back = ev.read_table(paths["json"])
    assert back.episodes == [{"policy": "p", "seed": 1, "J": [1.0]}]
    assert back.meta == data["meta"] and back.rows[1]["extra"] == 7
    assert math.isnan(back.rows[0]["note"])


def test_nash_conv_summary_is_nash_conv_over_the_seeds() -> None:
    from platoon_env.analysis.evaluation import nash_conv_summary
    from platoon_env.analysis.nashconv import nash_conv

    cfg = make_config("paper_random", dt=0.5)
    policy = make_baseline("linear", cfg)
    got = nash_conv_summary(cfg, policy, [0, 3])
    ref = nash_conv(cfg, policy, seeds=[0, 3])
    assert got["per_seed"] == ref.nash_conv.tolist() and len(set(got["per_seed"])) == 2
    assert got["nash_conv"] == float(ref.mean) and got["gains"] == ref.gains.mean(axis=0).tolist()
    assert got["relative"] == float(np.mean(ref.relative))
    assert (got["numerical"], got["method"]) == (False, str(ref.method)) and got["seconds"] > 0


def _warned_at_the_caller(filename: str) -> bool:
    """A warning's stacklevel points at the caller of the API (this file), not at the
    package or pytest; under mutmut every package function is called through its
    trampoline, which then takes the caller's place."""
    return filename == __file__ or filename.endswith("mutmut/mutation/trampoline.py")


def test_keep_rollouts_is_deprecated_and_ignored() -> None:
    """evaluate's keep_rollouts= warns (naming it, at the caller) and changes nothing:
    only a rollouts dict receives the episodes."""
    import warnings

    from platoon_env.analysis.evaluation import evaluate as evaluate_policies
    cfg = paper_example(dt=0.5)
    zero = [("zero", lambda c: make_baseline("zero", c))]
    plain = evaluate_policies(zero, [cfg], nashconv=False)
    for keep in (True, False):
        rolls: dict[tuple[str, str], Any] = {}
        with pytest.warns(DeprecationWarning, match=r"evaluate\(keep_rollouts=\.\.\.\) is "
                                                    "deprecated and ignored") as caught:
            table = evaluate_policies(zero, [cfg], nashconv=False, keep_rollouts=keep,
                                      rollouts=rolls)
        assert len(caught) == 1 and _warned_at_the_caller(caught[0].filename), \
            caught[0].filename
        assert [{k: v for k, v in r.items() if k != "eval_time_s"} for r in table.rows] == \
            [{k: v for k, v in r.items() if k != "eval_time_s"} for r in plain.rows]
        assert [len(v) for v in rolls.values()] == [1]
        assert table.errors == [] and math.isfinite(table.rows[0]["J_sum"])
        with pytest.warns(DeprecationWarning):
            evaluate_policies(zero, [cfg], nashconv=False, keep_rollouts=keep)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        evaluate_policies(zero, [cfg], nashconv=False)


def test_noisy_information_is_evaluated_on_every_seed_and_reproducibly() -> None:
    """Sensor noise or packet loss makes the episodes random even from a fixed start:
    such a scenario runs on every seed given (not once with seed None, whose noise would
    come from fresh entropy), and the same seeds give the same row."""
    from platoon_env.analysis.evaluation import evaluate
    from platoon_env.analysis.rollout import FunctionPolicy

    cfg = make_config("leader_braking_realistic")
    assert cfg.random_episodes and not cfg.random_init
    assert not make_config("leader_braking").random_episodes
    assert not make_config("leader_braking", v2v_delay=1).random_episodes
    pol = FunctionPolicy(lambda obs: {a: 0.2 * o[3:4] for a, o in obs.items()}, "p")
    a, b = (evaluate([pol], [cfg], [1, 2, 3], nashconv=False).rows[0] for _ in range(2))
    assert a["seeds"] == 3 and a["J_sum"] == b["J_sum"]
    single = [evaluate([pol], [cfg], [s], nashconv=False).rows[0]["J_sum"] for s in (1, 2, 3)]
    assert a["J_sum"] == pytest.approx(np.mean(single), rel=1e-12)
    assert len(set(single)) > 1
