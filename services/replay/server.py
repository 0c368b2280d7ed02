"""The prioritized replay server: Zenoh endpoints around one `Table`.

Endpoints (keys from `common.transport.Keys`):
- `replay/insert/<actor>`  subscriber, wire `transitions`; acked on `replay/ack/<actor>` with the
  sender's watermark (the highest sequence number stored; chunks are stored strictly in
  sequence: one that arrives ahead of a missing chunk its sender still holds is not stored, and
  the ack asks for a resend from the watermark). Acks carry this server's epoch (random per
  start), so a sender notices a restart.
- `replay/sample`          queryable, wire `sample_request` -> `batch` (or `error` "not_ready").
- `replay/priorities`      subscriber, wire `priorities`.
- `stats/replay`           queryable -> wire `stats`.

Durability: an accepted chunk goes to the write-ahead log (services/replay/wal.py) before it
is stored and acknowledged; a snapshot rotates the log. On start the newest good snapshot is
restored and the log written after it replayed, so a killed server loses nothing it acked.

Inserts and queries use two Zenoh sessions: an insert that waits for the rate limiter blocks
its session's receive path (that is how backpressure reaches the actors: their reliable,
blocking publishers stall), and sample queries must still get through on the other one.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from pathlib import Path

import numpy as np

from common import metrics as M
from common.build import Built, build
from common.config import Config, ReplayConfig, TransportConfig
from common.durable import CorruptFileError
from common.episodes import EpisodeFormatError
from common.health import declare_stats
from common.limits import RowLimits, priority_cap
from common.spec import Spec, episode_rows
from common.transport import KEY_SEGMENT, Keys, close_session, open_session, reliable_publisher
from common.wire import (DEFAULT_MAX_BYTES, REASONS, STEP_FIRST, STEP_LAST, RejectLog, Schemas, WireError, decode,
                         encode)
from services.replay.rate_limiter import RateLimiter
from services.replay.snapshot import latest_good_snapshot, save_snapshot
from services.replay.table import Table
from services.replay.wal import ReplayReport, WriteAheadLog, read_segments

log = logging.getLogger("sesa.replay")


class ReplayServer:
    """Transport-free core: `handle_*` take wire bytes and return wire bytes (tests call them directly)."""

    def __init__(self, r: ReplayConfig, table: Table, schemas: Schemas, metrics: M.Metrics, seed: int,
                 max_message_bytes: int = DEFAULT_MAX_BYTES, wal: WriteAheadLog | None = None,
                 limits: RowLimits | None = None, window: int | None = None, priority_cap: float = float("inf")):
        """`limits`: the rows' semantic bounds (common/limits.py; None: none checked); `window`: the most
        chunks a sender may have unacknowledged (actor.ack_window), so a sequence number beyond a
        stream's watermark plus it, or a gap the server knows cannot be, is refused (None: not
        checked); `priority_cap`: the largest priority taken."""
        self.r, self.table, self.schemas, self.metrics, self.wal = r, table, schemas, metrics, wal
        self.limits, self.window, self.priority_cap = limits, window, priority_cap
        self.max_message_bytes = max_message_bytes
        self.limiter = RateLimiter(r.min_size, r.samples_per_insert, r.error_buffer)
        self.rng = np.random.default_rng(seed + 7)
        self.cond = threading.Condition()
        self.watermarks: dict[str, int] = {}
        # streams whose watermark is what their sender was acknowledged: stored in this incarnation, or
        # restored with the write-ahead log after the snapshot (a snapshot alone may be behind its acks)
        self.exact: set[str] = set()
        self.counts = {"gaps": 0, "duplicates": 0, "out_of_order": 0, "rejected": 0, "inserted_chunks": 0,
                       "sampled_batches": 0, "not_ready": 0}
        self.restored: dict = {}
        self.learner: str | None = None  # the incarnation whose sample count the rate limiter holds
        self._reject_logs = {e: RejectLog(log, e) for e in ("insert", "sample", "priorities", "watermark")}
        metrics.zeros(M.WIRE_REJECTS, endpoint=self._reject_logs, reason=REASONS)
        self.wal_from = 0  # the first log segment the restored snapshot does not cover
        self.epoch = int.from_bytes(os.urandom(7), "little")  # this incarnation, in every ack
        self.stopping = threading.Event()
        # The run is stopping: the learner no longer samples, so inserts are admitted whatever the rate
        # limiter says, or the actors' last chunks would wait for samples that never come.
        self.draining = threading.Event()

    # ---- endpoints -----------------------------------------------------------------------
    def _reject(self, endpoint: str, e: WireError) -> None:
        with self.cond:  # the endpoints' callbacks run on several Zenoh threads
            self.counts["rejected"] += 1
        self.metrics(M.WIRE_REJECTS, endpoint=endpoint, reason=e.reason).inc()
        self._reject_logs[endpoint](e)

    def handle_insert(self, raw: bytes) -> tuple[str, bytes] | None:
        """Store one chunk; returns (actor, ack to publish), or None for a rejected message."""
        self.metrics(M.WIRE_BYTES, endpoint="insert").inc(len(raw))
        try:
            msg = decode(self.schemas["transitions"], raw, self.max_message_bytes)
            self._check_chunk(msg)
        except WireError as e:
            self._reject("insert", e)
            return None
        actor = msg["actor"]
        with self.cond:
            try:
                self._check_stream(msg)
            except WireError as e:
                self._reject("insert", e)
                return None
            verdict = self._admit(msg)
            if verdict == "duplicate":  # a resend of something already stored: drop it, ack again
                self.counts["duplicates"] += 1
                self.metrics(M.REPLAY_DUPLICATES).inc()
            elif verdict == "ahead":  # ahead of a chunk the sender still holds: have it resent
                self.counts["out_of_order"] += 1
                self.metrics(M.REPLAY_OUT_OF_ORDER).inc()
            else:
                self._wait_insert_slot()
                if self.wal is not None:
                    self.wal.append(raw)  # before the ack: an acknowledged chunk is on disk
                self._store(msg)
            ack = self._ack(actor, int(verdict == "ahead"))
        return actor, ack

    def _admit(self, msg: dict) -> str:
        """'duplicate', 'ahead' (of a missing chunk its sender still holds) or 'store' for chunk `seq`
        of its actor (caller holds the lock). Storing counts as a gap what comes before `held_from`
        and after the watermark: chunks the sender no longer has, lost for good."""
        actor, seq, held = msg["actor"], msg["seq"], msg["held_from"]
        last = self.watermarks.get(actor, -1)
        if seq <= last:
            return "duplicate"
        if seq > max(last + 1, held):
            return "ahead"
        if held > last + 1:
            self.counts["gaps"] += held - last - 1
            self.metrics(M.REPLAY_GAPS).inc(held - last - 1)
            log.warning("actor %s: sequence gap %d..%d", actor, last + 1, held - 1)
        return "store"

    def _check_stream(self, msg: dict) -> None:
        """Where a chunk may take its stream, on no one's word but the server's own state (caller holds
        the lock). A stream the server holds nothing of begins at seq 0 (held_from 0), the one start any
        writer can prove; a stranger's start elsewhere would make the real chunks duplicates. A stream
        whose watermark W is exact (stored in this incarnation, or restored with the write-ahead log)
        goes on only from W: its sender holds nothing from before W + 1 and has sent at most `window`
        chunks past W; anything else is a stranger trying to skip the real chunks (a gap) or silence
        them (a watermark far ahead). A stream restored from a snapshot alone (which may be behind
        what was acknowledged) believes its sender's held_from. Each refusal costs only its chunk."""
        actor, seq, held = msg["actor"], msg["seq"], msg["held_from"]
        if actor not in self.watermarks:
            if held != 0:
                raise WireError("stream", f"actor {actor!r}: a stream the server holds nothing of begins at "
                                          f"seq 0, not at held_from {held}")
            if self.window is not None and seq >= self.window:
                raise WireError("stream", f"actor {actor!r}: seq {seq} of a new stream is beyond seq 0 plus "
                                          f"the senders' window of {self.window}")
            return
        if self.window is None or actor not in self.exact:
            return
        last = self.watermarks[actor]
        if held > last + 1:
            raise WireError("stream", f"actor {actor!r}: held_from {held} claims chunks {last + 1}..{held - 1} "
                                      f"lost, but the server acknowledged only up to {last}")
        if seq > last + self.window:
            raise WireError("stream", f"actor {actor!r}: seq {seq} is beyond the watermark {last} plus the "
                                      f"senders' window of {self.window}")
        prev = self.table.streams.get((actor, msg["env"]), -1)
        if seq == last + 1 and prev >= 0 and self.table.live(np.array([prev]))[0] and \
                self.table.step_type[self.table.slot(np.array([prev]))[0]] == STEP_LAST and \
                msg["step_type"][0] != STEP_FIRST:  # (a FIRST after an unfinished episode: a restarted actor)
            raise WireError("order", f"actor {actor!r} env {msg['env']}: its episode ended, and this chunk "
                                     f"goes on with step_type {int(msg['step_type'][0])}, not FIRST")

    def _ack(self, actor: str, resend: int = 0) -> bytes:
        return encode(self.schemas["ack"], {"actor": actor, "seq": self.watermarks.get(actor, -1),
                                            "epoch": self.epoch, "resend": resend})

    def _store(self, msg: dict) -> None:
        """Insert a new chunk (caller holds the lock and has checked its sequence number)."""
        n = self.table.insert((msg["actor"], msg["env"]), msg)
        self.limiter.inserted(n)
        self.watermarks[msg["actor"]] = msg["seq"]
        self.exact.add(msg["actor"])
        self.counts["inserted_chunks"] += 1
        self.metrics(M.REPLAY_ROWS).inc(n)
        self.cond.notify_all()

    def _check_chunk(self, msg: dict) -> None:
        if not KEY_SEGMENT.match(msg["actor"]):
            raise WireError("fields", f"actor name {msg['actor']!r} is not a valid key segment")
        if msg["held_from"] > msg["seq"]:
            raise WireError("range", f"held_from {msg['held_from']} is after the chunk's own seq {msg['seq']}")
        n = len(msg["step_type"])
        if not 1 <= n <= self.r.max_chunk_rows:
            raise WireError("shape", f"chunk of {n} rows outside [1, {self.r.max_chunk_rows}]")
        if msg["step_type"].max() > STEP_LAST:
            raise WireError("range", "step_type must be FIRST, MID or LAST")
        if self.limits is not None:
            self.limits.check(msg)

    def _wait_insert_slot(self) -> None:
        """Block (holding nothing but the condition) until the rate limiter admits an insert."""
        t0 = time.perf_counter()
        while not self.limiter.can_insert() and not self.stopping.is_set() and not self.draining.is_set():
            self.cond.wait(0.5)
        self.metrics(M.REPLAY_INSERT_WAIT).observe(time.perf_counter() - t0)

    def handle_sample(self, raw: bytes) -> bytes:
        t0 = time.perf_counter()
        try:
            req = decode(self.schemas["sample_request"], raw, 4096)
        except WireError as e:
            self._reject("sample", e)
            return encode(self.schemas["error"], {"reason": e.reason, "message": str(e)[:1000]})
        b = req["batch_size"]
        deadline = t0 + self.r.sample_timeout_s
        with self.cond:
            if req["learner"] != self.learner:
                # A new asker: a restarted learner (its state holds only the samples behind its checkpoint)
                # or a restarted server (its snapshot's count is older than the learner's): its count is the run's.
                log.info("sampler %s with %d samples drawn (the rate limiter had %d)",
                         req["learner"], req["drawn"], self.limiter.samples)
                self.learner, self.limiter.samples = req["learner"], req["drawn"]
            while not (self.limiter.can_sample(b) and self.table.size > 0):
                left = deadline - time.perf_counter()
                if left <= 0 or self.stopping.is_set():
                    self.counts["not_ready"] += 1
                    return encode(self.schemas["error"], {"reason": "not_ready", "message": self._not_ready(b)})
                self.cond.wait(left)
            batch = self.table.sample(self.rng, b)
            self.limiter.sampled(b)
            self.counts["sampled_batches"] += 1
            self.cond.notify_all()
        self.metrics(M.REPLAY_SAMPLED).inc(b)
        out = encode(self.schemas["batch"], batch)
        self.metrics(M.REPLAY_SAMPLE_SECONDS).observe(time.perf_counter() - t0)
        return out

    def _not_ready(self, b: int) -> str:
        return (f"batch of {b} not available within {self.r.sample_timeout_s}s: "
                f"{self.limiter.inserts}/{self.limiter.min_size} agent items before sampling starts, "
                f"inserts={self.limiter.inserts} samples={self.limiter.samples}")

    def handle_priorities(self, raw: bytes) -> int:
        try:
            msg = decode(self.schemas["priorities"], raw, self.max_message_bytes)
            if (msg["priority"] < 0).any():
                raise WireError("range", "priorities must be >= 0")
            if (msg["priority"] > self.priority_cap).any():
                raise WireError("priority", f"a priority of {msg['priority'].max():.6g} is above the cap "
                                            f"{self.priority_cap:.6g} (common/limits.priority_cap)")
        except WireError as e:
            self._reject("priorities", e)
            return 0
        with self.cond:
            applied = self.table.update_priorities(msg["key"], msg["priority"])
        self.metrics(M.REPLAY_PRIORITY_UPDATES, outcome="applied").inc(applied)
        self.metrics(M.REPLAY_PRIORITY_UPDATES, outcome="stale").inc(len(msg["key"]) - applied)
        return applied

    def stats(self) -> dict:
        with self.cond:
            t = self.table
            # expert_rows: E, the expert region (ids [0, E)); the learner tells expert items in a batch by key
            values = {"size": t.size, "expert_rows": t.E, "expert_items": t.num_items(True),
                      "agent_items": t.num_items(False),
                      "agent_rows_total": t.agent_total, "capacity": t.C, "beta": t.beta,
                      **self.counts, **t.counters, **self.limiter.state(), **self.restored}
        self.metrics(M.REPLAY_ITEMS, region="expert").set(values["expert_items"])
        self.metrics(M.REPLAY_ITEMS, region="agent").set(values["agent_items"])
        return values

    def handle_watermark(self, raw: bytes, pipeline_empty: bool = True) -> bytes:
        """An actor (re)starting, or one that waited long for an ack, asks where its stored sequence
        ends. `resend` says whether it should resend what it holds after that: only when nothing
        is still queued here (a busy server, blocked on the rate limiter, is not flooded with copies)."""
        try:
            actor = decode(self.schemas["watermark_request"], raw, 4096)["actor"]
        except WireError as e:
            self._reject("watermark", e)
            return encode(self.schemas["error"], {"reason": e.reason, "message": str(e)[:1000]})
        with self.cond:
            return self._ack(actor, int(pipeline_empty))

    # ---- snapshots -----------------------------------------------------------------------
    def snapshot(self, directory: str | Path) -> Path:
        t0 = time.perf_counter()
        with self.cond:  # consistent: nothing moves while the arrays are written
            # Chunks from here on go to a new log segment; the older ones are in this snapshot.
            wal_from = self.wal.rotate() if self.wal is not None else 0
            path = save_snapshot(directory, self.table.state_dict(),
                                 {"watermarks": self.watermarks, "limiter": self.limiter.state(),
                                  "counts": self.counts, "wal_from": wal_from})
            if self.wal is not None:
                self.wal.drop_before(wal_from)
        self.metrics(M.REPLAY_SNAPSHOT_SECONDS).observe(time.perf_counter() - t0)
        log.info("snapshot %s (%.2fs)", path, time.perf_counter() - t0)
        return path

    def restore(self, directory: str | Path) -> bool:
        """Load the newest good snapshot; True if one was restored. Reports what it restored."""
        found = latest_good_snapshot(directory)
        self.restored = {"restore_refused_snapshots": len(found.problems)}
        if found.state is None:
            return False
        try:
            self.table.load_state_dict(found.state)
        except (ValueError, KeyError) as e:
            raise CorruptFileError(f"{found.path}: {e}") from None
        self.watermarks = {str(a): int(s) for a, s in found.server["watermarks"].items()}
        self.wal_from = int(found.server.get("wal_from", 0))
        self.limiter.restore(found.server["limiter"])
        self.counts.update(found.server["counts"])
        self.restored.update({"restored_agent_rows": self.table.agent_total,
                              "restored_expert_rows": self.table.expert_filled})
        log.info("restored %s: %d expert rows, %d agent rows, watermarks %s", found.path,
                 self.table.expert_filled, self.table.agent_total, self.watermarks)
        return True

    def replay_log(self, directory: str | Path) -> ReplayReport:
        """Store the logged chunks the restored snapshot does not hold (newer than its watermarks)."""
        report = ReplayReport()
        replayed = 0
        for raw in read_segments(directory, self.wal_from, report):
            try:
                msg = decode(self.schemas["transitions"], raw, self.max_message_bytes)
            except WireError as e:  # it passed these checks once: the log is not what we wrote
                report.bad_tails.append(f"undecodable record: {e}")
                continue
            with self.cond:
                if self._admit(msg) != "store":  # in the restored snapshot already
                    continue
                self._store(msg)
                replayed += 1
        for problem in report.bad_tails:
            log.warning("write-ahead log: %s (its chunk was never acknowledged; the sender resends it)", problem)
        self.exact.update(self.watermarks)  # snapshot + log: every acknowledged chunk is back
        self.restored.update({"wal_replayed_chunks": replayed, "wal_bad_records": len(report.bad_tails)})
        log.info("write-ahead log: %d segments, %d chunks replayed", report.segments, replayed)
        return report


class ZenohReplay:
    """The server's Zenoh wiring, insert worker and snapshot timer."""

    def __init__(self, server: ReplayServer, keys: Keys, transport: TransportConfig):
        self.server, self.keys = server, keys
        self.insert_session = open_session(transport)
        self.query_session = open_session(transport)
        self.inbox: queue.Queue = queue.Queue(maxsize=server.r.insert_queue)
        self._ack_pubs: dict[str, object] = {}
        self._inserting = False  # the insert worker holds a chunk (possibly waiting for the rate limiter)
        self._threads = [threading.Thread(target=self._insert_worker, name="replay-insert", daemon=True)]
        self._decl = [
            self.insert_session.declare_subscriber(keys.transitions("*"), self._on_insert),
            self.query_session.declare_subscriber(keys.priorities, self._on_priorities),
            self.query_session.declare_queryable(keys.sample, self._on_sample),
            self.query_session.declare_queryable(keys.watermark, self._on_watermark),
            declare_stats(self.query_session, keys, "replay", server.stats),  # last: healthy = all declared
        ]
        for th in self._threads:
            th.start()

    def _on_insert(self, sample) -> None:
        # Blocking put: a full queue stalls this session's receive path, which stalls the senders.
        self.inbox.put(sample.payload.to_bytes())
        self.server.metrics(M.REPLAY_QUEUE).set(self.inbox.qsize())

    def _insert_worker(self) -> None:
        while True:
            raw = self.inbox.get()
            if raw is None:
                return
            self._inserting = True
            done = self.server.handle_insert(raw)
            self._inserting = False
            if done is not None:
                actor, ack = done
                pub = self._ack_pubs.get(actor)
                if pub is None:
                    pub = self._ack_pubs[actor] = reliable_publisher(self.insert_session, self.keys.acks(actor))
                pub.put(ack)

    def _on_priorities(self, sample) -> None:
        self.server.handle_priorities(sample.payload.to_bytes())

    def _on_sample(self, query) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        query.reply(query.key_expr, self.server.handle_sample(raw))

    def _on_watermark(self, query) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        empty = self.inbox.empty() and not self._inserting
        query.reply(query.key_expr, self.server.handle_watermark(raw, empty))

    def close(self) -> None:
        self.server.stopping.set()
        with self.server.cond:
            self.server.cond.notify_all()
        self.inbox.put(None)
        for th in self._threads:
            th.join(timeout=10)
        for d in self._decl:
            d.undeclare()
        close_session(self.insert_session)
        close_session(self.query_session)


def server_from(cfg: Config, table: Table, built: Built | None = None,
                metrics: M.Metrics | None = None) -> ReplayServer:
    """The transport-free server of `cfg` over `table`, as it starts: no snapshot restored, no log."""
    built = built or build(cfg)
    return ReplayServer(cfg.replay, table, built.schemas, metrics or built.metrics("replay"), cfg.run.seed,
                        cfg.transport.max_message_bytes, limits=RowLimits.of(cfg.sim), window=cfg.actor.ack_window,
                        priority_cap=priority_cap(cfg.sim, cfg.learner.gamma))


def check_expert(episodes: list[dict], limits: RowLimits, spec: Spec, where: str) -> None:
    """The expert episodes within the rows' semantic limits, as every insert is: data recorded under
    another reward (or arena, or camera) is refused at start, not sampled into the learner."""
    for i, ep in enumerate(episodes):
        try:
            limits.check(episode_rows(spec.row_signature, ep))
        except WireError as e:
            raise EpisodeFormatError(f"{where}: episode {i} is outside this config's limits: {e}") from None


def build_server(cfg: Config, built: Built | None = None, metrics: M.Metrics | None = None) -> ReplayServer:
    """A server with its table: restored from the last good snapshot, else seeded with expert data."""
    built = built or build(cfg)
    episodes = []
    if cfg.replay.expert_dir:
        from common.episodes import check_recorded_with, read_episodes, read_manifest  # the expert format's reader
        check_recorded_with(read_manifest(cfg.replay.expert_dir, built.spec), cfg.sim, cfg.expert.stored_depth,
                            cfg.replay.expert_dir)
        episodes = read_episodes(cfg.replay.expert_dir, built.spec)
        check_expert(episodes, RowLimits.of(cfg.sim), built.spec, cfg.replay.expert_dir)
    expert_rows = sum(len(ep["action"]) + 1 for ep in episodes)
    server = server_from(cfg, Table(built.spec, cfg.replay, expert_rows=expert_rows), built, metrics)
    if not server.restore(built.paths.snapshots):
        server.table.load_expert(episodes)
        log.info("seeded with %d expert episodes (%d rows)", len(episodes), expert_rows)
    if cfg.replay.wal:
        server.replay_log(built.paths.wal)
        server.wal = WriteAheadLog(built.paths.wal, fsync=cfg.replay.wal_fsync)
    return server


class ReplayService:
    """The whole service: server, Zenoh endpoints, /metrics, periodic and final snapshots."""

    def __init__(self, cfg: Config):
        built = build(cfg)
        self.snapshot_every_s, self.snapshots = cfg.replay.snapshot_every_s, built.paths.snapshots
        self.metrics = built.metrics("replay")
        self.server = build_server(cfg, built, self.metrics)
        self.http = self.metrics.serve(cfg.metrics)
        log.info("metrics at %s", self.http.url)
        self.zenoh = ZenohReplay(self.server, built.keys, cfg.transport)

    def stats(self) -> dict:
        return self.server.stats()

    def drain(self) -> None:
        """Admit every insert from now on (the run is stopping and its learner with it)."""
        self.server.draining.set()
        with self.server.cond:
            self.server.cond.notify_all()

    def run(self, stop: threading.Event) -> None:
        """Until `stop` is set; snapshots every `replay.snapshot_every_s` and once more on the way out."""
        every = self.snapshot_every_s
        next_snap = time.monotonic() + every if every > 0 else float("inf")
        try:
            while not stop.wait(1.0):
                self.server.stats()
                if time.monotonic() >= next_snap:
                    self.server.snapshot(self.snapshots)
                    next_snap = time.monotonic() + every
        finally:
            try:
                self.zenoh.close()
            finally:  # the snapshot whatever the endpoints' close did: it is what a restart restores
                self.server.snapshot(self.snapshots)
                if self.server.wal is not None:
                    self.server.wal.close()
                self.http.close()


def serve(cfg: Config, stop: threading.Event) -> None:
    ReplayService(cfg).run(stop)
