"""The release: the sdist and wheel build and pass ``twine check``, the wheel holds the
shipped assets and ``py.typed``, and ``CITATION.cff`` is valid and names this version.
Installed into fresh virtual environments outside the checkout, the wheel runs the main
job and the shipped agent, and the sdist installs the same files as the wheel."""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
import textwrap
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

import platoon_env

ROOT = Path(__file__).resolve().parent.parent
CITATION = ROOT / "CITATION.cff"

# CFF 1.2.0's required keys, for the file and for each reference
CFF_REQUIRED = ("cff-version", "message", "title", "authors")
REFERENCE_REQUIRED = ("type", "title", "authors")


def _citation() -> dict:
    yaml = pytest.importorskip("yaml")
    data = yaml.safe_load(CITATION.read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data


def test_citation_is_valid_cff_and_names_this_version() -> None:
    cff = _citation()
    for key in CFF_REQUIRED:
        assert cff.get(key), f"CITATION.cff: {key} missing or empty"
    assert cff["cff-version"] == "1.2.0"
    assert cff["type"] == "software"
    assert cff["license"] == "MIT"
    # yaml reads an unquoted 0.1 as a float: the version must stay a string
    assert cff["version"] == platoon_env.__version__
    assert all(isinstance(a, dict) and (a.get("name") or a.get("family-names"))
               for a in cff["authors"])


def test_citation_cites_the_paper() -> None:
    refs = _citation()["references"]
    assert refs, "CITATION.cff: no references"
    for ref in refs:
        for key in REFERENCE_REQUIRED:
            assert ref.get(key), f"CITATION.cff reference: {key} missing or empty"
    paper = refs[0]
    assert paper["title"].startswith("Control of Vehicle Platoons with Collision Avoidance")
    assert paper["authors"][0]["family-names"] == "Jond"


def test_pyproject_uses_an_spdx_license() -> None:
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT"
    assert all((ROOT / f).is_file() for f in project["license-files"])
    # PEP 639: a license expression rules out license classifiers
    assert not [c for c in project["classifiers"] if c.startswith("License ::")]


@dataclass(frozen=True)
class Dists:
    wheel: Path
    sdist: Path
    log: str  # python -m build's output


@pytest.fixture(scope="module")
def dists(tmp_path_factory: pytest.TempPathFactory) -> Dists:
    """The sdist and the wheel, built once for this module's tests."""
    pytest.importorskip("build")
    out = tmp_path_factory.mktemp("dist")
    # the sdist first, then the wheel from the unpacked sdist (build's default): a file
    # the sdist leaves out is missing from the wheel too. No isolation: offline, and this
    # environment's setuptools is the one the floor in [build-system] is checked against.
    built = _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out),
                  str(ROOT)], timeout=600)
    wheels = list(out.glob("*.whl"))
    sdists = list(out.glob("*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1, sorted(p.name for p in out.iterdir())
    return Dists(wheels[0], sdists[0], built.stdout + built.stderr)


def _tail(proc: subprocess.CompletedProcess | subprocess.TimeoutExpired) -> str:
    def text(s: str | bytes | None) -> str:
        return s.decode(errors="replace") if isinstance(s, bytes) else (s or "")

    return f"--- stdout\n{text(proc.stdout)[-4000:]}\n--- stderr\n{text(proc.stderr)[-4000:]}"


def _run(cmd: list[str], *, timeout: float, cwd: Path | None = None,
         env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``cmd``, which must exit 0 within ``timeout`` seconds; its output on failure."""
    try:
        proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"{cmd} ran past {timeout} s\n{_tail(e)}")
    assert proc.returncode == 0, f"{cmd} exited {proc.returncode}\n{_tail(proc)}"
    return proc


def _clean_env() -> dict[str, str]:
    """This environment without what would point a child at the checkout or at this
    virtual environment: it must see only what its own venv installed."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP")}
    env.update(PYTHONNOUSERSITE="1", MPLBACKEND="Agg", PYTHONDONTWRITEBYTECODE="1",
               OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    return env


def _venv(where: Path, *requirements: str) -> Path:
    """A fresh virtual environment in ``where`` (outside the checkout) with
    ``requirements`` pip-installed from pip's configured index; its ``bin`` folder."""
    assert not where.resolve().is_relative_to(ROOT.resolve())
    _run([sys.executable, "-m", "venv", str(where)], timeout=300, env=_clean_env())
    bindir = where / ("Scripts" if os.name == "nt" else "bin")
    _run([str(bindir / "python"), "-m", "pip", "install", "--disable-pip-version-check",
          *requirements], timeout=900, cwd=where, env=_clean_env())
    return bindir


@pytest.mark.slow
def test_sdist_and_wheel_build_pass_twine_and_hold_the_assets(dists: Dists) -> None:
    pytest.importorskip("twine")
    log = dists.log
    assert not [ln for ln in log.splitlines()
                if "deprecat" in ln.lower() and "licen" in ln.lower()], log[-4000:]
    wheels, sdists = [dists.wheel], [dists.sdist]

    twine = subprocess.run(
        [sys.executable, "-m", "twine", "check", "--strict", *map(str, wheels + sdists)],
        capture_output=True, text=True, timeout=300,
    )
    assert twine.returncode == 0, twine.stdout + twine.stderr

    with zipfile.ZipFile(wheels[0]) as whl:
        names = set(whl.namelist())
    assets = sorted(p.name for p in (ROOT / "platoon_env" / "assets").iterdir() if p.is_file())
    assert assets
    missing = [a for a in assets if f"platoon_env/assets/{a}" not in names]
    assert not missing, f"assets missing from the wheel: {missing}"
    assert "platoon_env/py.typed" in names
    dist_info = f"platoon_env-{platoon_env.__version__}.dist-info"
    assert f"{dist_info}/licenses/LICENSE" in names
    top = {n.split("/")[0] for n in names}
    # no tests, scripts or docs, and no top-level ``baselines`` to shadow another project's:
    # the baselines/ folder is installed as platoon_env.baselines
    assert top == {"platoon_env", dist_info}, sorted(top)
    folder = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "baselines").rglob("*.py"))
    assert folder and all(f"platoon_env/{f}" in names for f in folder), folder


# run in the wheel's venv, from a folder that is not the checkout: the shipped agent in
# numpy (no torch there), and platoon_env.baselines without a top-level ``baselines``
_SHIPPED_AGENT = textwrap.dedent("""
    import importlib.util, math, sys
    from pathlib import Path
    import platoon_env
    root = Path(sys.argv[1]).resolve()
    assert not Path(platoon_env.__file__).resolve().is_relative_to(root), platoon_env.__file__
    assert importlib.util.find_spec("torch") is None, "torch is installed"
    from platoon_env import make_config
    from platoon_env.rl.numpy_actor import NumpyPolicy
    from platoon_env.zoo import SHIPPED_POLICY, evaluate, make_policy
    policy = make_policy(SHIPPED_POLICY, make_config("paper_random"))
    assert isinstance(policy, NumpyPolicy), type(policy)
    table = evaluate([SHIPPED_POLICY], ["paper_random"], seeds=[0, 1], nashconv=False)
    assert not table.errors, table.errors
    row = table.row(SHIPPED_POLICY, "paper_random")
    assert row["seeds"] == 2, row
    assert math.isfinite(row["J_1"]), row
    assert "torch" not in sys.modules
    try:
        import baselines
    except ModuleNotFoundError:
        pass
    else:
        raise AssertionError(f"a top-level baselines is installed: {baselines.__file__}")
    import platoon_env.baselines
    from platoon_env.baselines import make_baseline
    make_baseline("nash_discrete", make_config("paper_example"))
    print("shipped agent ok", row["J_1"])
""")


@pytest.mark.slow
def test_wheel_runs_the_main_job_and_the_shipped_agent_outside_the_checkout(
        dists: Dists, tmp_path: Path) -> None:
    bindir = _venv(tmp_path / "venv", f"{dists.wheel}[plot]")
    elsewhere = tmp_path / "cwd"  # neither the checkout nor the venv: not on sys.path
    elsewhere.mkdir()
    out = tmp_path / "report"
    _run([str(bindir / "platoon-env"), "reproduce", "--n-random", "2", "--out", str(out)],
         timeout=900, cwd=elsewhere, env=_clean_env())
    assert (out / "report.md").is_file() and (out / "numbers.json").is_file()
    # the shipped agent takes part only when its asset came with the wheel
    assert "ppo_shipped" in (out / "report.md").read_text(encoding="utf-8")
    ran = _run([str(bindir / "python"), "-c", _SHIPPED_AGENT, str(ROOT)], timeout=300,
               cwd=elsewhere, env=_clean_env())
    assert "shipped agent ok" in ran.stdout, _tail(ran)


def _installed_files(bindir: Path, cwd: Path) -> set[str]:
    """The files pip installed for platoon-env in that venv (site-packages relative),
    without the compiled caches and the console script."""
    listing = _run([str(bindir / "python"), "-c",
                    "import importlib.metadata as m\n"
                    "print('\\n'.join(str(f) for f in m.files('platoon-env')))"],
                   timeout=120, cwd=cwd, env=_clean_env()).stdout.split()
    return {f for f in listing
            if "__pycache__" not in f and ".dist-info/" not in f and not f.startswith("..")}


@pytest.mark.slow
def test_sdist_installs_the_same_files_as_the_wheel(dists: Dists, tmp_path: Path) -> None:
    # platoon_env/baselines is a link to ../baselines in the checkout: the sdist holds
    # its files (a link there would install nothing, or a path outside the project)
    with tarfile.open(dists.sdist) as tar:
        members = tar.getmembers()
    assert not [m.name for m in members if m.issym() or m.islnk()]
    folder = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "baselines").rglob("*.py"))
    names = {m.name.split("/", 1)[1] for m in members if "/" in m.name}
    assert all(f"platoon_env/{f}" in names for f in folder), folder
    # and only there: MANIFEST.in prunes the second copy a stale egg-info would add
    assert not [n for n in names if n.startswith("baselines/")]

    # the sdist as pip installs it: built in pip's isolated environment, with the
    # setuptools from the index that meets [build-system]
    bindir = _venv(tmp_path / "venv", str(dists.sdist))
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    with zipfile.ZipFile(dists.wheel) as whl:
        wheel_files = {n for n in whl.namelist() if ".dist-info/" not in n}
    assert _installed_files(bindir, elsewhere) == wheel_files
    _run([str(bindir / "python"), "-c", "from platoon_env.baselines import make_baseline"],
         timeout=120, cwd=elsewhere, env=_clean_env())
