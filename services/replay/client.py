"""Clients of the replay server: `ReplayClient` for the learner, `TransitionWriter` for actors."""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from typing import Any, Callable, Protocol

import numpy as np
import zenoh

from common.spec import Spec
from common.transport import Keys, reliable_publisher, request
from common.wire import WireError, decode, decode_one_of, encode, make_schemas

log = logging.getLogger("sesa.replay")


class ReplayNotReady(RuntimeError):
    """The server answered, but has no batch yet (minimum size or rate limit); try again."""


class ReplayClient:
    """sample / update_priorities / stats over Zenoh. Every call has a timeout."""

    def __init__(self, session: zenoh.Session, keys: Keys, spec: Spec, timeout_s: float = 10.0):
        self.session, self.keys, self.timeout_s = session, keys, timeout_s
        self.schemas = make_schemas(spec)
        self._prio = reliable_publisher(session, keys.priorities)

    def _query(self, key: str, payload: bytes | None) -> bytes:
        if (raw := request(self.session, key, payload, self.timeout_s)) is None:
            raise TimeoutError(f"no reply from {key} within {self.timeout_s}s")
        return raw

    def sample(self, batch_size: int, learner: str, drawn: int, others: int = 0) -> dict[str, np.ndarray]:
        """A batch for `learner` (an incarnation id), which has drawn `drawn` samples so far (`others`: the
        other replay shards' inserts, services/replay/shards.py)."""
        raw = self._query(self.keys.sample, sample_request(self.schemas, batch_size, learner, drawn, others))
        return _batch_or_raise(self.schemas, raw)

    def update_priorities(self, keys: np.ndarray, priorities: np.ndarray) -> None:
        self._prio.put(encode(self.schemas["priorities"], {"key": np.asarray(keys, np.int64),
                                                           "priority": np.asarray(priorities, np.float64)}))

    def stats(self) -> dict:
        return decode(self.schemas["stats"], self._query(self.keys.stats(self.keys.replay_service), None))["values"]

    def watermark(self, actor: str) -> int:
        """The highest sequence number of `actor` the server has stored (-1: none)."""
        raw = self._query(self.keys.watermark, encode(self.schemas["watermark_request"], {"actor": actor}))
        kind, body = decode_one_of((self.schemas["ack"], self.schemas["error"]), raw)
        if kind == "error":
            raise WireError("fields", body["message"])
        return body["seq"]


class LocalReplayClient:
    """The ReplayClient interface over an in-process server: the same wire bytes, no transport.

    For serial mode and tests (Sample Factory's serial mode): every message is still encoded
    and decoded, so the checks are the ones the Zenoh path runs.
    """

    def __init__(self, server):
        self.server = server
        self.schemas = server.schemas

    def sample(self, batch_size: int, learner: str, drawn: int, others: int = 0) -> dict[str, np.ndarray]:
        raw = self.server.handle_sample(sample_request(self.schemas, batch_size, learner, drawn, others))
        return _batch_or_raise(self.schemas, raw)

    def update_priorities(self, keys: np.ndarray, priorities: np.ndarray) -> None:
        self.server.handle_priorities(encode(self.schemas["priorities"], {
            "key": np.asarray(keys, np.int64), "priority": np.asarray(priorities, np.float64)}))

    def stats(self) -> dict:
        return self.server.stats()


class ChunkWriter(Protocol):
    """What an actor's adders send through (services/actor/adder.AckWindow): `TransitionWriter`
    over Zenoh, `LocalTransitionWriter` in-process, a test's fake."""

    next_seq: int  # the sequence number the next chunk gets
    acked: int     # the highest one the server acknowledged
    resent: int    # chunks sent again so far

    def send(self, env: int, rows: dict[str, np.ndarray]) -> int:
        """Send one chunk of `env`'s rows; its sequence number."""

    def wait_acked(self, seq: int, timeout_s: float) -> bool:
        """One wait, up to `timeout_s`, for `seq` to be acknowledged (no recovery)."""

    def recover(self, timeout_s: float) -> str:
        """Ask the server where the sequence stands, resend what it lacks: 'alive', 'restarted' or 'down'."""


class LocalTransitionWriter:
    """TransitionWriter's interface (`ChunkWriter`) over an in-process server (serial mode, the collect bench)."""

    def __init__(self, server, actor: str, next_seq: int = 0):
        self.server, self.actor, self.next_seq = server, actor, next_seq
        self.acked = next_seq - 1
        self.resent = 0  # a synchronous insert is never lost in between

    def send(self, env: int, rows: dict[str, np.ndarray]) -> int:
        seq = self.next_seq  # a synchronous call stores or refuses at once: nothing to hold
        raw = encode(self.server.schemas["transitions"], {"actor": self.actor, "seq": seq, "held_from": seq,
                                                          "env": env, **rows})
        done = self.server.handle_insert(raw)
        if done is not None:
            self.acked = decode(self.server.schemas["ack"], done[1])["seq"]
        self.next_seq += 1
        return seq

    def wait_acked(self, seq: int, timeout_s: float) -> bool:
        return self.acked >= seq

    def recover(self, timeout_s: float) -> str:
        return "alive"


def sample_request(schemas: dict, batch_size: int, learner: str, drawn: int, others: int = 0) -> bytes:
    return encode(schemas["sample_request"], {"batch_size": batch_size, "learner": learner, "drawn": drawn,
                                              "others": others})


def _batch_or_raise(schemas: dict, raw: bytes) -> dict[str, np.ndarray]:
    kind, body = decode_one_of((schemas["batch"], schemas["error"]), raw)
    if kind == "error":
        if body["reason"] == "not_ready":
            raise ReplayNotReady(body["message"])
        raise WireError(body["reason"], f"replay refused the request: {body['message']}")
    return body


class Prefetcher:
    """Keeps up to `depth` sample queries in flight so the learner rarely waits for a batch.

    Each worker thread loops query -> queue; `get()` takes the oldest ready batch. A server
    that is not ready yet is retried with a short pause (counted in `not_ready`); a timed-out or
    refused query too (counted in `errors`, the last one kept for `get()`'s message).

    Every query names this prefetcher's incarnation (`learner`, new per instance) and the samples
    drawn so far (`drawn`: those behind the restored learner state plus every batch received since):
    a replay server's rate limiter takes that count on whenever the asker changes, so a restarted
    learner or replay server goes on at the run's ratio, not at a snapshot's stale count.

    `prepare`, if given, is applied to each batch in the worker thread before it is queued (the learner's
    copy into pinned memory and onto its device: services/learner/feed.py), and `get()` returns its result.
    """

    def __init__(self, client: "ReplayClient | LocalReplayClient", batch_size: int, depth: int = 2,
                 retry_s: float = 0.05, drawn: int = 0, prepare: Callable[[dict], Any] | None = None):
        self.client, self.batch_size, self.retry_s, self.prepare = client, batch_size, retry_s, prepare
        self.learner, self.drawn = uuid.uuid4().hex, drawn
        self.ready: queue.Queue = queue.Queue(maxsize=depth)
        self.not_ready = 0
        self.errors = 0
        self.last_error: BaseException | None = None
        self._count_lock = threading.Lock()  # `depth` threads count into the same fields
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._run, name=f"prefetch-{i}", daemon=True) for i in range(depth)]
        for t in self._threads:
            t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                batch = self.client.sample(self.batch_size, self.learner, self.drawn)
                with self._count_lock:
                    self.drawn += self.batch_size
            except ReplayNotReady:
                with self._count_lock:
                    self.not_ready += 1
                self._stop.wait(self.retry_s)
                continue
            except (TimeoutError, WireError) as e:  # surfaced to the caller of get()
                with self._count_lock:
                    self.errors, self.last_error = self.errors + 1, e
                self._stop.wait(self.retry_s)
                continue
            if self.prepare is not None:
                try:
                    batch = self.prepare(batch)
                except Exception as e:  # noqa: BLE001  (kept for get()'s message, as a failed query is)
                    with self._count_lock:
                        self.errors, self.last_error = self.errors + 1, e
                    self._stop.wait(self.retry_s)
                    continue
            while not self._stop.is_set():
                try:
                    self.ready.put(batch, timeout=0.1)
                    break
                except queue.Full:
                    pass

    def get(self, timeout_s: float) -> Any:
        """The next batch; raises TimeoutError (with the last error seen, if any) when none comes."""
        try:
            return self.ready.get(timeout=timeout_s)
        except queue.Empty:
            last = f" ({self.errors} errors, the last: {self.last_error})" if self.errors else ""
            raise TimeoutError(f"no batch within {timeout_s}s{last}") from None

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5)


class TransitionWriter:
    """Publishes seq-numbered `transitions` chunks for one actor; nothing is lost while it lives.

    This is the wire side of the insert protocol: sequence numbers, `held_from`, the outbox,
    epochs. Every chunk stays in the outbox until acknowledged. Resends, in sequence order,
    happen on the caller's thread: when an ack asks for them (the server got a chunk ahead of a
    missing one), when an ack shows a new server epoch (a restarted server), and when `recover()`
    finds either. The Zenoh callback only records what it heard. How many chunks may be
    unacknowledged (`actor.ack_window`) and when to call `recover()` (after each
    `actor.ack_timeout_s` without an ack) are the caller's: an actor's `AckWindow`
    (services/actor/adder.py), the one loop that waits and recovers.

    A server that holds nothing of this stream takes it only from seq 0 (services/replay/server.py
    `_check_stream`): when `recover()` finds one (restarted with neither snapshot nor log) while this
    writer is past seq 0, the stream starts again there. On the wire a chunk's seq is its own minus
    `base`; the caller's sequence numbers (the adders', the window's) go on unchanged.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, spec: Spec, actor: str, next_seq: int = 0):
        self.actor, self.next_seq, self.session, self.keys = actor, next_seq, session, keys
        self.schemas = make_schemas(spec)
        self.acked = next_seq - 1  # a writer resuming after the server's watermark starts fully acked
        self.outbox: dict[int, bytes] = {}  # seq -> payload, sent and not yet acknowledged, oldest first
        self.epoch: int | None = None       # the server incarnation that sent the last ack
        self.resent = 0
        self._resend_after: int | None = None  # set when the server wants chunks after this seq again
        self.base = 0  # own seq - wire seq: where the stream started again on a server that lost it
        self.lost = 0  # chunks acknowledged by a server that then lost them (restarted with no state)
        self._epochs: set[int] = set()  # every server incarnation heard from
        self._stale_epochs: set[int] = set()  # those numbering this stream before it started again
        self._cond = threading.Condition()
        self._pub = reliable_publisher(session, keys.transitions(actor))
        self._sub = session.declare_subscriber(keys.acks(actor), self._on_ack)

    def _on_ack(self, sample) -> None:
        try:
            ack = decode(self.schemas["ack"], sample.payload.to_bytes(), 4096)
        except WireError:
            return
        with self._cond:
            self._heard(ack)

    def _heard(self, ack: dict) -> None:
        """Take in an ack or watermark reply (caller holds the lock)."""
        if ack["epoch"] in self._stale_epochs:  # a late ack in the numbering before the restart
            return
        restarted = self.epoch is not None and ack["epoch"] != self.epoch
        self.epoch = ack["epoch"]
        self._epochs.add(self.epoch)
        upto = ack["seq"] + self.base
        self.acked = max(self.acked, upto)
        for seq in [s for s in self.outbox if s <= upto]:
            del self.outbox[seq]
        if ack["resend"] or restarted:
            self._resend_after = upto
        self._cond.notify_all()

    def _start_again(self, epoch: int) -> None:
        """Server `epoch` holds nothing of this stream: it starts again at wire seq 0 with the oldest chunk
        still held (caller holds the lock). What was acknowledged before is gone with the server's state."""
        first = min(self.outbox, default=self.next_seq)
        lost = first - self.base  # every chunk before the oldest held one was acknowledged
        if lost <= 0:
            return  # numbered from wire seq 0 already
        self.lost += lost
        self._stale_epochs |= self._epochs
        self.base = first
        for seq, payload in self.outbox.items():
            msg = dict(decode(self.schemas["transitions"], payload, len(payload)))
            msg.update(seq=seq - first, held_from=0)
            self.outbox[seq] = encode(self.schemas["transitions"], msg)
        log.warning("%s: the replay server holds nothing of this stream (restarted with neither snapshot nor "
                    "log): it starts again at seq 0 with chunk %d; %d acknowledged chunks are lost",
                    self.actor, first, lost)

    def _resend_if_asked(self) -> None:
        with self._cond:
            after, self._resend_after = self._resend_after, None
            todo = [p for s, p in self.outbox.items() if after is not None and s > after]
        for payload in todo:
            self._pub.put(payload)
        self.resent += len(todo)

    def send(self, env: int, rows: dict[str, np.ndarray]) -> int:
        """Publish one chunk (blocks under backpressure); returns its sequence number."""
        self._resend_if_asked()  # what the server is missing goes first: it stores in sequence
        seq = self.next_seq
        with self._cond:
            held, base = min(self.outbox, default=seq), self.base
        payload = encode(self.schemas["transitions"], {"actor": self.actor, "seq": seq - base,
                                                       "held_from": held - base, "env": env, **rows})
        with self._cond:
            self.outbox[seq] = payload
        self._pub.put(payload)
        self.next_seq += 1
        return seq

    def wait_acked(self, seq: int, timeout_s: float) -> bool:
        """Until `seq` is acknowledged (resending whatever the server asks for meanwhile), or timeout;
        one wait, no recovery (`AckWindow.wait_stored` recovers between waits)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._resend_if_asked()
            with self._cond:
                if self.acked >= seq:
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                if self._resend_after is None:
                    self._cond.wait(left)

    def recover(self, timeout_s: float) -> str:
        """After an ack timeout: ask the server where this actor's sequence stands.

        'down' (no answer: keep waiting), 'restarted' (a new epoch, or none heard before:
        everything after its watermark is resent), or 'alive' (same epoch: if the server says
        nothing is queued there, what it lacks was lost on the way and is resent; a busy server
        is left to catch up).
        """
        raw = request(self.session, self.keys.watermark,
                      encode(self.schemas["watermark_request"], {"actor": self.actor}), timeout_s)
        if raw is None:
            return "down"
        try:
            _, ack = decode_one_of((self.schemas["ack"],), raw, 4096)
        except WireError as e:
            if e.reason == "kind":  # an error reply (or another kind): no watermark to go by
                return "down"
            raise
        with self._cond:
            if ack["epoch"] in self._stale_epochs:
                return "alive"  # a late reply in the numbering before the restart: ask again later
            restarted = ack["epoch"] != self.epoch  # or never heard from: resend all it lacks
            if restarted and ack["seq"] == -1:
                self._start_again(ack["epoch"])
            self._heard(ack)  # a resend flag (nothing queued at the server) asks for the rest
            if restarted:
                self._resend_after = ack["seq"] + self.base
        self._resend_if_asked()
        return "restarted" if restarted else "alive"

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()
