"""platoon_env.reports.baselines_table (the tables of docs/baselines.md): one small table on the
paper example at dt = 0.1, the exact discrete Nash has NashConv 0 under its own PI."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

pytest.importorskip("baselines")

from platoon_env.core.scenarios import paper_example  # noqa: E402
from platoon_env.reports import baselines_table as br  # noqa: E402


def test_evaluate_baseline_figures() -> None:
    cfg = paper_example(dt=0.1)
    nash = br.evaluate_baseline(cfg, "nash_discrete_absolute")
    zero = br.evaluate_baseline(cfg, "zero")
    assert nash["pi"].shape == (cfg.n_followers,) and np.isfinite(nash["pi"]).all()
    assert set(nash["nc"]) == set(br.GAMES)
    # the exact equilibrium of the discretised game (its own PI: absolute, no CA)
    assert abs(nash["nc"][("absolute", "off")]) < 1e-8 * max(1.0, float(nash["pi"].sum()))
    assert zero["nc"][("absolute", "off")] > 1.0  # far from any equilibrium
    assert all(v >= -1e-9 for v in zero["nc"].values())  # a best response never loses
    assert zero["umax"] == 0.0 and zero["min_gap"].shape == (cfg.n_followers,)
    assert any(t is not None for t in zero["first_collision"])  # the paper example crashes


def test_table_is_markdown_with_one_row_per_baseline() -> None:
    text = br.table(paper_example(dt=0.1), names=["zero", "nash_discrete_absolute"])
    lines = text.splitlines()
    pis, ncs = lines[:4], lines[5:]
    assert lines[4] == ""
    assert pis[0].startswith("| baseline | J_1 | J_2 | J_3 | J_4 | sum J |")
    assert ncs[0].startswith("| baseline | max abs y_p(T) [m]")
    for block in (pis, ncs):
        assert [ln.split("|")[1].strip() for ln in block[2:]] == [
            "`zero`", "`nash_discrete_absolute`"]
        assert all(ln.count("|") == block[0].count("|") for ln in block)
    sum_j = float(pis[2].split("|")[6])
    assert math.isfinite(sum_j) and sum_j > 0


def test_main_prints_the_tables(capsys: pytest.CaptureFixture[str]) -> None:
    assert br.main(["--dt", "0.1", "--baselines", "zero,linear", "--no-discrepancies"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("paper_example(dt=0.1): effort=absolute")
    assert "| `linear` |" in out and "Published trajectory" not in out


def test_discrepancies_table() -> None:
    text = br.discrepancies(dts=(0.1,))
    rows = text.splitlines()[2:]
    assert [r.split("|")[1].strip() for r in rows] == [
        "`PaperNash`", "`PaperEstimatedNash`", "`PaperEstimatedNashTimeVarying`",
        "`PaperEstimatedNashTimeVarying`"]
    for r in rows:
        values = [float(c.split()[0]) for c in r.split("|")[4:-1]]
        assert all(math.isfinite(v) and v >= 0 for v in values)


# ------------------------------------------------ written against the mutation survivors
def test_fmt_switches_to_exponents_outside_1e_3_to_1e4() -> None:
    values = (0.0, 1.0, 0.5, -0.25, 1e-3, 9.99e-4, 2e-4, 9999.0, 1e4, 10000.5, -12345.0)
    assert [br._fmt(v) for v in values] == [
        "0", "1", "0.5", "-0.25", "0.001", "9.99e-04", "2.00e-04", "1e+04", "1.00e+04",
        "1.00e+04", "-1.23e+04"]


def _figures(name: str) -> dict[str, object]:
    n = 4
    return {"name": name, "pi": np.array([1.0, 2.5, 0.0012, 12345.0]),
            "first_collision": [None, 1.234, None, 0.5],
            "min_gap": np.array([1.0, 2.345, 3.0, -0.5]),
            "yT": np.array([[0.5, -2.0, 0.0], [-1.5, 0.25, 0.0], [0.0, 0.0, 0.0],
                            [1.0, 1.0, 0.0]]),
            "umax": 3.0, "nc": {g: float(k + 1) / 10 for k, g in enumerate(br.GAMES)},
            "seconds": 0.0, "n": n}


def test_table_rows_and_re_solve_periods(monkeypatch: pytest.MonkeyPatch) -> None:
    """table() with the figures stubbed: every baseline by default (NAMES, then the _cl
    variants of NAMES[2:]), each with its re-solve period (ca_resolve for terminal-CA
    names, 1 and 10 by default), and the rows written from the figures exactly."""
    calls: list[tuple[str, object]] = []

    def fake(cfg: object, name: str, resolve_every: object = "unset") -> dict[str, object]:
        calls.append((name, resolve_every))
        return _figures(name)

    monkeypatch.setattr(br, "evaluate_baseline", fake)
    cfg = paper_example(dt=0.1)
    text = br.table(cfg)
    names = [*br.NAMES, *(n + "_cl" for n in br.NAMES[2:])]
    assert [c[0] for c in calls] == names
    assert [c[1] for c in calls] == [10 if "terminal_ca" in n else 1 for n in names]
    calls.clear()
    br.table(cfg, resolve_every=3, ca_resolve=7, names=["zero", "nash_discrete_terminal_ca_cl"])
    assert calls == [("zero", 3), ("nash_discrete_terminal_ca_cl", 7)]
    lines = text.splitlines()
    assert lines[1] == "|---" * 9 + "|" and lines[2 + len(names) + 2] == "|---" * 7 + "|"
    assert lines[2] == ("| `zero` | 1 | 2.5 | 0.0012 | 1.23e+04 | 1.23e+04 | 2: 1.23, 4: 0.50 | "
                        "1.00 / 2.35 / 3.00 / -0.50 | 3 |")
    assert lines[2 + len(names) + 3] == "| `zero` | 1.5 | 2 | 0.1 | 0.2 | 0.3 | 0.4 |"
    none = _figures("x")
    none["first_collision"] = [None] * 4
    monkeypatch.setattr(br, "evaluate_baseline", lambda cfg, name, rev: none)
    assert "| none |" in br.table(cfg, names=["x"]).splitlines()[2]


def test_discrepancies_rows_are_the_hand_measured_ones() -> None:
    """Each row against the same measurement by hand (rollout's states, float64 actions):
    the controller, dt, u_max (50, and 1e4 for the time-varying one), the largest
    published-trajectory deviation and when, and those of the published errors and the
    corrected ones (at dt = 0.01 the float32 rounding of the actions would show there)."""
    from platoon_env.analysis.rollout import rollout
    from platoon_env.baselines import (
        PaperEstimatedNash,
        PaperEstimatedNashTimeVarying,
        PaperNash,
    )
    from platoon_env.core import game

    dts = (0.1, 0.01)
    lines = br.discrepancies(dts=dts).splitlines()
    assert lines[1] == "|---" * 7 + "|"
    rows = lines[2:]
    cases: list[tuple[Any, float, float]] = [
        (cls, dt, umax) for cls in (PaperNash, PaperEstimatedNash, PaperEstimatedNashTimeVarying)
        for dt in dts
        for umax in ((50.0, 1e4) if cls is PaperEstimatedNashTimeVarying else (50.0,))]
    assert len(rows) == len(cases) == 8
    for row, (cls, dt, umax) in zip(rows, cases, strict=True):
        cfg = paper_example(dt=dt, u_max=umax)
        pol = cls(cfg, precise=True)
        x = rollout(cfg, pol).x
        y = game.errors(x, cfg.spacing)
        dp = np.abs(pol.published_trajectory() - x).max(axis=(1, 2))
        want = (f"| `{cls.__name__}` | {dt} | {umax:g} | {dp.max():.4g} "
                f"({dp.argmax() * dt:.2f}) | "
                f"{np.abs(pol.published_error_trajectory() - y).max():.4g} | "
                f"{np.abs(pol.predicted_trajectory() - x).max():.3e} | "
                f"{np.abs(pol.corrected_error_trajectory() - y).max():.3e} |")
        assert row == want
        assert dp.argmax() > 0  # the deviation peaks after t = 0


def test_report_arguments_and_handler(monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    """The options' defaults, types and help; the handler hands them to table(), the
    names split at commas, prints the header, the discrepancies unless told not to, and
    the wall time."""
    import argparse

    p = br.add_baselines_report_arguments(argparse.ArgumentParser(prog="bt"))
    a = p.parse_args([])
    assert (a.dt, a.resolve_every, a.ca_resolve_every, a.baselines, a.no_discrepancies) == (
        0.01, 1, 10, None, False)
    a = p.parse_args(["--dt", "0.2", "--resolve-every", "3", "--ca-resolve-every", "4",
                      "--baselines", "zero, linear,,", "--no-discrepancies"])
    assert (a.dt, a.resolve_every, a.ca_resolve_every, a.no_discrepancies) == (
        0.2, 3, 4, True)
    assert type(a.resolve_every) is int and type(a.ca_resolve_every) is int
    helptext = " ".join(p.format_help().split())
    for h in ("--dt DT env step [s] (default 0.01)",
              "--resolve-every RESOLVE_EVERY re-solve period of the _cl variants (steps)",
              "--ca-resolve-every CA_RESOLVE_EVERY re-solve period of the numerical "
              "terminal-CA _cl variants",
              "--baselines NAME,... only these baselines (default: all, with their _cl "
              "variants)", "--no-discrepancies skip the published-formula table"):
        assert h in helptext, h

    calls: list[tuple[object, ...]] = []

    def fake_table(*args: object) -> str:
        calls.append(args)
        return "TABLE"

    monkeypatch.setattr(br, "table", fake_table)
    monkeypatch.setattr(br, "discrepancies", lambda: "DISCREPANCIES")
    assert br.run_baselines_report(a) == 0
    out = capsys.readouterr().out.splitlines()
    cfg = paper_example(dt=0.2)
    assert calls[0][1:] == (3, 4, ["zero", "linear"]) and calls[0][0] == cfg
    assert out[0] == (f"paper_example(dt=0.2): effort={cfg.effort}, collision_avoidance="
                      f"{cfg.collision_avoidance}, epsilon={cfg.epsilon}, u_max={cfg.u_max}; "
                      "_cl re-solve every 3 step(s), terminal-CA _cl every 4")
    assert out[1:4] == ["", "TABLE", ""] and out[4] in ("(0 s)", "(1 s)") and len(out) == 5
    a = p.parse_args(["--dt", "0.2"])
    assert br.run_baselines_report(a) == 0
    out = capsys.readouterr().out.splitlines()
    assert calls[1][1:] == (1, 10, None)
    assert out[2:] == ["TABLE", "", "Published trajectory formulas vs the env (paper "
                       "example):", "", "DISCREPANCIES", "", out[-1]]
    assert out[-1] in ("(0 s)", "(1 s)")


def test_main_help_names_the_program_and_the_module(
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        br.main(["--help"], prog="bt-prog")
    out = capsys.readouterr().out
    assert out.startswith("usage: bt-prog")
    assert " ".join(br.__doc__.split("\n\n")[0].split()) in " ".join(out.split())
    assert "env step [s]" in out


def test_evaluate_baseline_figures_against_a_hand_evaluation() -> None:
    """Every figure of evaluate_baseline against one rollout by hand: the seed-0 episode
    (on a scenario that draws its start), the first collision time per vehicle, the
    terminal errors x_{i-1} - x_i - d_i, the largest follower input, the NashConv of each
    game as nash_conv's, the re-solve period of a _cl variant, and the wall time."""
    import time

    from platoon_env.analysis.nashconv import nash_conv
    from platoon_env.analysis.rollout import rollout
    from platoon_env.baselines import make_baseline
    from platoon_env.core.scenarios import paper_random

    base = paper_example(dt=0.1)
    x0 = np.array(base.initial_state, dtype=float)
    x0[1:, 0] -= 10.0  # every follower 10 m further back: follower 1's input is the largest
    shifted = base.replace(initial_state=x0)
    for cfg, name in ((base, "zero"), (shifted, "linear")):
        t0 = time.perf_counter()
        f = br.evaluate_baseline(cfg, name)
        elapsed = time.perf_counter() - t0
        assert 0 < f["seconds"] <= elapsed
        r = rollout(cfg, make_baseline(name, cfg), seed=0)
        np.testing.assert_array_equal(f["pi"], r.pi)
        d, safe = np.atleast_1d(cfg.spacing) * np.ones(4), np.atleast_1d(cfg.safe_distance)
        gaps = r.x[:, :-1, 0] - r.x[:, 1:, 0]
        first = [next((k * cfg.dt for k in range(gaps.shape[0]) if gaps[k, i] < safe[i]), None)
                 for i in range(4)]
        assert f["first_collision"] == pytest.approx(first)
        np.testing.assert_array_equal(f["min_gap"], gaps.min(axis=0))
        yT = np.stack([r.x[-1, :-1, 0] - r.x[-1, 1:, 0] - d, r.x[-1, :-1, 1] - r.x[-1, 1:, 1],
                       r.x[-1, :-1, 2] - r.x[-1, 1:, 2]], axis=1)
        np.testing.assert_allclose(f["yT"], yT, rtol=1e-12, atol=1e-12)
        assert f["umax"] == max(abs(u) for u in r.u[:, 1:].ravel())
        for effort, ca in br.GAMES:
            g = cfg.replace(effort=effort, collision_avoidance=ca)
            ref = nash_conv(g, make_baseline(name, g), seeds=[0]).mean
            assert f["nc"][(effort, ca)] == pytest.approx(ref, rel=1e-6, abs=1e-9), (
                name, effort, ca)
    assert None in first and any(t is not None for t in br.evaluate_baseline(
        base, "zero")["first_collision"])
    assert np.argmax(np.abs(r.u[:, 1:]).max(axis=0)) == 0  # the largest input: follower 1
    ncs = br.evaluate_baseline(shifted, "linear")["nc"]
    assert len(set(ncs.values())) == len(br.GAMES)  # the four games' NashConv differ

    # a _cl variant re-solves every resolve_every steps (its default: every step)
    five = br.evaluate_baseline(base, "paper_nash_cl", resolve_every=5)["pi"]
    np.testing.assert_array_equal(five, rollout(base, make_baseline(
        "paper_nash_cl", base, resolve_every=5), seed=0).pi)
    assert not np.array_equal(five, br.evaluate_baseline(base, "paper_nash_cl", 1)["pi"])
    # seed 0 of a scenario that draws its initial state
    rnd = paper_random(dt=0.5)
    np.testing.assert_array_equal(br.evaluate_baseline(rnd, "zero")["pi"],
                                  rollout(rnd, make_baseline("zero", rnd), seed=0).pi)


def test_evaluate_baseline_refuses_an_env_pi_it_cannot_recompute(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The env's PI must equal game.performance_index's to 1e-12 relative: 1e-9 more is
    refused, naming the baseline."""
    exact = br._pi
    monkeypatch.setattr(br, "_pi", lambda *a: exact(*a) + 1e-9)
    with pytest.raises(RuntimeError, match="^linear: the env's PI .* differs from the "
                                           "recomputed"):
        br.evaluate_baseline(paper_example(dt=0.1), "linear")
