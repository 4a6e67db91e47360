"""Files the package writes and reads: atomic writes, output-location checks, checksums.

Every output goes through a temporary file in the destination's own folder and
``os.replace`` (atomic on POSIX and Windows within one file system), so a reader sees the
old file or the new one, never half of one, and an interrupted write leaves the old file
as it was. :func:`check_output_dir` and :func:`check_output_file` tell, before any work
starts, whether a location can be written at all, with a message that names it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_output_dir",
    "check_output_file",
    "file_sha256",
    "read_manifest",
    "verify_manifest",
    "write_manifest",
]


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends without error it
    replaces ``path`` (``os.replace``), else it is removed and ``path`` stays as it was.

    The temporary name keeps ``path``'s suffix, for writers that choose a format by it.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.stem}.", suffix=f".partial{dest.suffix}",
                                    dir=dest.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _first_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output_dir(path: str | os.PathLike[str],
                     files: tuple[str, ...] = ()) -> str | None:
    """Why the folder ``path`` cannot receive outputs, or ``None`` when it can.

    Checks, without creating anything: ``path`` is a folder or can be made one (no
    regular file on the way, the nearest existing folder writable), and none of
    ``files`` (names relative to ``path``) exists there as a folder.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        return f"{str(p)!r} exists and is not a folder"
    base = _first_existing(p)
    if not base.is_dir():
        return f"{str(p)!r} is under {str(base)!r}, which is not a folder"
    if not os.access(base, os.W_OK | os.X_OK):
        return f"{str(p)!r} cannot be written: no write permission on {str(base)!r}"
    for name in files:
        target = p / name
        if target.is_dir():
            return f"{str(target)!r} is a folder; the output file {name!r} cannot replace it"
        if target.exists() and not os.access(target.parent, os.W_OK):
            return f"{str(target)!r} cannot be replaced: no write permission on its folder"
    return None


def check_output_file(path: str | os.PathLike[str]) -> str | None:
    """Why the file ``path`` cannot be written, or ``None`` when it can."""
    p = Path(path)
    if p.is_dir():
        return f"{str(p)!r} is a folder, not a file"
    if str(p).endswith(os.sep) or p.name in ("", ".", ".."):
        return f"{str(p)!r} names a folder, not a file"
    problem = check_output_dir(p.parent)
    return None if problem is None else f"{str(p)!r} cannot be written: {problem}"


def write_manifest(path: str | os.PathLike[str], files: Mapping[str, str | os.PathLike[str]],
                   **extra: Any) -> Path:
    """Write the manifest ``path`` (JSON, atomically): the SHA-256 and size of each of
    ``files`` (label -> path, stored by name, relative to the manifest's folder)."""
    entries = {}
    for label, f in files.items():
        fp = Path(f)
        entries[label] = {"name": fp.name, "sha256": file_sha256(fp),
                          "bytes": fp.stat().st_size}
    doc = {"format": 1, "files": entries, **extra}
    return atomic_write_text(path, json.dumps(doc, indent=1, sort_keys=True))


def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A manifest's JSON (``ValueError`` naming the file when it is not one)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: unreadable manifest ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("files"), dict):
        raise ValueError(f"{p}: not a manifest (no 'files' table)")
    return doc


def verify_manifest(path: str | os.PathLike[str]) -> str | None:
    """What is wrong with the files a manifest lists (the first problem), or ``None``
    when every one exists with the recorded size and SHA-256."""
    p = Path(path)
    try:
        doc = read_manifest(p)
    except ValueError as exc:
        return str(exc)
    for entry in doc["files"].values():
        f = p.parent / str(entry.get("name", ""))
        if not f.is_file():
            return f"{f}: missing (listed in {p.name})"
        size = f.stat().st_size
        if size != entry.get("bytes"):
            return (f"{f}: {size} bytes, {entry.get('bytes')} when written (truncated or "
                    "changed)")
        if file_sha256(f) != entry.get("sha256"):
            return f"{f}: SHA-256 differs from the one recorded when it was written"
    return None
