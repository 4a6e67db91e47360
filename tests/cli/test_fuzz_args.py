"""Property-based fuzz of the command line's parsing and validation (docs/reliability.md):
for every subcommand, random option lists, values and paths, run through
``platoon-env --dry-run`` (:func:`platoon_env.cli.main.validate`: the arguments, the
output locations and the input files are checked, nothing is computed or written). Every
outcome is exit 0 (the command would start) or a usage error: exit status 2 with a last
stderr line ``<prog>: error: ...``, never a traceback or another exception."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from platoon_env.cli import main as cli  # noqa: E402

pytest.importorskip("baselines")

# argv cannot hold NUL bytes; surrogates are not valid command-line text either
TEXT = st.text(st.characters(blacklist_categories=["Cs"], blacklist_characters="\x00"),
               max_size=12)
NUMBER = st.one_of(st.integers(-10**6, 10**7).map(str),
                   st.floats(allow_nan=True, allow_infinity=True).map(repr),
                   st.sampled_from(["0", "-1", "1e400", "nan", "0x10", "1_000", " 3 ", ""]))
SEEDS = st.one_of(NUMBER, st.sampled_from(["0:5", "5:1", "1,2,3", "a:b", ":", "3:3", "1,,2"]),
                  TEXT)
NAMES = st.one_of(TEXT, st.sampled_from(
    ["zero", "nash_discrete", "paper_nash", "ppo_shipped", "all", "baselines", "paper_random",
     "leader_braking", "x.zip", "x.npz", "runs/none/model.zip", "ppo", "sac", "td3"]))
KV = st.one_of(st.tuples(TEXT, TEXT).map("=".join), st.sampled_from(
    ["tau=0.5", "tua=0.5", "tau=-1", "n_followers=0", "n_followers=3", "effort=\"relative\"",
     "dt=0", "u_max=1e9", "=1", "x", "topology=\"two_predecessor\"", "packet_loss=2",
     "n_epochs=5", "learning_rate=-1", "net_arch=[8]", "batch_size=\"a\""]))


def _paths(base: Path) -> st.SearchStrategy[str]:
    """Output and input locations: fresh ones, existing files and folders, places under
    a file, odd names."""
    return st.sampled_from([
        str(base / "new"), str(base / "a_file"), str(base / "a_file" / "under"),
        str(base / "a_dir"), str(base / "a_dir" / "report.md"), str(base / "bad.json"),
        str(base / "good.json"), str(base / "agent.zip"), str(base / "agent.zip"),
        str(base / "scenario.json"), str(base / "run_config.json"), str(base / "list.json"),
        str(base / "misspelt.json"),
        str(base / "agent.npz"), "", ".",
        "/", str(base / "a_dir") + "/",
    ]) | TEXT.map(lambda t: str(base / "fuzz" / t) if t else t)


OPTIONS: dict[str, dict[str, str]] = {
    "reproduce": {"--out": "path", "--n-random": "number", "--dt": "number",
                  "--no-nashconv": "flag", "--no-rl": "flag", "--quiet": "flag",
                  "--progress": "flag", "--no-progress": "flag"},
    "train": {"--algo": "name", "--scenario": "name", "--set": "kv", "--steps": "number",
              "--seed": "number", "--platoons": "number", "--action-bound": "number",
              "--residual": "name", "--residual-scale": "number", "--observation": "name",
              "--reward": "name", "--hp": "kv", "--policy-kw": "kv", "--lr-schedule": "name",
              "--eval-freq": "number", "--eval-seeds": "seeds", "--seeds": "seeds",
              "--checkpoint-freq": "number", "--threads": "number", "--config": "path",
              "--resume": "path", "--out": "path", "--no-progress": "flag", "--progress": "flag",
              "--quiet": "flag"},
    "best-response": {"--baseline": "name", "--vehicle": "number", "--scenario": "name",
                      "--steps": "number", "--seed": "number", "--seeds": "seeds",
                      "--observation": "name", "--residual-scale": "number", "--plain": "flag",
                      "--pool": "number", "--out": "path", "--no-progress": "flag",
                      "--set": "kv", "--config": "path", "--progress": "flag",
                      "--quiet": "flag"},
    "evaluate": {"--policies": "names", "--scenarios": "names", "--scenario": "names",
                 "--set": "kv", "--config": "path", "--seeds": "seeds",
                 "--no-nashconv": "flag", "--plots": "flag", "--plot-policies": "names",
                 "--out": "path", "--stem": "text", "--strict": "flag", "--quiet": "flag",
                 "--no-progress": "flag"},
    "export": {"model": "paths", "--out": "path", "--check": "number", "--tolerance": "number"},
    "bench": {"--quick": "flag", "--batch": "number", "--budget": "number",
              "--repeats": "number", "--json": "path", "--no-rss": "flag", "--strict": "flag"},
}


def _argv(command: str, base: Path) -> st.SearchStrategy[list[str]]:
    opts = OPTIONS[command]
    paths = _paths(base)
    values = {"path": paths, "number": NUMBER, "name": NAMES, "kv": KV, "seeds": SEEDS,
              "text": TEXT, "names": st.lists(NAMES, min_size=1, max_size=3),
              "paths": st.lists(paths, min_size=1, max_size=2)}

    def option(name: str) -> st.SearchStrategy[list[str]]:
        kind = opts[name]
        if kind == "flag":
            return st.just([name])
        v = values[kind]
        if name == "model":  # positional
            return v  # type: ignore[return-value]
        return v.map(lambda x: [name, *x] if isinstance(x, list) else [name, x])  # type: ignore[list-item]

    chosen = st.lists(st.sampled_from(sorted(opts)), max_size=5, unique=True)
    if command == "export":  # its one positional argument, nearly always given
        chosen = chosen.map(lambda names: ["model", *(n for n in names if n != "model")])
    return chosen.flatmap(lambda names: st.tuples(*(option(n) for n in names))).map(
        lambda parts: [command, *(a for p in parts for a in p)])


def _setup(base: Path) -> None:
    base.mkdir(parents=True, exist_ok=True)
    (base / "a_file").write_text("keep")
    (base / "a_dir" / "report.md").mkdir(parents=True, exist_ok=True)
    (base / "bad.json").write_text('{"algo": "pp')
    (base / "good.json").write_text('{"algo": "ppo"}')
    (base / "scenario.json").write_text('{"tau": 0.6, "n_followers": 3}')
    (base / "run_config.json").write_text(
        '{"train_config": {"scenario": "leader_braking", "scenario_overrides": {"tau": 0.7}}}')
    (base / "list.json").write_text('[1, 2]')
    (base / "misspelt.json").write_text('{"tua": 0.6}')
    from platoon_env.rl.sb3_policy import shipped_model_path

    for ext in (".zip", ".json", ".npz"):
        (base / f"agent{ext}").write_bytes(shipped_model_path().with_suffix(ext).read_bytes())


def _check(argv: list[str], base: Path) -> int:
    err = io.StringIO()
    before = sorted(str(p) for p in base.rglob("*"))
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = cli.main(["--dry-run", *argv])
        except SystemExit as exc:
            code = exc.code  # type: ignore[assignment]
    text = err.getvalue()
    assert "Traceback" not in text, (argv, text)
    assert code in (0, 2), (argv, code, text)
    if code == 2:
        line = text.strip().splitlines()[-1]
        assert "error:" in line and line.startswith("platoon-env"), (argv, text)
    assert sorted(str(p) for p in base.rglob("*")) == before, argv  # a dry run writes nothing
    assert (base / "a_file").read_text() == "keep"
    return int(code)


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(OPTIONS))
def test_bad_arguments_are_a_usage_error_never_a_traceback(command, tmp_path_factory,  # type: ignore[no-untyped-def]
                                                          monkeypatch) -> None:
    if command in ("train", "best-response", "export"):
        pytest.importorskip("stable_baselines3")
    base = tmp_path_factory.mktemp(f"fuzz_{command}")
    _setup(base)
    monkeypatch.chdir(base / "a_dir")  # relative outputs land here, were anything written

    codes: list[int] = []

    @settings(max_examples=150, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(_argv(command, base))
    def check(argv: list[str]) -> None:
        codes.append(_check(argv, base))

    check()
    # the fuzz reaches the validation: some command lines pass it, some are refused
    assert 0 in codes and 2 in codes, sorted(set(codes))


def test_known_bad_inputs(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Cases found by the fuzz or reported, pinned; and a good one that passes."""
    pytest.importorskip("stable_baselines3")
    _setup(tmp_path)
    assert cli.main(["--dry-run", "evaluate", "--policies", "zero", "--out",
                     str(tmp_path / "new")]) == 0
    assert cli.main(["train", "--dry-run", "--out", str(tmp_path / "run")]) == 0
    for argv in (["evaluate", "--policies", "zero", "--scenario", "paper_random",
                  "leader_braking", "--set", "tau=0.6"],
                 ["evaluate", "--policies", "zero", "--config", str(tmp_path / "scenario.json")],
                 ["evaluate", "--policies", "zero", "--config",
                  str(tmp_path / "run_config.json")],
                 ["train", "--config", str(tmp_path / "scenario.json")],
                 ["best-response", "--set", "tau=0.6", "--config",
                  str(tmp_path / "run_config.json")]):
        assert cli.main(["--dry-run", *argv, "--out", str(tmp_path / "new")]) == 0, argv
    assert not (tmp_path / "new").exists() and not (tmp_path / "run").exists()
    for argv in (["train", "--set", "tua=0.5"], ["train", "--set", "=1"],
                 ["train", "--seed", "-1"], ["train", "--config", str(tmp_path / "bad.json")],
                 ["evaluate", "--stem", "../x"], ["evaluate", "--plot-policies", "nope"],
                 ["evaluate", "--set", "tua=0.5"], ["evaluate", "--set", "dt=0"],
                 ["evaluate", "--config", str(tmp_path / "list.json")],
                 ["evaluate", "--config", str(tmp_path / "bad.json")],
                 ["evaluate", "--config", str(tmp_path / "good.json")],
                 ["evaluate", "--config", str(tmp_path / "misspelt.json")],
                 ["best-response", "--set", "tua=0.5"],
                 ["best-response", "--config", str(tmp_path / "scenario.json")],
                 ["export", str(tmp_path / "x.zip")], ["export", str(tmp_path / "new")],
                 ["reproduce", "--out", str(tmp_path / "a_dir")],
                 ["bench", "--json", str(tmp_path / "a_dir")]):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as info:
            cli.main(["--dry-run", *argv])
        assert info.value.code == 2, (argv, err.getvalue())
        assert "Traceback" not in err.getvalue()
