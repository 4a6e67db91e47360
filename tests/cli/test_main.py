"""The command line: ``platoon-env evaluate`` / ``scripts/evaluate.py``, ``platoon-env
reproduce``: bad arguments are one usage line naming the argument (exit 2), Ctrl-C is
one line and exit 130, a policy that raises is an error row (exit 1 only with
``--strict``), and an interrupted reproduce leaves its folder as it was."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from platoon_env.cli import main as cli
from platoon_env.cli.args import parse_seeds

pytest.importorskip("baselines")

FAST_EVAL = ["--policies", "zero", "--seeds", "1", "--no-nashconv"]
FAST_REPRODUCE = ["--n-random", "1", "--dt", "0.1", "--quiet", "--no-nashconv", "--no-rl"]


def test_command_line(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("matplotlib")
    from platoon_env.cli.evaluate import evaluate_main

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


# ---------------------------------------------------------------------- seeds
def test_parse_seeds() -> None:
    assert parse_seeds("3:6") == [3, 4, 5]
    assert parse_seeds(" 7, 2,9 ") == [7, 2, 9]
    assert parse_seeds("3") == [0, 1, 2]
    for bad, match in (("5:a", "invalid seeds '5:a'"), ("x", "invalid"),
                       ("10:5", "no seeds in '10:5'"), ("0", "no seeds")):
        with pytest.raises(ValueError, match=match):
            parse_seeds(bad)


def test_the_train_cli_uses_the_same_seed_parser() -> None:
    from platoon_env.cli import train as rl_cli

    assert rl_cli.parse_seeds is parse_seeds


# ---------------------------------------------------------------------- bad arguments
def _usage_error(argv: list[str], capsys) -> str:  # type: ignore[no-untyped-def]
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("usage: platoon-env")
    return err[-1]


@pytest.mark.parametrize(("argv", "message"), [
    (["--policies", "no_such_policy"], "argument --policies: unknown policy 'no_such_policy'"),
    (["--scenarios", "atlantis"], "argument --scenarios: unknown scenario 'atlantis'"),
    (["--seeds", "5:a"], "argument --seeds: invalid seeds '5:a'"),
    (["--seeds", "10:5"], "argument --seeds: no seeds in '10:5'"),
    (["--policies", "runs/none/model.zip"],
     "argument --policies: model file not found: 'runs/none/model.zip'"),
])
def test_evaluate_usage_errors(argv, message, capsys) -> None:  # type: ignore[no-untyped-def]
    line = _usage_error(["evaluate", *argv], capsys)
    assert line.startswith("platoon-env evaluate: error: " + message), line


@pytest.mark.parametrize("command", ["evaluate", "reproduce"])
def test_out_naming_a_file(command, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "a_file"
    f.write_text("keep")
    line = _usage_error([command, "--out", str(f)], capsys)
    assert line == (f"platoon-env {command}: error: argument --out: '{f}' exists and is "
                    "not a folder")
    assert f.read_text() == "keep"


@pytest.mark.parametrize(("argv", "message"), [
    (["--n-random", "-1"], "argument --n-random: expected an integer >= 0, got -1"),
    (["--n-random", "two"], "argument --n-random: expected an integer >= 0, got 'two'"),
    (["--dt", "0"], "argument --dt: invalid dt '0'"),
])
def test_reproduce_usage_errors(argv, message, capsys) -> None:  # type: ignore[no-untyped-def]
    line = _usage_error(["reproduce", *argv], capsys)
    assert line.startswith("platoon-env reproduce: error: " + message), line


# ---------------------------------------------------------------------- policies that raise
def _zero_raises(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.zoo import specs as policies

    real = policies.make_policy

    def make_policy(spec, config):  # type: ignore[no-untyped-def]
        if spec == "zero":
            raise RuntimeError("zero is broken today")
        return real(spec, config)

    monkeypatch.setattr(policies, "make_policy", make_policy)


@pytest.mark.parametrize("strict", [False, True])
def test_evaluate_keeps_going(strict, tmp_path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    _zero_raises(monkeypatch)
    argv = ["evaluate", "--policies", "zero", "linear", "--seeds", "2", "--no-nashconv",
            "--out", str(tmp_path)] + (["--strict"] if strict else [])
    assert cli.main(argv) == (1 if strict else 0)
    err = capsys.readouterr().err
    assert ("error: zero on paper_random (construction): RuntimeError: zero is broken "
            "today") in err
    rows = json.loads((tmp_path / "evaluation.json").read_text())["rows"]
    assert [r["policy"] for r in rows] == ["zero", "linear"]
    assert rows[0]["error_type"] == "RuntimeError" and rows[0]["J_sum"] is None
    assert rows[1]["J_sum"] > 0


# ---------------------------------------------------------------------- Ctrl-C
def _interrupt(*args, **kwargs):  # type: ignore[no-untyped-def]
    raise KeyboardInterrupt


def test_evaluate_ctrl_c(tmp_path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.cli import evaluate as evaluate_cli

    monkeypatch.setattr(evaluate_cli, "evaluate", _interrupt)
    with pytest.raises(SystemExit) as info:
        cli.main(["evaluate", *FAST_EVAL, "--out", str(tmp_path / "e")])
    assert info.value.code == 130
    assert capsys.readouterr().err == "platoon-env evaluate: interrupted\n"
    with pytest.raises(SystemExit) as info:
        evaluate_cli.evaluate_main([*FAST_EVAL, "--out", str(tmp_path / "e")])
    assert info.value.code == 130
    assert capsys.readouterr().err == "evaluate.py: interrupted\n"
    assert not (tmp_path / "e").exists()


@pytest.mark.slow
@pytest.mark.parametrize("existing", [False, True])
def test_reproduce_ctrl_c_leaves_out_as_it_was(existing, tmp_path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Interrupted after Fig. 2 and 3 are drawn: neither they nor a report.md appear."""
    pytest.importorskip("matplotlib")
    from platoon_env.reports import plots

    out = tmp_path / "out"
    if existing:
        out.mkdir()
        (out / "report.md").write_text("the previous report")
        (out / "keep.txt").write_text("a file of the user's")
    drawn: list[Path] = []
    real = plots.plot_rollout

    def plot_rollout(*args, **kwargs):  # type: ignore[no-untyped-def]
        drawn.append(real(*args, **kwargs))
        return drawn[-1]

    monkeypatch.setattr(plots, "plot_rollout", plot_rollout)
    monkeypatch.setattr(plots, "plot_collision_risk", _interrupt)
    with pytest.raises(SystemExit) as info:
        cli.main(["reproduce", "--out", str(out), *FAST_REPRODUCE])
    assert info.value.code == 130
    assert capsys.readouterr().err.splitlines()[-1] == "platoon-env reproduce: interrupted"
    assert len(drawn) >= 3  # the figures existed, in the staging folder
    assert sorted(p.name for p in tmp_path.iterdir()) == (["out"] if existing else [])
    if existing:
        assert sorted(p.name for p in out.iterdir()) == ["keep.txt", "report.md"]
        assert (out / "report.md").read_text() == "the previous report"
