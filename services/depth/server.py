"""The batched depth-inference server: one forward pass for frames from many requests.

Endpoints (keys from `common.transport.Keys`):
- `depth/infer`   queryable, wire `depth_request` -> `depth_reply` with the request's id and
                  one depth map per frame, in order; or `error` {reason, message}.
- `stats/depth`   queryable -> wire `stats`.

The dynamic batcher (Triton's "max queue delay" rule): once a frame is queued, the batcher
waits at most `depth.max_wait_ms` for more, and runs as soon as `depth.max_batch` frames are
there. A request larger than the batch is split over consecutive passes and answered when
its last frame is done. The queue is bounded in frames (`depth.queue_frames`); a request
that does not fit is answered `error` "busy" at once - the caller always hears back, and
backs off (`DepthClient` retries). A request that fails to decode (wrong dtype, image size,
rank, bad msgpack, oversize) is answered with the decoder's reason and never enters a batch,
so the others in that batch go on. A forward pass that raises answers its requests
"internal" and the server keeps serving.

Zenoh replies may be sent from any thread, so the query callback only decodes and enqueues,
and the batcher thread replies: a blocking callback would stall the session's receive path
and no second request could join the batch.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from common import metrics as M
from common.build import Built, build
from common.config import Config, DepthConfig, TransportConfig, validate
from common.health import declare_stats
from common.spec import ORACLE_DEPTH, quantize_depth
from common.transport import Keys, close_session, open_session
from common.wire import DEFAULT_MAX_BYTES, REASONS, RejectLog, Schemas, WireError, decode, encode

log = logging.getLogger("sesa.depth")
SWITCH_INTERVAL_S = 5e-4

# predict(rgb (N,H,W,3) u8, truth_mm (N,H,W) u2 or None) -> depth (N,H,W) uint16 mm
PredictFn = Callable[[np.ndarray, "np.ndarray | None"], np.ndarray]
ReplyFn = Callable[[bytes], None]


@dataclass
class _Request:
    id: int
    rgb: np.ndarray
    truth: np.ndarray | None
    reply: ReplyFn
    arrived: float
    out: np.ndarray          # (N, H, W) uint16, filled slice by slice
    taken: int = 0           # frames handed to a batch so far
    done: int = 0            # frames with depth so far
    failed: bool = False


class DepthServer:
    """Transport-free core: `submit(raw, reply)` queues a request; the batcher answers through `reply`."""

    def __init__(self, d: DepthConfig, schemas: Schemas, predict: PredictFn, metrics: M.Metrics,
                 needs_truth: bool = False, max_message_bytes: int = DEFAULT_MAX_BYTES, model: str = ""):
        """`model`: what predicts, and on what (`make_predict`'s description, e.g.
        'DepthNet(depth_32.pt) on cpu/fp32/channels_last')."""
        validate(d, "depth")  # refuses a queue that could never take the largest request
        self.d, self.schemas, self.predict, self.needs_truth, self.model = d, schemas, predict, needs_truth, model
        self.metrics, self.max_message_bytes = metrics, max_message_bytes
        m = self.metrics  # the hot path's children, looked up once (a lookup costs more than the update)
        self._m = {"bytes": m(M.WIRE_BYTES, endpoint="depth"), "queue": m(M.DEPTH_QUEUE),
                   "frames": m(M.DEPTH_FRAMES), "batch": m(M.DEPTH_BATCH_FRAMES),
                   "forward": m(M.DEPTH_FORWARD_SECONDS), "wait": m(M.DEPTH_QUEUE_WAIT),
                   "latency": m(M.DEPTH_REQUEST_SECONDS),
                   **{o: m(M.DEPTH_REQUESTS, outcome=o) for o in ("ok", "busy", "error", "internal")}}
        self.cond = threading.Condition()
        self.queue: deque[_Request] = deque()
        self.queued = 0
        self.counts = {"requests": 0, "frames": 0, "batches": 0, "busy": 0, "rejected": 0, "internal": 0,
                       "max_batch_seen": 0, "multi_request_batches": 0}
        self.stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._reject_log = RejectLog(log, "depth")
        metrics.zeros(M.WIRE_REJECTS, endpoint=["depth"], reason=REASONS)

    # ---- intake ---------------------------------------------------------------------------
    def _error(self, reason: str, message: str) -> bytes:
        return encode(self.schemas["error"], {"reason": reason, "message": message[:1000]})

    def submit(self, raw: bytes, reply: ReplyFn) -> None:
        """Decode and queue one request; bad or unqueueable ones are answered here and now."""
        t0 = time.perf_counter()
        self._m["bytes"].inc(len(raw))
        try:
            req = decode(self.schemas["depth_request"], raw, self.max_message_bytes)
            n, m = len(req["rgb"]), len(req["truth_mm"])
            if not 1 <= n <= self.d.max_request_frames:
                raise WireError("shape", f"{n} frames outside [1, depth.max_request_frames="
                                         f"{self.d.max_request_frames}]")
            if self.needs_truth and m != n:
                raise WireError("fields", f"oracle mode needs truth_mm for every frame ({m} of {n} sent)")
            if m not in (0, n):
                raise WireError("shape", f"truth_mm has {m} maps for {n} frames (0 or N)")
        except WireError as e:
            with self.cond:  # callbacks run on several Zenoh threads
                self.counts["rejected"] += 1
            self.metrics(M.WIRE_REJECTS, endpoint="depth", reason=e.reason).inc()
            self._m["error"].inc()
            self._reject_log(e)
            reply(self._error(e.reason, str(e)))
            return
        with self.cond:
            if self.queued + n > self.d.queue_frames or self.stopping.is_set():
                self.counts["busy"] += 1
                busy = True
            else:
                busy = False
                truth = req["truth_mm"] if self.needs_truth else None
                out = np.empty((n,) + req["rgb"].shape[1:3], np.uint16)
                self.queue.append(_Request(req["id"], req["rgb"], truth, reply, t0, out))
                self.queued += n
                self.counts["requests"] += 1
                if self.queued == n or self.queued >= self.d.max_batch:
                    self.cond.notify()  # wake the batcher only when that changes what it waits for
            queued = self.queued
        self._m["queue"].set(queued)
        if busy:
            self._m["busy"].inc()
            why = ("the depth server is shutting down" if self.stopping.is_set() else
                   f"{queued} frames queued, {n} more exceed depth.queue_frames={self.d.queue_frames}")
            reply(self._error("busy", f"{why}; retry after a short backoff"))

    def handle(self, raw: bytes, timeout_s: float = 10.0) -> bytes:
        """Submit and wait for the answer (in-process callers, tests). Needs the batcher running."""
        box: list[bytes] = []
        done = threading.Event()

        def reply(b: bytes) -> None:
            box.append(b)
            done.set()

        self.submit(raw, reply)
        if not done.wait(timeout_s):
            raise TimeoutError(f"no depth reply within {timeout_s}s")
        return box[0]

    # ---- the batcher ----------------------------------------------------------------------
    def _take_batch(self) -> list[tuple[_Request, int, int]] | None:
        """Wait for work, then cut up to max_batch frames off the queue head: (request, start, stop)."""
        with self.cond:
            while not self.queue:
                if self.stopping.is_set():
                    return None
                self.cond.wait(0.1)
            deadline = self.queue[0].arrived + self.d.max_wait_ms * 1e-3
            while self.queued < self.d.max_batch and not self.stopping.is_set():
                left = deadline - time.perf_counter()
                if left <= 0:
                    break
                self.cond.wait(left)
            batch, room = [], self.d.max_batch
            while self.queue and room:
                r = self.queue[0]
                k = min(room, len(r.rgb) - r.taken)
                batch.append((r, r.taken, r.taken + k))
                r.taken += k
                room -= k
                if r.taken == len(r.rgb):
                    self.queue.popleft()
            self.queued -= self.d.max_batch - room
            queued = self.queued
        self._m["queue"].set(queued)
        return batch

    def step(self) -> bool:
        """One batch: take, forward, answer the requests it completes. False when stopping."""
        batch = self._take_batch()
        if batch is None:
            return False
        t0 = time.perf_counter()
        rgb = np.concatenate([r.rgb[a:b] for r, a, b in batch])
        truth = np.concatenate([r.truth[a:b] for r, a, b in batch]) if self.needs_truth else None
        try:
            depth = self.predict(rgb, truth)
            if depth.shape != rgb.shape[:3] or depth.dtype != np.uint16:
                raise RuntimeError(f"model returned {depth.dtype}{depth.shape} for {len(rgb)} frames")
            error = None
        except Exception as e:  # a model failure fails this batch's requests, not the server
            log.exception("forward pass of %d frames failed", len(rgb))
            error = f"{type(e).__name__}: {e}"
        t1 = time.perf_counter()
        self._account(batch, len(rgb), t0, t1)
        i = 0
        for r, a, b in batch:
            if error is None:
                r.out[a:b] = depth[i:i + b - a]
            else:
                r.failed = True
            i += b - a
            r.done += b - a
            if r.done == len(r.rgb):
                self._answer(r, error)
        return True

    def _account(self, batch: list, frames: int, t0: float, t1: float) -> None:
        c = self.counts
        c["batches"] += 1
        c["max_batch_seen"] = max(c["max_batch_seen"], frames)
        c["multi_request_batches"] += len(batch) > 1
        self._m["batch"].observe(frames)
        self._m["forward"].observe(t1 - t0)
        wait = self._m["wait"]
        for r, _, _ in batch:
            wait.observe(t0 - r.arrived)

    def _answer(self, r: _Request, error: str | None) -> None:
        if r.failed:
            self.counts["internal"] += 1
            self._m["internal"].inc()
            raw = self._error("internal", f"the forward pass failed: {error or 'an earlier batch failed'}")
        else:
            self.counts["frames"] += len(r.rgb)
            self._m["frames"].inc(len(r.rgb))
            self._m["ok"].inc()
            raw = encode(self.schemas["depth_reply"], {"id": r.id, "depth_mm": r.out})
        # observed before the reply goes: a requester that reads /metrics once answered sees its request counted
        self._m["latency"].observe(time.perf_counter() - r.arrived)
        try:
            r.reply(raw)
        except Exception:  # the requester went away; nothing to answer
            log.warning("could not deliver the reply to request %d", r.id, exc_info=True)

    def _run(self) -> None:
        while self.step():
            pass

    def start(self) -> "DepthServer":
        self._thread = threading.Thread(target=self._run, name="depth-batcher", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the batcher; requests still queued are answered 'busy' so nobody waits for a timeout."""
        self.stopping.set()
        with self.cond:
            self.cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=30)
        with self.cond:
            left, self.queue = list(self.queue), deque()
            self.queued = 0
        for r in left:
            try:
                r.reply(self._error("busy", "the depth server is shutting down"))
            except Exception:  # the transport is going away too
                log.warning("could not tell request %d that the server is stopping", r.id)

    def stats(self) -> dict:
        with self.cond:
            return {**self.counts, "model": self.model, "queued_frames": self.queued,
                    "max_batch": self.d.max_batch, "max_wait_ms": self.d.max_wait_ms,
                    "queue_frames": self.d.queue_frames}


# ---- what answers requests ------------------------------------------------------------------

def make_predict(cfg: Config) -> tuple[PredictFn, bool, str]:
    """(predict, needs_truth, description) for depth.model: shipped weights, TorchScript, ONNX, or oracle."""
    d = cfg.depth
    if d.model == "oracle":
        return (lambda rgb, truth: np.ascontiguousarray(truth, np.uint16)), True, ORACLE_DEPTH
    import torch

    from common.runtime import resolve_runtime
    from services.depth.model import build_predictor

    torch.set_flush_denormal(True)
    if d.server_threads:
        torch.set_num_threads(d.server_threads)
    runtime = resolve_runtime(d.device, d.precision, d.memory_format, what="depth")
    predictor = build_predictor(cfg.sim, d, runtime, d.server_threads)
    return (lambda rgb, truth: quantize_depth(predictor(rgb))), False, f"{predictor.name} on {predictor.runs_on}"


def build_server(cfg: Config, built: Built | None = None, metrics: M.Metrics | None = None) -> DepthServer:
    """The depth server of `cfg`, from the process's `built` pieces (built here when not given)."""
    built = built or build(cfg)
    predict, needs_truth, what = make_predict(cfg)
    log.info("depth model: %s", what)
    return DepthServer(cfg.depth, built.schemas, predict, metrics or built.metrics("depth"), needs_truth,
                       cfg.transport.max_message_bytes, what)


# ---- Zenoh wiring ---------------------------------------------------------------------------

class ZenohDepth:
    """The server's queryables on one Zenoh session; replies go out from the batcher thread."""

    def __init__(self, server: DepthServer, keys: Keys, transport: TransportConfig, index: int = 0):
        """`index`: which of the run's depth servers this is (depth.servers), its keys `Keys.depth_of(index)`."""
        self.server, self.keys = server, keys
        self.session = open_session(transport)
        self._decl = [self.session.declare_queryable(keys.depth_of(index), self._on_infer),
                      declare_stats(self.session, keys, keys.depth_service(index), server.stats)]

    def _on_infer(self, query) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""

        def reply(payload: bytes) -> None:
            try:
                query.reply(query.key_expr, payload)
            finally:
                query.drop()  # finalises the query now rather than when the object is collected

        self.server.submit(raw, reply)

    def close(self) -> None:
        for d in self._decl:
            d.undeclare()
        close_session(self.session)


class DepthService:
    """The whole service: model, batcher, Zenoh queryables, /metrics (`run(stop)`, `stats()`)."""

    def __init__(self, cfg: Config, index: int = 0):
        """Depth server `index` of depth.servers (ZenohDepth)."""
        # Zenoh callbacks (one per request) wait for the interpreter lock while the batcher holds it;
        # Python's default 5 ms hand-over turns a burst of requests into a convoy. 0.5 ms does not.
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        built = build(cfg)
        self.metrics = built.metrics("depth", built.keys.depth_service(index) if index else None)
        self.server = build_server(cfg, built, self.metrics).start()
        self.http = self.metrics.serve(cfg.metrics)
        log.info("metrics at %s; serving %s", self.http.url, built.keys.depth_of(index))
        self.zenoh = ZenohDepth(self.server, built.keys, cfg.transport, index)

    def stats(self) -> dict:
        return self.server.stats()

    def run(self, stop: threading.Event) -> None:
        try:
            stop.wait()
        finally:
            self.server.close()  # answers what is still queued while the session can still reply
            self.zenoh.close()
            self.http.close()


def serve(cfg: Config, stop: threading.Event, index: int = 0) -> None:
    DepthService(cfg, index).run(stop)
