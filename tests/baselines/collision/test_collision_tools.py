"""Smoke tests of the report and benchmark modules behind scripts/collision_report.py
and scripts/bench_collision_solver.py (platoon_env.reports.collision / .bench)."""

from __future__ import annotations

import pytest

from platoon_env.bench import collision_solver as bench
from platoon_env.core.scenarios import SCENARIOS
from platoon_env.reports import collision as report


def test_bench_main_prints_a_row_per_case(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench.main(["--n", "4", "--dt", "0.2", "--efforts", "absolute",
                       "--repeats", "1"]) == 0
    rows = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| 4 |")]
    assert [r.split("|")[4].strip() for r in rows] == ["terminal", "running"]


def test_certificates_table_closing_in() -> None:
    """The quadratic Nash of closing_in collides (vehicle 1) and is certified."""
    table = report.certificates_table(SCENARIOS["closing_in"](dt=0.2), ["terminal"])
    first = table.splitlines()[2].split("|")
    assert first[1].strip() == "eq. cost" and first[3].strip() == "1"
    assert first[-2].strip() == "yes"
