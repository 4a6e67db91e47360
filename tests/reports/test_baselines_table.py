"""platoon_env.reports.baselines_table (the tables of docs/baselines.md): one small table on the
paper example at dt = 0.1, the exact discrete Nash has NashConv 0 under its own PI."""

from __future__ import annotations

import math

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
