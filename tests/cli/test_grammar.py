"""One grammar over the subcommands: ``--scenario`` / ``--set FIELD=VALUE`` / ``--config
FILE`` wherever a scenario is taken, one spelling of the progress, quiet, output and seed
options, renamed options that still work for one release (one warning line naming the
new one), and ``platoon-env --version``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from platoon_env.cli import main as cli

pytest.importorskip("baselines")

FAST_EVAL = ["--policies", "zero", "--seeds", "2", "--no-nashconv"]


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _options(p: argparse.ArgumentParser) -> set[str]:
    return {o for a in p._actions if a.help != argparse.SUPPRESS for o in a.option_strings}


def test_one_spelling_across_the_subcommands() -> None:
    subs = _subparsers()
    for name in ("train", "best-response", "evaluate"):  # the commands that take a scenario
        assert {"--scenario", "--set", "--config"} <= _options(subs[name]), name
    for name in ("reproduce", "train", "best-response", "evaluate"):
        assert {"--progress", "--no-progress", "--quiet", "--out"} <= _options(subs[name]), name
    for name in ("train", "best-response", "evaluate"):
        assert "--seeds" in _options(subs[name]), name
    for name in ("train", "best-response"):
        assert "--seed" in _options(subs[name]), name
    # the old spellings parse but are not advertised
    assert "--scenarios" not in _options(subs["evaluate"])
    assert "--eval-seeds" not in _options(subs["train"])


def test_version(capsys) -> None:  # type: ignore[no-untyped-def]
    from platoon_env._version import __version__

    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"platoon-env {__version__}"


# ---------------------------------------------------------------------- evaluate variants
def _meta(out: Path) -> dict:  # type: ignore[type-arg]
    return json.loads((out / "evaluation.json").read_text())["meta"]


def test_evaluate_on_a_set_variant(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "ev"
    assert cli.main(["evaluate", *FAST_EVAL, "--scenario", "paper_random", "--set", "tau=0.6",
                     "--out", str(out)]) == 0
    meta = _meta(out)
    assert list(meta["scenarios"]) == ["paper_random"]
    assert meta["scenarios"]["paper_random"]["config"]["tau"] == [0.6] * 4
    assert "tau=[0.6, 0.6, 0.6, 0.6]" in capsys.readouterr().out
    # the preset itself, as before: tau 0.5 and other metrics
    base = tmp_path / "base"
    assert cli.main(["evaluate", *FAST_EVAL, "--scenario", "paper_random",
                     "--out", str(base)]) == 0
    assert _meta(base)["scenarios"]["paper_random"]["config"]["tau"] == [0.5] * 4
    a = json.loads((out / "evaluation.json").read_text())["rows"][0]
    b = json.loads((base / "evaluation.json").read_text())["rows"][0]
    assert a["J_sum"] != b["J_sum"]


def test_evaluate_set_applies_to_each_scenario(tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "ev"
    assert cli.main(["evaluate", *FAST_EVAL, "--scenario", "paper_random", "--scenario",
                     "leader_braking", "--set", "tau=0.6", "--out", str(out)]) == 0
    scen = _meta(out)["scenarios"]
    assert list(scen) == ["paper_random", "leader_braking"]
    assert all(set(s["config"]["tau"]) == {0.6} for s in scen.values())


def test_evaluate_config_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    fields = tmp_path / "scenario.json"
    fields.write_text('{"tau": 0.6, "n_followers": 3}')
    out = tmp_path / "ev"
    assert cli.main(["evaluate", *FAST_EVAL, "--config", str(fields), "--out", str(out)]) == 0
    cfg = _meta(out)["scenarios"]["paper_random"]["config"]
    assert cfg["n_followers"] == 3 and cfg["tau"] == [0.6] * 3
    # a training run's train_config.json: its scenario and fields; --set over the file
    run = tmp_path / "train_config.json"
    run.write_text(json.dumps({"algo": "ppo", "scenario": "leader_braking",
                               "scenario_overrides": {"tau": 0.7, "n_followers": 3}}))
    out2 = tmp_path / "ev2"
    assert cli.main(["evaluate", *FAST_EVAL, "--config", str(run), "--set", "tau=0.4",
                     "--out", str(out2)]) == 0
    scen = _meta(out2)["scenarios"]
    assert list(scen) == ["leader_braking"]
    assert scen["leader_braking"]["config"]["tau"] == [0.4] * 3


@pytest.mark.parametrize(("argv", "message"), [
    (["--set", "tua=0.6"], "argument --set: 'tua' is not a scenario config field; did you "
                           "mean 'tau'"),
    (["--set", "dt=0"], "argument --set: "),
    (["--set", "tau"], "argument --set: expected KEY=VALUE"),
])
def test_evaluate_set_usage_errors(argv, message, capsys) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(SystemExit) as info:
        cli.main(["evaluate", *argv])
    assert info.value.code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("platoon-env evaluate: error: " + message), line


def test_evaluate_quiet(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert cli.main(["evaluate", *FAST_EVAL, "--quiet", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "evaluating" not in out and "took" not in out and "wrote" in out
    assert cli.main(["evaluate", *FAST_EVAL, "--no-progress", "--out", str(tmp_path)]) == 0
    assert "evaluating" in capsys.readouterr().out


# ---------------------------------------------------------------------- other commands
def test_best_response_takes_set_and_config(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.cli.train import validate_best_response

    f = tmp_path / "scenario.json"
    f.write_text('{"n_followers": 3}')
    args = cli.build_parser().parse_args(["best-response", "--config", str(f), "--set",
                                          "tau=0.6", "--vehicle", "3",
                                          "--out", str(tmp_path / "br")])
    assert validate_best_response(args) == ("paper_random", {"n_followers": 3, "tau": 0.6})
    args.vehicle = 4  # not a follower of the 3-vehicle variant
    with pytest.raises(cli.UsageError, match="argument --vehicle: 4 is not a follower"):
        validate_best_response(args)


def test_train_config_of_scenario_fields(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.cli.train import config_from_args

    f = tmp_path / "scenario.json"
    f.write_text('{"tau": 0.6}')
    args = cli.build_parser().parse_args(["train", "--config", str(f), "--set",
                                          "n_followers=3"])
    tc = config_from_args(args)
    assert tc.scenario_overrides == {"tau": 0.6, "n_followers": 3}


# ---------------------------------------------------------------------- renamed options
@pytest.mark.parametrize(("command", "old", "new", "values"), [
    ("evaluate", "--scenarios", "--scenario", ["paper_random", "leader_braking"]),
    ("train", "--eval-seeds", "--seeds", ["3:7"]),
])
def test_deprecated_alias_warns_once_and_does_the_same(command, old, new, values,  # type: ignore[no-untyped-def]
                                                       capsys) -> None:
    parse = cli.build_parser().parse_args
    expected = vars(parse([command, new, *values]))
    assert capsys.readouterr().err == ""
    got = vars(cli.build_parser().parse_args([command, old, *values, old, *values[:1]]))
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"platoon-env {command}: warning: {old} is deprecated, use {new} (the old "
                   "spelling goes in the next release)"]
    if command == "evaluate":  # repeated: the list grows, as with the new spelling
        assert got["scenarios"] == [*values, values[0]]
        got["scenarios"] = expected["scenarios"]
    assert got == expected


def test_deprecated_alias_through_main(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert cli.main(["evaluate", *FAST_EVAL, "--scenarios", "leader_braking",
                     "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert err.count("--scenarios is deprecated, use --scenario") == 1
    assert list(_meta(tmp_path)["scenarios"]) == ["leader_braking"]
