"""Replay snapshots: atomic, checksummed, the last `keep` kept, restored newest-good-first.

A snapshot is two files: `snapshot-<n>.npz` (arrays, written with numpy's savez; loaded with
allow_pickle=False, so it can carry no code) and `snapshot-<n>.json` (its sha256, size and a
summary), written after the data file. A snapshot counts only when its JSON exists and the
data file matches the checksum; a truncated or corrupted one is reported and skipped.

Format 3 holds only the used slots (the filled expert rows, the live ring slots) and the
priority tree's leaves (Table.state_dict); format 2, which held every preallocated row and
both whole tree arrays, is still read, so a run resumed with newer code restores its old one.
"""

from __future__ import annotations

import io
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.durable import CorruptFileError, atomic_open, atomic_write_bytes, sha256_file
from services.replay.table import STATE_ARRAYS, used_slots

log = logging.getLogger("sesa.replay")
FORMAT = "sesa-replay-snapshot/3"  # 3: only the used slots and the tree leaves
FORMAT_V2 = "sesa-replay-snapshot/2"  # every preallocated row and the whole tree; read, not written


def save_snapshot(directory: str | Path, state: dict, server_meta: dict, keep: int = 2) -> Path:
    """Write `state` (Table.state_dict()) plus server metadata (watermarks, limiter)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    n = 1 + max((int(p.stem.split("-")[1]) for p in directory.glob("snapshot-*.json")), default=0)
    data_path = directory / f"snapshot-{n:06d}.npz"
    meta = {"table": state["meta"], "server": server_meta}
    arrays = {k: v for k, v in state.items() if k != "meta"}
    arrays["meta_json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    with atomic_open(data_path) as f:
        np.savez(f, **arrays)
    info = {"format": FORMAT, "data": data_path.name, "sha256": sha256_file(data_path),
            "bytes": data_path.stat().st_size, "created": time.time(),
            "agent_total": state["meta"]["agent_total"], "expert_rows": state["meta"]["expert_filled"]}
    atomic_write_bytes(directory / f"snapshot-{n:06d}.json", json.dumps(info, indent=1).encode())
    for old in sorted(directory.glob("snapshot-*.json"))[:-keep]:
        (directory / json.loads(old.read_text()).get("data", "")).unlink(missing_ok=True)
        old.unlink()
    return data_path


def load_snapshot_file(info_path: Path) -> tuple[dict, dict]:
    """(table state, server meta) from one snapshot; raises CorruptFileError on any defect."""
    try:
        info = json.loads(info_path.read_text())
        data_path = info_path.parent / info["data"]
        if info.get("format") not in (FORMAT, FORMAT_V2):
            raise CorruptFileError(f"{info_path}: unknown format {info.get('format')!r}")
        if not data_path.exists() or data_path.stat().st_size != info["bytes"]:
            raise CorruptFileError(f"{data_path}: missing or truncated")
        if sha256_file(data_path) != info["sha256"]:
            raise CorruptFileError(f"{data_path}: checksum mismatch")
        with np.load(io.BytesIO(data_path.read_bytes()), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(arrays.pop("meta_json").tobytes())
        if info["format"] == FORMAT_V2:
            arrays = _from_v2(arrays, meta["table"])
    except CorruptFileError:
        raise
    except Exception as e:  # bad JSON, bad zip, missing keys: all mean "not a good snapshot"
        raise CorruptFileError(f"{info_path}: unreadable snapshot ({type(e).__name__}: {e})") from None
    arrays["meta"] = meta["table"]
    return arrays, meta["server"]


def _from_v2(arrays: dict, table: dict) -> dict:
    """A format-2 state (whole arrays, tree_sum/tree_min over 2*cap nodes) as a format-3 one: the
    used slots of each array and the tree's leaves; the inner nodes are rebuilt from those on load."""
    leaves = arrays["tree_sum"][len(arrays["tree_sum"]) // 2:]  # leaf i sits at node cap + i
    out = {}
    for region, s in used_slots(table["E"], table["C"], table["expert_filled"], table["agent_total"]).items():
        for name in STATE_ARRAYS:
            out[f"{region}_{name}"] = arrays[name][s]
        out[f"{region}_leaf"] = leaves[s]
    return out


@dataclass
class Restore:
    """The newest snapshot that verifies (state None if none does) and what was wrong with newer ones."""
    state: dict | None = None
    server: dict | None = None
    path: Path | None = None
    problems: list[str] = field(default_factory=list)


def latest_good_snapshot(directory: str | Path) -> Restore:
    found = Restore()
    for info_path in sorted(Path(directory).glob("snapshot-*.json"), reverse=True):
        try:
            found.state, found.server = load_snapshot_file(info_path)
            found.path = info_path
            return found
        except CorruptFileError as e:
            log.error("refusing snapshot: %s", e)
            found.problems.append(str(e))
    return found
