"""Checkpoint bundles (platoon_env.rl.checkpoints): their manifests, the checks a resume
runs and the state it picks, on bundles written by stand-ins for an agent and its
VecNormalize statistics (no training; the CLI-level faults are in tests/cli/test_faults.py)."""

from __future__ import annotations

import json
import os
import pickle
import signal
import time
import zipfile
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from platoon_env.rl.checkpoints import (
    CheckpointError,
    checkpoint_problem,
    checkpoint_timesteps,
    latest_checkpoint,
    manifest_path,
    resumable_states,
    resume_point,
    save_bundle,
    vecnormalize_path,
)


class _Agent:
    """Saves what an SB3 bundle holds as far as the checks read it: a zip with a
    ``data`` entry and its ``<stem>.json``."""

    def save(self, path: Path, extra: dict[str, Any]) -> Path:
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("data", "{}")
        path.with_suffix(".json").write_text(json.dumps(dict(extra)))
        return path


class _Stats:
    def save(self, path: str) -> None:
        with open(path, "wb") as fh:
            pickle.dump(SimpleNamespace(obs_rms=[0.0]), fh)


def _bundle(stem: Path, timesteps: int) -> Path:
    return save_bundle(_Agent(), stem, {"timesteps": timesteps}, _Stats())  # type: ignore[arg-type]


def _run(tmp_path: Path) -> Path:
    """A run folder with checkpoints at 400 and 800 timesteps and its final model at 800."""
    run = tmp_path / "run"
    for n in (400, 800):
        _bundle(run / "checkpoints" / f"step_{n}", n)
    _bundle(run / "model", 800)
    return run


def test_a_bundle_is_written_with_a_manifest_that_verifies(tmp_path: Path) -> None:
    zp = _bundle(tmp_path / "step_7", 7)
    assert zp == tmp_path / "step_7.zip"
    man = manifest_path(zp)
    assert man == tmp_path / "step_7.manifest.json"
    doc = json.loads(man.read_text())
    assert set(doc["files"]) == {"model", "meta", "vecnormalize"} and doc["timesteps"] == 7
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "step_7.json", "step_7.manifest.json", "step_7.vecnormalize.pkl", "step_7.zip"]
    assert checkpoint_problem(zp) is None
    assert checkpoint_timesteps(zp) == 7


def test_a_save_that_fails_leaves_nothing(tmp_path: Path) -> None:
    class Broken(_Stats):
        def save(self, path: str) -> None:
            raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        save_bundle(_Agent(), tmp_path / "b", {}, Broken())  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


def test_vecnormalize_path_falls_back_to_the_runs_statistics(tmp_path: Path) -> None:
    assert vecnormalize_path(tmp_path / "step_1.zip") == tmp_path / "step_1.vecnormalize.pkl"
    assert vecnormalize_path(tmp_path / "model.zip") == tmp_path / "model.vecnormalize.pkl"
    (tmp_path / "vecnormalize.pkl").write_bytes(b"")
    assert vecnormalize_path(tmp_path / "model.zip") == tmp_path / "vecnormalize.pkl"


def test_checkpoint_timesteps_survives_a_damaged_json(tmp_path: Path) -> None:
    zp = _bundle(tmp_path / "step_5", 300)
    zp.with_suffix(".json").write_text("{")
    assert checkpoint_timesteps(zp) == 300  # from the manifest
    manifest_path(zp).unlink()
    assert checkpoint_timesteps(zp) == 5  # from the name
    assert checkpoint_timesteps(tmp_path / "other.zip") == -1


@pytest.mark.parametrize(("damage", "message"), [
    ("missing_pkl", "missing"),
    ("garbage_zip", "not a readable zip archive"),
    ("other_zip", "not an SB3 model archive"),
    ("json_list", "not a bundle's JSON"),
    ("pkl_dict", "not VecNormalize statistics"),
    ("pkl_truncated", "truncated"),
])
def test_a_bundle_without_manifest_is_checked_for_form(damage: str, message: str,
                                                       tmp_path: Path) -> None:
    zp = _bundle(tmp_path / "step_1", 1)
    manifest_path(zp).unlink()  # as a run written before manifests
    assert checkpoint_problem(zp) is None
    pkl = vecnormalize_path(zp)
    if damage == "missing_pkl":
        pkl.unlink()
    elif damage == "garbage_zip":
        zp.write_bytes(b"garbage")
    elif damage == "other_zip":
        with zipfile.ZipFile(zp, "w") as z:
            z.writestr("x", "")
    elif damage == "json_list":
        zp.with_suffix(".json").write_text("[]")
    elif damage == "pkl_dict":
        pkl.write_bytes(pickle.dumps({}))
    else:
        pkl.write_bytes(pkl.read_bytes()[:10])
    problem = checkpoint_problem(zp)
    assert problem is not None and message in problem


@pytest.mark.parametrize("part", [".zip", ".json", ".vecnormalize.pkl"])
def test_a_bundle_with_manifest_is_checked_against_it(part: str, tmp_path: Path) -> None:
    zp = _bundle(tmp_path / "step_1", 1)
    f = zp.with_suffix(part)
    f.write_bytes(f.read_bytes() + b" ")  # still well formed for the zip and JSON
    problem = checkpoint_problem(zp)
    assert problem is not None and f.name in problem


def test_resumable_states_newest_first_final_model_first_in_a_tie(tmp_path: Path) -> None:
    run = _run(tmp_path)
    _Agent().save(run / "checkpoints" / "step_900.zip", {"timesteps": 900})  # no statistics
    assert resumable_states(run) == [run / "model.zip", run / "checkpoints/step_800.zip",
                                     run / "checkpoints/step_400.zip"]
    assert latest_checkpoint(run) == run / "model.zip"
    assert latest_checkpoint(tmp_path / "empty") is None


def test_resume_point_falls_back_to_the_newest_state_that_verifies(tmp_path: Path) -> None:
    run = _run(tmp_path)
    for stem in ("model", "checkpoints/step_800"):
        (run / f"{stem}.zip").write_bytes(b"garbage")
    said: list[str] = []
    assert resume_point(run, said.append) == run / "checkpoints/step_400.zip"
    assert said[0].startswith(f"skipping damaged checkpoint {run / 'model.zip'}: ")
    assert said[1].startswith(f"skipping damaged checkpoint {run / 'checkpoints/step_800.zip'}")
    assert said[2].startswith(f"resuming from {run / 'checkpoints/step_400.zip'} (400 timesteps)")
    assert resume_point(run / "checkpoints/step_400.zip", said.append) == (
        run / "checkpoints/step_400.zip")
    with pytest.raises(CheckpointError, match="cannot resume from .*step_800.zip"):
        resume_point(run / "checkpoints/step_800.zip")
    (run / "checkpoints/step_400.zip").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="every checkpoint is damaged"):
        resume_point(run, said.append)


def test_resume_point_with_nothing_there(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        resume_point(tmp_path)
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        resume_point(tmp_path / "step_1.zip")


@pytest.mark.slow
def test_the_sigterm_handler_is_only_installed_while_training(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from platoon_env.rl import checkpoints

    def mine(signum, frame):  # type: ignore[no-untyped-def]
        raise AssertionError

    previous = signal.signal(signal.SIGTERM, mine)
    try:
        with checkpoints.sigterm_as_interrupt():
            assert signal.getsignal(signal.SIGTERM) is not mine
            with pytest.raises(checkpoints.TrainingTerminated):
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(1.0)  # the handler runs at the next bytecode boundary
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, previous)
