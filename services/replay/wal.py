"""Write-ahead log of accepted insert chunks: what the server acknowledged survives a SIGKILL.

The server appends each new chunk (its wire bytes, exactly as received and checked) here
before it stores and acknowledges it, so an acknowledgement means "on disk" (in the page
cache: a killed process loses nothing; with `replay.wal_fsync` a lost machine loses nothing
either). A snapshot rotates the log: the segments before it are covered by the snapshot and
deleted once it is written. On start the server restores the newest good snapshot and replays
the segments written after it; what an actor sent but never saw acknowledged it resends.

Segments are `wal-<n>.log`; a record is `u32 length | u32 crc32 | payload`. A torn or
corrupted record (the process died mid-write, or the disk lied) ends the replay of its
segment and is reported; its chunk was never acknowledged, so its sender resends it.
"""

from __future__ import annotations

import logging
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

log = logging.getLogger("sesa.replay")
HEADER = struct.Struct("<II")  # payload length, crc32 of the payload


@dataclass
class ReplayReport:
    segments: int = 0
    bad_tails: list[str] = field(default_factory=list)


def _segments(directory: Path) -> list[tuple[int, Path]]:
    return sorted((int(p.stem.split("-")[1]), p) for p in directory.glob("wal-*.log"))


def read_segments(directory: str | Path, first: int, report: ReplayReport) -> Iterator[bytes]:
    """Payloads of the segments numbered >= `first`, oldest first, stopping each at a bad record."""
    for n, path in _segments(Path(directory)):
        if n < first:
            continue
        report.segments += 1
        data = path.read_bytes()
        at = 0
        while at < len(data):
            if at + HEADER.size > len(data):
                report.bad_tails.append(f"{path.name}: torn header at byte {at}")
                break
            length, crc = HEADER.unpack_from(data, at)
            payload = data[at + HEADER.size:at + HEADER.size + length]
            if len(payload) != length or zlib.crc32(payload) != crc:
                report.bad_tails.append(f"{path.name}: torn or corrupt record at byte {at}")
                break
            yield payload
            at += HEADER.size + length


class WriteAheadLog:
    """Appends go to a fresh segment (never after an old, possibly torn tail)."""

    def __init__(self, directory: str | Path, fsync: bool = False):
        self.dir, self.fsync = Path(directory), fsync
        self.dir.mkdir(parents=True, exist_ok=True)
        self.segment = 1 + max((n for n, _ in _segments(self.dir)), default=0)
        self._fd = self._open(self.segment)

    def _open(self, n: int) -> int:
        return os.open(self.dir / f"wal-{n:08d}.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def append(self, payload: bytes) -> None:
        record = HEADER.pack(len(payload), zlib.crc32(payload)) + payload
        written = os.write(self._fd, record)
        if written != len(record):  # a short write on a regular file means the disk is full
            raise OSError(f"write-ahead log: wrote {written} of {len(record)} bytes (disk full?)")
        if self.fsync:
            os.fsync(self._fd)

    def rotate(self) -> int:
        """Close the segment (fsynced) and start the next; returns the new segment's number."""
        os.fsync(self._fd)
        os.close(self._fd)
        self.segment += 1
        self._fd = self._open(self.segment)
        return self.segment

    def drop_before(self, segment: int) -> int:
        """Delete segments older than `segment` (a snapshot covers them); returns how many."""
        gone = 0
        for n, path in _segments(self.dir):
            if n < segment:
                path.unlink(missing_ok=True)
                gone += 1
        return gone

    def close(self) -> None:
        os.fsync(self._fd)
        os.close(self._fd)
