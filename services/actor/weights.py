"""The actor side of the weight broadcast: the newest policy weights, checked before use."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from common.networks import Policy, load_policy_params
from common.spec import Spec
from common.transport import Keys
from common import metrics as M
from common.limits import WEIGHT_ABS_MAX
from common.wire import MAC_BYTES, REASONS, RejectLog, WireError, decode, make_schemas, unseal

log = logging.getLogger("sesa.actor")
QUEUE = 256  # weights messages Zenoh holds for the actor between two reads (then the oldest go)
POLL_S = 0.01  # the reader's pause when the ring is empty


class WeightsListener:
    """Keeps the newest `weights` message whose variant, names and shapes fit our policy.

    Anything else (wrong variant or shapes, older version, bad bytes, and with a `key`
    (transport.weights_key_file) a missing or wrong signature) is counted and ignored: an actor
    keeps acting with the last good weights.

    Messages wait in Zenoh's own ring buffer and are read by a thread of ours, not in a Zenoh
    callback: a Python callback needs the interpreter lock, which the env loop holds, so a flood of
    weights would stall the session's receive path, and the depth replies behind it. The ring never
    blocks the sender; the thread reads it while the actor waits (depth replies, acks), so the
    ring fills only if the thread is starved for QUEUE messages' time. A read that finds the ring
    full counts an `overflows` (the oldest unread may be gone; only the newest weights matter).
    The thread polls (`try_recv`): undeclaring a subscriber while another thread waits in its
    blocking `recv` aborts the process (zenoh 1.10: "Already borrowed").
    """

    def __init__(self, session: zenoh.Session, keys: Keys, spec: Spec, policy: Policy, variant: str,
                 max_bytes: int, metrics: M.Metrics | None = None, key: bytes | None = None, average: bool = False):
        """`average`: the policy average's stream (`Keys.weights_average`), not the last weights'."""
        self.schema = make_schemas(spec)["weights"]
        self.variant, self.max_bytes, self.metrics, self.key, self.average = variant, max_bytes, metrics, key, average
        self.shapes = {k: tuple(v.shape) for k, v in policy.state_dict().items()}
        self.rejects = RejectLog(log, "weights")
        if metrics is not None:
            metrics.zeros(M.WIRE_REJECTS, endpoint=["weights"], reason=REASONS)
        self.overflows = 0
        self._latest: tuple[int, dict[str, np.ndarray], float] | None = None  # swapped whole: no lock
        self._sub = session.declare_subscriber(keys.weights_average if average else keys.weights,
                                               zenoh.handlers.RingChannel(QUEUE))
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name="weights-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        logged = -float("inf")
        while not self._stop.is_set():
            n = 0
            while (sample := self._sub.try_recv()) is not None:
                self._take(sample.payload.to_bytes())
                n += 1
            if n >= QUEUE:
                self.overflows += 1
                if time.monotonic() - logged >= 10.0:  # at most one line per 10 s in a flood
                    logged = time.monotonic()
                    log.warning("weights: %d messages unread at once, the oldest may have been dropped "
                                "(%d times so far)", n, self.overflows)
            if not n:
                self._stop.wait(POLL_S)

    def _take(self, raw: bytes) -> None:
        try:
            if self.key is not None:
                if len(raw) > self.max_bytes + MAC_BYTES:  # before hashing it
                    raise WireError("size", f"{len(raw)} bytes > {self.max_bytes} (+ signature)")
                raw = unseal(raw, self.key)
            msg = decode(self.schema, raw, self.max_bytes)
            if msg["variant"] != self.variant:
                raise WireError("fields", f"variant {msg['variant']!r}, this actor runs {self.variant!r}")
            shapes = {k: tuple(v.shape) for k, v in msg["params"].items()}
            if shapes != self.shapes:
                raise WireError("shape", "weights do not fit this policy")
            if (big := max((float(np.abs(v).max(initial=0.0)) for v in msg["params"].values()), default=0.0)) \
                    > WEIGHT_ABS_MAX:  # finite (the decoder checks) but no training run's (common/limits.py)
                raise WireError("weights", f"a weight of magnitude {big:.3g} > {WEIGHT_ABS_MAX:g}")
        except WireError as e:
            self.rejects(e)
            if self.metrics is not None:
                self.metrics(M.WIRE_REJECTS, endpoint="weights", reason=e.reason).inc()
            return
        if self._latest is None or msg["version"] > self._latest[0]:
            self._latest = (msg["version"], msg["params"], time.monotonic())

    @property
    def latest_version(self) -> int:
        """The newest version received (-1 before any)."""
        latest = self._latest
        return -1 if latest is None else latest[0]

    def apply_newer(self, policy: Policy, version: int) -> tuple[int, float | None]:
        """Load weights newer than `version` into `policy`; returns (version now, received at)."""
        latest = self._latest
        if latest is None or latest[0] <= version:
            return version, None
        load_policy_params(policy, latest[1])
        return latest[0], latest[2]

    def close(self) -> None:
        self._stop.set()
        self._reader.join()
        self._sub.undeclare()
