"""Durable files: atomic writes (temp file, fsync, rename, fsync dir) and sha256 checksums.

A reader never sees a half-written file: either the old one or the new one exists.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Iterator


class CorruptFileError(ValueError):
    """A durable file is truncated, corrupted, or fails its checksum."""


@contextlib.contextmanager
def atomic_open(path: str | Path) -> Iterator[BinaryIO]:
    """Write to a temp file beside `path`; on success fsync and rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # make the rename itself durable
    finally:
        os.close(dir_fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_open(path) as f:
        f.write(data)


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest_json(file: Path, fmt: str, version: int, error: type[Exception], missing: str) -> dict:
    """A directory's JSON manifest, of format `fmt` at `version`, or `error` saying what is wrong (`missing`:
    what to say when there is none, e.g. how to make one)."""
    try:
        manifest = json.loads(file.read_text())
    except FileNotFoundError:
        raise error(f"{file.parent}: no {file.name}; {missing}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error(f"{file}: not valid JSON ({e})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != fmt or manifest.get("version") != version:
        got = manifest if not isinstance(manifest, dict) else f"{manifest.get('format')!r} version {manifest.get('version')!r}"
        raise error(f"{file}: format {got}, this reader knows {fmt!r} version {version}")
    return manifest
