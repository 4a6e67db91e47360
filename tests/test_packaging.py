"""The release: the sdist and wheel build and pass ``twine check``, the wheel holds the
shipped assets and ``py.typed``, and ``CITATION.cff`` is valid and names this version."""

from __future__ import annotations

import subprocess
import sys
import zipfile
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


@pytest.mark.slow
def test_sdist_and_wheel_build_pass_twine_and_hold_the_assets(tmp_path: Path) -> None:
    pytest.importorskip("build")
    pytest.importorskip("twine")
    # the sdist first, then the wheel from the unpacked sdist (build's default): a file
    # the sdist leaves out is missing from the wheel too. No isolation: offline, and this
    # environment's setuptools is the one the floor in [build-system] is checked against.
    built = subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--outdir", str(tmp_path), str(ROOT)],
        capture_output=True, text=True, timeout=600,
    )
    log = built.stdout + built.stderr
    assert built.returncode == 0, log[-4000:]
    assert not [ln for ln in log.splitlines()
                if "deprecat" in ln.lower() and "licen" in ln.lower()], log[-4000:]
    wheels = list(tmp_path.glob("*.whl"))
    sdists = list(tmp_path.glob("*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1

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
