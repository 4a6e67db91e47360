"""End to end: the main job on reduced settings writes every figure and table, and the
numbers in its report are the evaluator's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from platoon_env import paper_example
from platoon_env.analysis import evaluation as ev
from platoon_env.analysis.rollout import rollout
from platoon_env.reports.reproduction import MAIN_POLICIES, reproduce, staged_folder

FIGURES = ("fig2_theorem1.png", "fig3_estimated_nash_tv.png", "fig3_published_curve.png",
           "fig4_collision_risk.png", "fig3_collision_nash_running.png")


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    out = tmp_path_factory.mktemp("reproduce")
    (out / "keep.txt").write_text("not the report's")  # a folder in use: files merge in
    return reproduce(out, n_random=2, dt=0.1, quiet=True)


@pytest.mark.slow
def test_every_figure_and_table_exists(job) -> None:  # type: ignore[no-untyped-def]
    out: Path = job.out
    for f in FIGURES:
        p = out / f
        assert p.exists() and p.stat().st_size > 10_000, f
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("paper_example", "paper_random"):
        for ext in ("md", "csv", "json"):
            assert (out / f"comparison_{name}.{ext}").exists()
    report = (out / "report.md").read_text()
    for c in job.claims:
        assert c.claim in report and c.verdict in report
    for f in FIGURES:
        assert f"]({f})" in report
    assert len(list((out / "rollouts").glob("*.png"))) >= len(MAIN_POLICIES)
    # written through a staging folder that is gone; the user's file stays
    assert (out / "keep.txt").read_text() == "not the report's"
    assert [p.name for p in out.parent.iterdir() if "partial" in p.name] == []


@pytest.mark.slow
def test_report_numbers_are_the_evaluators(job) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.baselines import make_baseline

    cfg = paper_example(dt=0.1)
    ref = rollout(cfg, make_baseline("paper_nash", cfg))
    numbers = json.loads((job.out / "numbers.json").read_text())
    np.testing.assert_allclose(numbers["theorem1"]["pi"], ref.pi, rtol=1e-12)
    np.testing.assert_allclose(numbers["theorem1"]["env_min_gap"], ref.min_gap, rtol=1e-12)
    rows = json.loads((job.out / "comparison_paper_example.json").read_text())["rows"]
    by = {(r["policy"], r["scenario"]): r for r in rows}
    assert set(MAIN_POLICIES) <= {p for p, _ in by}
    row = by[("paper_nash", "paper_example")]
    np.testing.assert_allclose(row["J_sum"], ref.pi.sum(), rtol=1e-12)
    for i in range(4):
        np.testing.assert_allclose(row[f"J_{i + 1}"], ref.pi[i], rtol=1e-12)
    # the table in the report shows the same rows
    md = (job.out / "report.md").read_text()
    assert ev.format_markdown(job.tables["paper_example"]) in md
    # the NashConv claim quotes the evaluator's NashConv
    assert f"{numbers['nashconv']['paper_nash_absolute']:.3g}" in md


def _files(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): p.read_text() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def test_staged_folder_appears_at_once(tmp_path: Path) -> None:
    out = tmp_path / "new"
    with staged_folder(out) as work:
        (work / "fig.png").write_text("figure")
        (work / "sub").mkdir()
        (work / "sub" / "a.png").write_text("a")
        (work / "report.md").write_text("report")
        assert not out.exists() and work.parent == tmp_path
    assert _files(out) == {"fig.png": "figure", "report.md": "report", "sub/a.png": "a"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new"]


def test_staged_folder_merges_into_a_folder_in_use(tmp_path: Path) -> None:
    out = tmp_path / "used"
    (out / "sub").mkdir(parents=True)
    (out / "report.md").write_text("old report")
    (out / "sub" / "a.png").write_text("old a")
    (out / "keep.txt").write_text("keep")
    with staged_folder(out) as work:
        (work / "sub").mkdir()
        (work / "sub" / "a.png").write_text("new a")
        (work / "report.md").write_text("new report")
        assert _files(out)["report.md"] == "old report"
    assert _files(out) == {"keep.txt": "keep", "report.md": "new report", "sub/a.png": "new a"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["used"]


@pytest.mark.parametrize("exc", [KeyboardInterrupt, RuntimeError])
def test_staged_folder_leaves_nothing_on_failure(exc: type[BaseException],
                                                 tmp_path: Path) -> None:
    out = tmp_path / "used"
    out.mkdir()
    (out / "report.md").write_text("old report")
    with pytest.raises(exc), staged_folder(out) as work:
        (work / "fig.png").write_text("figure")
        raise exc()
    assert _files(out) == {"report.md": "old report"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["used"]
    with pytest.raises(NotADirectoryError), staged_folder(out / "report.md"):
        pass


def _report_lines(folder: Path) -> list[str]:
    """report.md without its timing line (and with the folder's name neutral)."""
    text = (folder / "report.md").read_text().replace(str(folder), "OUT")
    return [line for line in text.splitlines() if not line.startswith("Generated by")]


@pytest.mark.slow
def test_workers_change_no_number(job, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The job in this process alone (workers=0) writes the numbers, report and tables
    that the default run with worker processes wrote."""
    serial = reproduce(tmp_path / "serial", n_random=2, dt=0.1, quiet=True, workers=0)
    assert (serial.out / "numbers.json").read_text() == (job.out / "numbers.json").read_text()
    assert _report_lines(serial.out) == _report_lines(job.out)
    for name in ("paper_example", "paper_random"):
        a, b = serial.tables[name], job.tables[name]
        drop = ("eval_time_s",)
        assert [{k: v for k, v in r.items() if k not in drop} for r in a.rows] == \
            [{k: v for k, v in r.items() if k not in drop} for r in b.rows]
        assert a.episodes == b.episodes
        assert a.meta["scenarios"] == b.meta["scenarios"] and a.meta["seeds"] == b.meta["seeds"]
    assert [p.relative_to(serial.out) for p in serial.figures] == \
        [p.relative_to(job.out) for p in job.figures]


@pytest.mark.slow
def test_ctrl_c_in_a_worker_leaves_out_as_it_was(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A KeyboardInterrupt in a worker process (here while it draws the PI bars of the
    comparison) ends the job with KeyboardInterrupt; the workers end and the previous
    results stay as they were."""
    from platoon_env.reports import plots

    def interrupt(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise KeyboardInterrupt

    monkeypatch.setattr(plots, "plot_pi_bars", interrupt)  # the forked workers see it
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("the previous report")
    with pytest.raises(KeyboardInterrupt):
        reproduce(out, n_random=0, dt=0.1, nashconv=False, quiet=True, workers=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in out.iterdir()) == ["report.md"]
    assert (out / "report.md").read_text() == "the previous report"
    import multiprocessing

    assert multiprocessing.active_children() == []
