"""Raw files kept unchanged, addressed by their SHA-256: ``<data>/raw/<aa>/<sha256>``.

Files are written to ``<data>/tmp`` first and moved into place with an atomic rename, so a file in the
store is always complete. The database row that refers to a file is committed after the rename; if
the commit fails the caller removes the file again (:func:`discard`) unless another row uses it.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from trackscope.config import get_settings


def path_for(sha256: str, raw_dir: Path | None = None) -> Path:
    """Where the file with this digest lives."""
    raw_dir = raw_dir or get_settings().raw_dir
    return raw_dir / sha256[:2] / sha256


def put_file(tmp_path: Path, sha256: str, raw_dir: Path | None = None) -> tuple[Path, bool]:
    """Move a completely received temp file into the store.

    Returns
    -------
    (path, created) : (pathlib.Path, bool)
        ``created`` is False when the store already held this content (the temp file is removed).
    """
    dest = path_for(sha256, raw_dir)
    dest.parent.mkdir(parents=True, exist_ok=True)
    if dest.exists():
        os.unlink(tmp_path)
        return dest, False
    with open(tmp_path, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp_path, dest)
    return dest, True


def put_bytes(data: bytes, raw_dir: Path | None = None) -> tuple[str, Path, bool]:
    """Store bytes; returns ``(sha256, path, created)``."""
    sha = hashlib.sha256(data).hexdigest()
    dest = path_for(sha, raw_dir)
    if dest.exists():
        return sha, dest, False
    tmp_dir = (raw_dir or get_settings().raw_dir).parent / "tmp"
    tmp_dir.mkdir(parents=True, exist_ok=True)
    tmp = tmp_dir / f"put-{sha}-{os.getpid()}"
    tmp.write_bytes(data)
    path, created = put_file(tmp, sha, raw_dir)
    return sha, path, created


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def discard(sha256: str, raw_dir: Path | None = None) -> None:
    """Remove a stored file (after a failed commit of the row that was to reference it)."""
    try:
        os.unlink(path_for(sha256, raw_dir))
    except FileNotFoundError:
        pass


def read_bytes(sha256: str, raw_dir: Path | None = None) -> bytes:
    return path_for(sha256, raw_dir).read_bytes()
