"""The wire schema: msgpack only, versioned, checked field by field.

Every message is a msgpack map `{"v": SCHEMA_VERSION, "k": kind, <fields>}`. Arrays travel as
`{"d": dtype, "s": shape, "b": raw little-endian bytes}`; the schema fixes each array's dtype
and shape (named dimensions such as "N" must agree across the fields of one message), so the
receiver never trusts the sender's description. `decode` executes nothing (no pickle, no ext
types) and raises `WireError`, with a short `reason` for per-reason reject counters, on any
bad input: oversize payload, malformed msgpack, wrong version or kind, missing/extra fields,
wrong dtype or shape, non-finite floats, out-of-range scalars.

Message kinds are built from the observation spec (`make_schemas`), so a change of image size
or stack depth changes the wire contract in one place; the `transitions` fields are the spec's
row signature (`Spec.row_signature`) field for field, and the `batch` fields take their dtypes
and shapes from it.

Transitions (`transitions`): rows of consecutive steps of one environment, in the order the
actor saw them. Row i holds the observation at i (its new depth frame and P_i), and the action
taken there with its reward and flags: `terminated`/`truncated` on row i mean the step i -> i+1
ended the episode, so row i+1 is the episode's final observation, sent with `step_type` LAST
and zero action/reward. A new episode starts with `step_type` FIRST. `held_from` is the oldest
sequence number the sender can still resend (its outbox): the replay server stores chunks
strictly in sequence, asks (`ack.resend`) for what it is missing while the sender holds it,
and counts as lost only what the sender says it no longer has. `ack.epoch` names the server's
incarnation, so a sender sees a restart and resends what the new one has not stored.

Batches (`batch`): `frames` holds K+1 depth frames per item, oldest first, because s and s'
share K-1 of them: s = frames[:, :K], s' = frames[:, 1:] (uint16 mm, `spec.dequantize_depth`).
`done` is `terminated` only: a truncated step still bootstraps.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from common import spec as S

SCHEMA_VERSION = 3  # 2: transitions carry held_from; acks carry the server's epoch and a resend flag
# 3: sample requests carry the other replay shards' inserts, batches their shard's mass, items and inserts
DEFAULT_MAX_BYTES = 64 * 2**20

STEP_FIRST, STEP_MID, STEP_LAST = S.STEP_FIRST, S.STEP_MID, S.STEP_LAST  # the spec's; senders import them here

# Reasons a message is rejected (the label values of the reject counters).
# semantic limits (common/limits.py): well formed, but not what a run could have sent
SEMANTIC_REASONS = ("reward", "action", "pos", "depth", "order", "stream", "priority", "weights")
REASONS = ("size", "msgpack", "version", "kind", "fields", "dtype", "shape", "nonfinite", "range", "signature",
           *SEMANTIC_REASONS)


class WireError(ValueError):
    """Bad input on the wire. `reason` is one of REASONS; the message says what was wrong."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason


# ---- signed messages (transport.weights_key_file) -------------------------------------------

MAC_BYTES = 32  # HMAC-SHA256


def seal(raw: bytes, key: bytes) -> bytes:
    """`raw` followed by its HMAC-SHA256 under `key`: who lacks the key cannot make a message verify."""
    return raw + hmac.new(key, raw, hashlib.sha256).digest()


def unseal(raw: bytes, key: bytes) -> bytes:
    """The message `seal` signed; WireError("signature") for an unsigned, altered or foreign-key one."""
    if len(raw) < MAC_BYTES:
        raise WireError("signature", f"{len(raw)} bytes: shorter than a signature")
    body, mac = raw[:-MAC_BYTES], raw[-MAC_BYTES:]
    if not hmac.compare_digest(mac, hmac.new(key, body, hashlib.sha256).digest()):
        raise WireError("signature", "not signed with this run's weights key")
    return body


class RejectLog:
    """Counts rejected messages by reason and logs them without letting a flood flood the log:
    the first of each reason at once, then at most one line per reason every `every_s`, saying
    how many went unlogged in between."""

    def __init__(self, logger: logging.Logger, endpoint: str, every_s: float = 10.0):
        self.log, self.endpoint, self.every_s = logger, endpoint, every_s
        self.counts: dict[str, int] = {}
        self._last: dict[str, float] = {}
        self._unlogged: dict[str, int] = {}
        self._lock = threading.Lock()

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def __call__(self, e: WireError) -> None:
        now = time.monotonic()
        with self._lock:
            self.counts[e.reason] = self.counts.get(e.reason, 0) + 1
            if now - self._last.get(e.reason, -float("inf")) < self.every_s:
                self._unlogged[e.reason] = self._unlogged.get(e.reason, 0) + 1
                return
            self._last[e.reason], quiet = now, self._unlogged.pop(e.reason, 0)
        more = f" (and {quiet} more like it in the last {self.every_s:.0f}s)" if quiet else ""
        self.log.warning("rejected %s message: %s%s", self.endpoint, e, more)


@dataclass(frozen=True)
class Arr:
    """An array field: exact dtype, shape of ints and named dims (str), optional finite check."""
    dtype: str
    shape: tuple
    finite: bool = True
    max_dim: int = 1 << 20


@dataclass(frozen=True)
class Num:
    type: type  # int or float
    lo: float = float("-inf")
    hi: float = float("inf")


@dataclass(frozen=True)
class Str:
    max_len: int = 256


@dataclass(frozen=True)
class ArrMap:
    """A map name -> array of one dtype with free shapes (e.g. a network's state dict)."""
    dtype: str
    max_items: int = 512
    max_rank: int = 6


@dataclass(frozen=True)
class NumMap:
    """A map name -> finite number (stats, heartbeats)."""
    max_items: int = 256


@dataclass(frozen=True)
class Schema:
    kind: str
    fields: dict = field(default_factory=dict)


def _arr(dtype: np.dtype, shape: tuple, *lead: str | int) -> Arr:
    """An array field of `dtype` (little-endian on the wire) and per-item `shape`, after `lead` dims."""
    return Arr(np.dtype(dtype).newbyteorder("<").str, (*lead, *shape))


def _row(f: S.RowField, *lead: str | int) -> Arr:
    return _arr(f.dtype, f.shape, *lead)


Schemas = dict[str, Schema]  # message kind -> its schema, as `make_schemas` builds them


# A service's counters, the answer to its stats query (`Keys.stats`): also what `sesa health` asks for.
STATS = Schema("stats", {"service": Str(64), "values": NumMap()})


def make_schemas(spec: S.Spec) -> Schemas:
    """Every message kind of the data plane, with shapes taken from the observation spec."""
    k = spec.frame_stack
    depth, pos = spec.row(S.DEPTH_MM), spec.row(S.VECTOR)
    i64 = Num(int, 0, 2**63 - 1)
    schemas = [
        Schema("transitions", {
            "actor": Str(), "seq": i64, "held_from": i64, "env": Num(int, 0, 2**31 - 1),
            **{f.name: _row(f, "N") for f in spec.row_signature},
        }),
        Schema("ack", {"actor": Str(), "seq": Num(int, -1, 2**63 - 1), "epoch": i64, "resend": Num(int, 0, 1)}),
        Schema("watermark_request", {"actor": Str()}),
        # truth_mm: M = 0 frames, or M = N ground-truth maps for the server's oracle mode (ablation)
        Schema("depth_request", {"id": i64, "rgb": _arr(spec[S.RGB].dtype, spec[S.RGB].shape, "N"),
                                 "truth_mm": _row(depth, "M")}),
        Schema("depth_reply", {"id": i64, "depth_mm": _row(depth, "N")}),
        # learner: the asking learner's incarnation; drawn: the samples behind its state so far (its
        # checkpoint's plus those it received since), which the rate limiter takes on from a new asker;
        # others: the other replay shards' inserts as the asker last heard them (0: one server); a shard is
        # asked for 0 items when it is to send only its numbers (services/replay/shards.py)
        Schema("sample_request", {"batch_size": Num(int, 0, 1 << 16), "learner": Str(64), "drawn": i64,
                                  "others": i64}),
        # mass, items, min_mass, inserts: the server's table (sum and smallest positive leaf, 0 when none) and
        # rate limiter as it drew the batch, so shards drawn as one table give that table's probabilities
        Schema("batch", {
            "mass": Num(float, 0.0, 1e300), "items": i64, "min_mass": Num(float, 0.0, 1e300), "inserts": i64,
            "key": Arr("<i8", ("B",)), "prob": Arr("<f8", ("B",)), "weight": Arr("<f4", ("B",)),
            "frames": _row(depth, "B", k + 1), "pos": _row(pos, "B"),
            "action": _row(spec.row(S.ACTION), "B"), "reward": _row(spec.row(S.REWARD), "B"),
            "done": _row(spec.row(S.TERMINATED), "B"), "next_pos": _row(pos, "B"),
        }),
        Schema("priorities", {"key": Arr("<i8", ("B",)), "priority": Arr("<f8", ("B",))}),
        Schema("weights", {"version": i64, "variant": Str(32), "params": ArrMap("<f4")}),
        STATS,
        Schema("error", {"reason": Str(32), "message": Str(1024)}),
    ]
    return {s.kind: s for s in schemas}


def _pack_array(name: str, a: np.ndarray, spec: Arr | ArrMap) -> dict:
    a = np.asarray(a)
    want = np.dtype(spec.dtype)
    if a.dtype != want:
        raise WireError("dtype", f"field {name!r}: expected {want.str}, got {a.dtype.str}")
    a = np.ascontiguousarray(a)
    return {"d": want.str, "s": list(a.shape), "b": a.data if a.size else b""}  # packed without a copy


def encode(schema: Schema, body: dict[str, Any]) -> bytes:
    """Check `body` against `schema` and pack it; raises WireError on a mismatch (sender bug)."""
    out: dict[str, Any] = {"v": SCHEMA_VERSION, "k": schema.kind}
    _check_names(schema, body)
    for name, fs in schema.fields.items():
        value = body[name]
        if isinstance(fs, Arr):
            out[name] = _pack_array(name, value, fs)
        elif isinstance(fs, ArrMap):
            out[name] = {str(n): _pack_array(f"{name}.{n}", _check_finite(f"{name}.{n}", np.asarray(a)), fs)
                         for n, a in value.items()}
        elif isinstance(fs, Num):
            out[name] = fs.type(value)
        elif isinstance(fs, NumMap):
            out[name] = {str(n): _number(f"{name}.{n}", v) for n, v in value.items()}
        else:
            out[name] = str(value)
    dims: dict[str, int] = {}
    for name, fs in schema.fields.items():  # the sender is held to the receiver's checks
        if isinstance(fs, Arr):
            _check_array(name, np.asarray(body[name]), fs, dims)
    return msgpack.packb(out, use_bin_type=True)


def _check_names(schema: Schema, msg: dict) -> None:
    have = set(msg) - {"v", "k"}
    want = set(schema.fields)
    if have != want:
        missing, extra = sorted(want - have), sorted(have - want)
        raise WireError("fields", f"{schema.kind}: missing {missing}, unexpected {extra}")


def _unpack(raw: bytes, max_bytes: int) -> Any:
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        raise WireError("msgpack", f"expected bytes, got {type(raw).__name__}")
    if len(raw) > max_bytes:
        raise WireError("size", f"{len(raw)} bytes exceeds the limit of {max_bytes}")

    def no_ext(code, data):
        raise WireError("msgpack", f"extension type {code} is not allowed")

    try:
        return msgpack.unpackb(bytes(raw), raw=False, strict_map_key=True, use_list=True,
                               ext_hook=no_ext, max_bin_len=max_bytes, max_str_len=1 << 16,
                               max_array_len=1 << 16, max_map_len=1 << 12)
    except WireError:
        raise
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise WireError("msgpack", f"undecodable payload ({type(e).__name__}: {e})") from None


def _unpack_array(name: str, obj: Any, dtype: str, max_rank: int) -> np.ndarray:
    if not isinstance(obj, dict) or set(obj) != {"d", "s", "b"}:
        raise WireError("fields", f"field {name!r}: not an encoded array")
    want = np.dtype(dtype)
    if obj["d"] != want.str:
        raise WireError("dtype", f"field {name!r}: expected {want.str}, got {obj['d']!r}")
    shape = obj["s"]
    if (not isinstance(shape, list) or len(shape) > max_rank
            or not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d < 1 << 31 for d in shape)):
        raise WireError("shape", f"field {name!r}: invalid shape {shape!r}")
    data = obj["b"]
    if not isinstance(data, bytes):
        raise WireError("fields", f"field {name!r}: array data is not binary")
    if len(data) != int(np.prod(shape, dtype=np.int64)) * want.itemsize:
        raise WireError("shape", f"field {name!r}: {len(data)} bytes do not match shape {shape}")
    return np.frombuffer(data, dtype=want).reshape(shape)


def _number(name: str, v: Any) -> int | float:
    if isinstance(v, (np.integer, np.floating)):
        v = v.item()
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise WireError("fields", f"field {name!r}: expected a number, got {type(v).__name__}")
    if v != v or v in (float("inf"), float("-inf")):
        raise WireError("nonfinite", f"field {name!r}: {v!r}")
    return v


def _check_finite(name: str, a: np.ndarray) -> np.ndarray:
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise WireError("nonfinite", f"field {name!r}: contains NaN or inf")
    return a


def _check_array(name: str, a: np.ndarray, fs: Arr, dims: dict[str, int]) -> np.ndarray:
    """Shape against the schema (named dims bind on first use), and finiteness of floats."""
    if a.ndim != len(fs.shape):
        raise WireError("shape", f"field {name!r}: rank {a.ndim}, expected {len(fs.shape)}")
    for got, want in zip(a.shape, fs.shape):
        if isinstance(want, str):
            if got > fs.max_dim:
                raise WireError("shape", f"field {name!r}: dimension {got} exceeds {fs.max_dim}")
            want = dims.setdefault(want, got)
        if got != want:
            raise WireError("shape", f"field {name!r}: shape {a.shape} does not match {fs.shape} (with {dims})")
    return _check_finite(name, a) if fs.finite else a


def _validate(schema: Schema, msg: Any) -> dict[str, Any]:
    if not isinstance(msg, dict):
        raise WireError("fields", "message is not a map")
    if msg.get("v") != SCHEMA_VERSION:
        raise WireError("version", f"schema version {msg.get('v')!r}, this build speaks {SCHEMA_VERSION}")
    if msg.get("k") != schema.kind:
        raise WireError("kind", f"expected a {schema.kind!r} message, got {msg.get('k')!r}")
    _check_names(schema, msg)
    out: dict[str, Any] = {}
    dims: dict[str, int] = {}
    for name, fs in schema.fields.items():
        value = msg[name]
        if isinstance(fs, Arr):
            out[name] = _check_array(name, _unpack_array(name, value, fs.dtype, len(fs.shape)), fs, dims)
        elif isinstance(fs, ArrMap):
            if not isinstance(value, dict) or len(value) > fs.max_items:
                raise WireError("fields", f"field {name!r}: expected a map of at most {fs.max_items} arrays")
            out[name] = {n: _check_finite(f"{name}.{n}", _unpack_array(f"{name}.{n}", a, fs.dtype, fs.max_rank))
                         for n, a in value.items()}
        elif isinstance(fs, NumMap):
            if not isinstance(value, dict) or len(value) > fs.max_items:
                raise WireError("fields", f"field {name!r}: expected a map of at most {fs.max_items} numbers")
            out[name] = {n: _number(f"{name}.{n}", v) for n, v in value.items()}
        elif isinstance(fs, Num):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if fs.type is int and not isinstance(value, int):
                ok = False
            if not ok:
                raise WireError("fields", f"field {name!r}: expected {fs.type.__name__}, got {type(value).__name__}")
            if value != value or not (fs.lo <= value <= fs.hi):
                raise WireError("range", f"field {name!r}={value!r} outside [{fs.lo}, {fs.hi}]")
            out[name] = value
        else:
            if not isinstance(value, str) or len(value) > fs.max_len:
                raise WireError("fields", f"field {name!r}: expected a string of at most {fs.max_len} chars")
            out[name] = value
    return out


def decode(schema: Schema, raw: bytes, max_bytes: int = DEFAULT_MAX_BYTES) -> dict[str, Any]:
    """Bytes from the network -> checked fields (read-only numpy views). Raises WireError only."""
    return _validate(schema, _unpack(raw, max_bytes))


def decode_one_of(schemas: tuple[Schema, ...], raw: bytes, max_bytes: int = DEFAULT_MAX_BYTES
                  ) -> tuple[str, dict[str, Any]]:
    """(kind, checked fields) of a message that may be any of `schemas` (e.g. a batch or an error
    reply), unpacked once: a 5 MB batch is not read twice to learn its kind. Raises WireError only."""
    msg = _unpack(raw, max_bytes)
    kind = msg.get("k") if isinstance(msg, dict) else None
    for schema in schemas:
        if schema.kind == kind:
            return kind, _validate(schema, msg)
    raise WireError("kind", f"expected one of {[s.kind for s in schemas]}, got {kind!r}")


def peek_kind(raw: bytes, max_bytes: int = DEFAULT_MAX_BYTES) -> str:
    """The kind of a message (for endpoints that accept several); raises WireError."""
    msg = _unpack(raw, max_bytes)
    if not isinstance(msg, dict) or not isinstance(msg.get("k"), str):
        raise WireError("kind", "message has no kind")
    return msg["k"]
