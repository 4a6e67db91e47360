"""Evaluation: rollouts, metrics, tables and plots, against independent references."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest
import scipy.linalg

from platoon_env import game, make_config, paper_example
from platoon_env.env import PlatoonParallelEnv
from platoon_env.evaluation import (
    METRIC_COLUMNS,
    collision_risk_curves,
    episode_metrics,
    evaluate,
    format_csv,
    format_markdown,
    free_response_errors,
    make_policy,
    plot_collision_risk,
    plot_rollout,
    read_table,
    rollout,
    write_plots,
    write_tables,
)

pytest.importorskip("baselines")
from baselines import make_baseline  # noqa: E402

SEEDS = [3, 7, 11]
PNG = b"\x89PNG\r\n\x1a\n"


def _independent_pi(config, name: str, seed: int) -> np.ndarray:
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
        us.append(np.clip(a, -env._bound, env._bound) * scale)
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
    # free response: J_i = omega_i |e^{TA} y_i(0)|^2
    yT = free_response_errors(cfg, cfg.x0, [cfg.horizon])[0]
    np.testing.assert_allclose(m["J"], np.array(cfg.omega) * (yT ** 2).sum(axis=1), rtol=1e-9)
    np.testing.assert_allclose(r.x[-1], r.x[-1])
    y = r.y
    assert m["terminal_spacing_error"] == pytest.approx(np.abs(y[-1, :, 0]).max())
    assert m["string_stability"] == pytest.approx(
        np.abs(y[:, -1, 0]).max() / np.abs(y[:, 0, 0]).max())
    gaps = r.x[:, :-1, 0] - r.x[:, 1:, 0]
    assert m["min_gap"] == pytest.approx(gaps.min())
    assert m["collision"] == float((gaps < 1.0).any())
    assert m["collided_vehicles"] == float((gaps < 1.0).any(axis=0).sum())


def test_free_response_and_collision_risk() -> None:
    cfg = paper_example()
    t = np.array([0.0, 1.3, 10.0])
    tau = cfg.tau[0]
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -1 / tau]])
    y0 = game.errors(cfg.x0, cfg.spacing)
    ref = np.stack([y0 @ scipy.linalg.expm(A * s).T for s in t])
    np.testing.assert_allclose(free_response_errors(cfg, cfg.x0, t), ref, atol=1e-12)
    tt, f = collision_risk_curves(cfg, cfg.x0, t)
    np.testing.assert_allclose(
        f, game.collision_risk(ref, cfg.spacing, cfg.safe_distance, cfg.mu, cfg.epsilon))
    _, f_default = collision_risk_curves(cfg, cfg.x0)
    assert f_default.shape == (1001, 4) and np.all(f_default > 0)


def test_plots_are_pngs(tmp_path) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("matplotlib")
    cfg = paper_example(dt=0.1)
    policy = make_baseline("paper_nash", cfg)
    r = rollout(cfg, policy)
    p1 = plot_rollout(r, tmp_path / "fig2.png", predicted=policy.predicted_trajectory())
    p2 = plot_collision_risk(cfg, cfg.x0, tmp_path / "fig4.png", rollouts={"paper_nash": r})
    rolls: dict = {}
    table = evaluate(["zero", "paper_nash"], [cfg], seeds=[0], nashconv=False, rollouts=rolls)
    figs = write_plots(rolls, tmp_path / "plots", table)
    for p in [p1, p2, *figs]:
        assert p.read_bytes()[:8] == PNG
    assert len(figs) == 2 + 2


def test_make_policy_errors() -> None:
    cfg = make_config("paper_random")
    with pytest.raises(ValueError, match="unknown baseline"):
        make_policy("no_such_controller", cfg)
    with pytest.raises(TypeError):
        make_policy(42, cfg)
    with pytest.raises(FileNotFoundError):
        make_policy("/nonexistent/model.zip", cfg)


def test_command_line(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("matplotlib")
    from platoon_env.evaluation import evaluate_main

    rc = evaluate_main(["--policies", "zero", "nash_discrete", "--seeds", "2", "--out",
                        str(tmp_path), "--plots", "--plot-policies", "nash_discrete",
                        "--stem", "t"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "nash_discrete" in out and "| policy |" in out
    for ext in ("md", "csv", "json"):
        assert (tmp_path / f"t.{ext}").exists()
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))
    assert pngs == ["paper_random__collision_risk.png", "paper_random__nash_discrete.png",
                    "paper_random__pi.png"]
