"""Checkpoints of a training run: the files of a bundle, their manifest, and resuming.

A bundle ``<stem>.zip`` + ``<stem>.json`` (an agent that
:func:`platoon_env.rl.load_policy` loads), with ``<stem>.vecnormalize.pkl`` (the
VecNormalize statistics a resume needs) for a run's checkpoints and final model, is
written atomically (staged beside its place, then renamed) with a manifest
``<stem>.manifest.json`` written last: the SHA-256 and size of its zip, JSON and
VecNormalize statistics (:func:`save_bundle`). Resuming verifies it
(:func:`checkpoint_problem`) and, from a run directory, falls back to the newest
checkpoint that verifies, saying which it skipped and why (:func:`resume_point`).
:func:`sigterm_as_interrupt` turns a scheduler's SIGTERM into the interrupt after which
:func:`platoon_env.rl.training.train` saves a checkpoint, as it does on Ctrl-C.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import shutil
import signal
import sys
import tempfile
import threading
import zipfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from platoon_env.core.files import verify_manifest, write_manifest
from platoon_env.rl.sb3_policy import SB3Policy, read_bundle_meta, sidecar_path

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecNormalize


class CheckpointError(ValueError):
    """A checkpoint (or the bundle or statistics a resume reads) is missing, damaged or
    of the wrong kind; the message names the file and what is wrong with it."""


class TrainingTerminated(KeyboardInterrupt):
    """Training stopped by a signal other than SIGINT (SIGTERM: a scheduler's stop),
    after the same checkpoint as Ctrl-C; ``signum`` is the signal's number."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def manifest_path(bundle: str | os.PathLike[str]) -> Path:
    """``<stem>.manifest.json`` beside the bundle ``<stem>.zip``."""
    p = Path(bundle)
    return p.with_name(p.stem + ".manifest.json")


def vecnormalize_path(bundle: str | os.PathLike[str]) -> Path:
    """The VecNormalize statistics of a bundle: ``<stem>.vecnormalize.pkl``, or for a
    run's ``model.zip`` written before that name, the run's ``vecnormalize.pkl``."""
    p = Path(bundle)
    pkl = p.with_suffix(".vecnormalize.pkl")
    if not pkl.exists() and p.name == "model.zip" and (p.parent / "vecnormalize.pkl").exists():
        return p.parent / "vecnormalize.pkl"
    return pkl


def save_bundle(policy: SB3Policy, path: Path, extra: Mapping[str, Any],
                venv: VecNormalize | None = None) -> Path:
    """Write the bundle ``path`` (``<stem>.zip`` + ``.json``, and with ``venv`` its
    ``<stem>.vecnormalize.pkl``) atomically, then its manifest (:func:`manifest_path`).

    The files are written into a staging folder beside ``path`` and renamed into place
    one by one, the manifest last: an interrupted save leaves either the previous files
    or files that their manifest does not vouch for, never a bundle that verifies but is
    incomplete."""
    path = path.with_suffix(".zip") if path.suffix != ".zip" else path
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{path.stem}.partial-", dir=path.parent))
    try:
        staged = policy.save(staging / path.name, extra=extra)
        files = {"model": staged, "meta": sidecar_path(staged)}
        if venv is not None:
            pkl = staging / (path.stem + ".vecnormalize.pkl")
            venv.save(str(pkl))
            files["vecnormalize"] = pkl
        man = staging / manifest_path(path).name
        write_manifest(man, files, timesteps=extra.get("timesteps"))
        for f in files.values():
            os.replace(f, path.parent / f.name)
        os.replace(man, manifest_path(path))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return path


def checkpoint_problem(bundle: str | os.PathLike[str]) -> str | None:
    """What is wrong with a resumable bundle (its zip, JSON and VecNormalize
    statistics), naming the file; ``None`` when it can be resumed from.

    A bundle with a manifest is checked against it (sizes and SHA-256); one without (an
    older run, or a save cut off before its manifest) is checked for form: a zip archive
    that reads back, a JSON object, a pickle that loads."""
    p = Path(bundle)
    pkl = vecnormalize_path(p)
    for f in (p, sidecar_path(p), pkl):
        if not f.is_file():
            return f"{f}: missing"
    man = manifest_path(p)
    if man.exists():
        return verify_manifest(man)
    try:
        with zipfile.ZipFile(p) as z:
            bad = z.testzip()
            if bad is not None or "data" not in z.namelist():
                return (f"{p}: not an SB3 model archive (no 'data' entry: truncated, or "
                        "another kind of zip)")
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        return f"{p}: not a readable zip archive ({exc}; truncated or not a model)"
    try:
        meta = json.loads(sidecar_path(p).read_text(encoding="utf-8"))
        if not isinstance(meta, dict):
            raise ValueError("not a JSON object")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        return f"{sidecar_path(p)}: not a bundle's JSON ({exc})"
    try:
        with open(pkl, "rb") as fh:
            stats = pickle.load(fh)  # noqa: S301 - the run's own statistics
        if not hasattr(stats, "obs_rms"):
            return f"{pkl}: not VecNormalize statistics (a {type(stats).__name__})"
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file
        return (f"{pkl}: not readable VecNormalize statistics ({type(exc).__name__}: "
                f"{exc}; truncated or not a .vecnormalize.pkl)")
    return None


def checkpoint_timesteps(path: Path) -> int:
    """Timesteps of a saved bundle (its JSON's ``timesteps``; else its manifest's, else
    from the ``step_<n>`` name; -1 if none), so that a damaged JSON keeps its place."""
    try:
        return int(read_bundle_meta(path).get("timesteps", -1))
    except (FileNotFoundError, ValueError, TypeError):
        pass
    try:
        return int(json.loads(manifest_path(path).read_text())["timesteps"])
    except (OSError, ValueError, TypeError, KeyError):
        pass
    stem = path.stem
    if stem.startswith("step_") and stem[5:].isdigit():
        return int(stem[5:])
    return -1


def resumable_states(run_dir: str | os.PathLike[str]) -> list[Path]:
    """The resumable states of a run directory, newest first: ``checkpoints/step_<n>.zip``
    (each with its ``.vecnormalize.pkl``) and the final ``model.zip`` (with its
    statistics), by timesteps; the final model first in a tie with its last checkpoint."""
    d = Path(run_dir)
    cands = []
    if (d / "model.zip").exists() and vecnormalize_path(d / "model.zip").exists():
        cands.append(d / "model.zip")
    cands += [p for p in sorted((d / "checkpoints").glob("step_*.zip"))
              if p.with_suffix(".vecnormalize.pkl").exists()]
    return sorted(cands, key=checkpoint_timesteps, reverse=True)  # stable: ties keep order


def latest_checkpoint(run_dir: str | os.PathLike[str]) -> Path | None:
    """The newest resumable state of a run directory (:func:`resumable_states`), whether
    or not it verifies; ``None`` if there is none."""
    states = resumable_states(run_dir)
    return states[0] if states else None


def resume_point(resume: str | os.PathLike[str],
                 warn: Callable[[str], None] | None = None) -> Path:
    """The bundle a ``resume`` argument names, verified (:func:`checkpoint_problem`): a
    checkpoint ``.zip``, or a run directory's newest state that verifies; each newer one
    that does not is reported to ``warn`` (default: a line on stderr) with what is wrong.

    Raises:
        FileNotFoundError: nothing to resume at ``resume``.
        CheckpointError: the named bundle, or every state of the run, is damaged.
    """
    if warn is None:
        def warn(msg: str) -> None:
            print(msg, file=sys.stderr, flush=True)
    p = Path(resume)
    if p.is_dir():
        states = resumable_states(p)
        if not states:
            raise FileNotFoundError(
                f"nothing to resume in {p}: no checkpoints/step_<n>.zip with its "
                ".vecnormalize.pkl and no model.zip with its vecnormalize.pkl")
        problems: list[str] = []
        for state in states:
            problem = checkpoint_problem(state)
            if problem is None:
                if problems:
                    warn(f"resuming from {state} ({checkpoint_timesteps(state)} timesteps), "
                         f"the newest checkpoint that verifies")
                return state
            problems.append(problem)
            warn(f"skipping damaged checkpoint {state}: {problem}")
        raise CheckpointError(f"nothing to resume in {p}: every checkpoint is damaged "
                              f"(newest: {problems[0]})")
    if not p.exists():
        raise FileNotFoundError(f"no checkpoint at {p}")
    problem = checkpoint_problem(p)
    if problem is not None:
        raise CheckpointError(f"cannot resume from {p}: {problem}")
    return p


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`TrainingTerminated` (a
    ``KeyboardInterrupt``) as Ctrl-C raises ``KeyboardInterrupt``, so a scheduler's
    stop saves the same checkpoint; the previous handler is restored after. Outside the
    main thread (where Python cannot set handlers) the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise TrainingTerminated(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
