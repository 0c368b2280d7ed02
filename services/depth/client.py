"""Clients of the depth server, and the `DepthSource` the env wrapper uses.

`DepthClient.predict(rgb[, true_depth])` sends one request (any number of frames) and returns
float32 metres. Each try has a timeout; a timeout or a "busy" reply is retried up to
`retries` times with exponential backoff (plus jitter, so clients that were turned away
together do not come back together). Any other error reply (a bad frame) is not retried:
it raises `DepthRequestError` with the server's reason. A reply whose id is not the
request's is refused (the routing check).

`ServedDepth(client)` is the `DepthSource` backed by a client: drop it into
`common.sim.wrappers.make_env(sim, depth_source=...)`. With the server in oracle mode the
client sends the renderer's depth along (`send_truth`), so the ablation runs through the
same client, wire, batcher and latency as the model.
"""

from __future__ import annotations

import itertools
import logging
import os
import random
import time
from collections.abc import Callable
from functools import partial

import numpy as np
import zenoh

from common.build import Built, build
from common.config import Config
from common.limits import depth_mm_max
from common.sim.wrappers import DepthSource
from common.spec import Spec, dequantize_depth, make_spec, quantize_depth
from common.transport import Keys, ask, request
from common.wire import WireError, decode, encode, make_schemas

BACKOFF_S = 0.005  # first retry pause; doubles per retry
log = logging.getLogger("sesa.depth")


class DepthBusy(RuntimeError):
    """The server stayed busy (queue full) through every retry."""


class DepthRequestError(RuntimeError):
    """The server refused the request (bad frames, missing truth in oracle mode, model failure)."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason


class DepthClient:
    def __init__(self, session: zenoh.Session, keys: Keys, spec: Spec, timeout_s: float = 2.0,
                 retries: int = 3, send_truth: bool = False, server: int = 0):
        """`server`: which of the run's depth servers (depth.servers) it asks."""
        self.session, self.keys, self.timeout_s, self.retries = session, keys, timeout_s, retries
        self.key, self.service = keys.depth_of(server), keys.depth_service(server)
        self.send_truth = send_truth
        self.schemas = make_schemas(spec)
        self.size = spec.image_size
        self.depth_mm_max = depth_mm_max(spec.depth_max_m)  # the camera's far clip
        # ids unique per client (pid and a random base), increasing per request
        self._ids = itertools.count((os.getpid() << 32 | random.getrandbits(24) << 8) & (2**62 - 1))
        self.counts = {"requests": 0, "retries": 0, "busy": 0, "timeouts": 0, "rejected": 0}

    @classmethod
    def from_config(cls, session: zenoh.Session, cfg: Config, built: Built | None = None,
                    server: int = 0) -> "DepthClient":
        built = built or build(cfg)
        return cls(session, built.keys, built.spec, cfg.depth.timeout_s, cfg.depth.retries,
                   send_truth=cfg.depth.model == "oracle", server=server)

    def encode_request(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> tuple[int, bytes]:
        rid = next(self._ids)
        if self.send_truth:
            if true_depth is None:
                raise ValueError("the depth server runs the oracle: pass the ground-truth depth (true_depth)")
            truth = quantize_depth(true_depth)
        else:
            truth = np.zeros((0, self.size, self.size), np.uint16)
        return rid, encode(self.schemas["depth_request"], {"id": rid, "rgb": rgb, "truth_mm": truth})

    def predict_mm(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> np.ndarray:
        """rgb (N, H, W, 3) uint8 -> depth (N, H, W) uint16 mm, as sent on the wire."""
        return self.send(rgb, true_depth)()

    def send(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> Callable[[], np.ndarray]:
        """`predict_mm` in two halves: the request goes out now, the call returned waits for its reply
        (the retries, if any, are asked from there)."""
        rgb = np.ascontiguousarray(rgb, np.uint8)
        rid, payload = self.encode_request(rgb, true_depth)
        self.counts["requests"] += 1
        first = self.ask(payload)
        return lambda: self._receive(rid, len(rgb), payload, first)

    def _receive(self, rid: int, n: int, payload: bytes, first: Callable[[], bytes | None]) -> np.ndarray:
        last = "timeout"
        for attempt in range(self.retries + 1):
            if attempt:
                self.counts["retries"] += 1
                time.sleep(BACKOFF_S * 2 ** (attempt - 1) * (0.5 + random.random()))
            raw = self.query(payload) if attempt else first()
            if raw is None:
                self.counts["timeouts"] += 1
                last = "timeout"
                continue
            reply, err = self.decode_reply(raw)
            if err is not None:
                if err["reason"] == "busy":
                    self.counts["busy"] += 1
                    last = "busy"
                    continue
                raise DepthRequestError(err["reason"], err["message"])
            if reply["id"] != rid or len(reply["depth_mm"]) != n:
                raise WireError("fields", f"reply for request {reply['id']} with {len(reply['depth_mm'])} maps, "
                                          f"expected request {rid} with {n}")
            if reply["depth_mm"].max(initial=0) > self.depth_mm_max:  # no camera of this spec sees that far
                self.counts["rejected"] += 1
                last = "rejected"
                continue
            return reply["depth_mm"]
        if last == "rejected":
            raise WireError("depth", f"depth replies beyond the camera's {self.depth_mm_max} mm through "
                                     f"{self.retries + 1} tries")
        if last == "busy":
            raise DepthBusy(f"depth server busy through {self.retries + 1} tries")
        raise TimeoutError(f"no depth reply from {self.key} in {self.retries + 1} tries of {self.timeout_s}s")

    def decode_reply(self, raw: bytes) -> tuple[dict | None, dict | None]:
        """(depth_reply, None) or (None, error); one msgpack pass for a depth reply, 8 KB a frame."""
        try:
            return decode(self.schemas["depth_reply"], raw), None
        except WireError as e:
            if e.reason != "kind":
                raise
            return None, decode(self.schemas["error"], raw)

    def predict(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> np.ndarray:
        """rgb (N, H, W, 3) uint8 -> depth (N, H, W) float32 metres."""
        return dequantize_depth(self.predict_mm(rgb, true_depth))

    def query(self, payload: bytes) -> bytes | None:
        """One encoded request out, blocking; the first good reply's bytes, or None on timeout."""
        return request(self.session, self.key, payload, self.timeout_s)

    def ask(self, payload: bytes) -> Callable[[], bytes | None]:
        """`query` without the wait: out now, the call returned gives its reply (more than one in flight)."""
        return ask(self.session, self.key, payload, self.timeout_s)

    def stats(self) -> dict:
        raw = request(self.session, self.keys.stats(self.service), None, self.timeout_s)
        if raw is not None:
            return decode(self.schemas["stats"], raw)["values"]
        raise TimeoutError("no stats reply from the depth server")


class LocalDepthClient(DepthClient):
    """The DepthClient interface over an in-process `DepthServer` (serial mode, tests): same bytes."""

    def __init__(self, server, spec: Spec, timeout_s: float = 2.0, retries: int = 3):
        self.server = server
        super().__init__(None, Keys("local"), spec, timeout_s, retries, send_truth=server.needs_truth)

    def query(self, payload: bytes) -> bytes | None:
        try:
            return self.server.handle(payload, self.timeout_s)
        except TimeoutError:
            return None

    def ask(self, payload: bytes) -> Callable[[], bytes | None]:
        raw = self.query(payload)  # in-process: answered before it returns
        return lambda: raw

    def stats(self) -> dict:
        return self.server.stats()


class ServedDepth(DepthSource):
    """A `DepthSource` answered by the depth server (model or oracle mode) through a client.

    A server that stays silent or busy through the client's retries is asked again, with
    backoff capped at 1 s, for up to `patience_s` (Ray restarting it takes seconds); then the
    error is raised. Each wait is logged and counted in `waits`.
    """

    def __init__(self, client: DepthClient, patience_s: float = 0.0):
        self.client, self.patience_s = client, patience_s
        self.waits = 0

    def predict_mm(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> np.ndarray:
        return self.submit(rgb, true_depth)()

    def submit(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> Callable[[], np.ndarray]:
        """The request out now; the call returned waits for its maps, with the patience from now."""
        truth = true_depth if self.client.send_truth else None
        return partial(self._wait, self.client.send(rgb, truth), rgb, truth, time.monotonic() + self.patience_s)

    def _wait(self, pending: Callable[[], np.ndarray], rgb: np.ndarray, truth: np.ndarray | None,
              deadline: float) -> np.ndarray:
        pause = 0.05
        while True:
            try:
                return pending()
            except (TimeoutError, DepthBusy) as e:
                if time.monotonic() + pause > deadline:
                    raise
                self.waits += 1
                log.warning("depth server unavailable (%s); asking again in %.2fs", e, pause)
                time.sleep(pause)
                pause = min(1.0, 2 * pause)
                pending = self.client.send(rgb, truth)


def make_model_depth_source(cfg: Config, session: zenoh.Session, server: int = 0) -> ServedDepth:
    """The actors' `DepthSource` for sim.depth_source=model: depth server `server`, through a client."""
    return ServedDepth(DepthClient.from_config(session, cfg, server=server), cfg.depth.patience_s)


def make_depth_source(cfg: Config, session: zenoh.Session | None = None, source: str | None = None,
                      server: int = 0) -> tuple[DepthSource, object | None]:
    """The depth maps a driver sees, and the depth server this made in-process (to close after; else None).
    `server`: which of the run's depth services a session asks (depth.servers).

    `source` (default sim.depth_source): 'oracle', the renderer's depth; 'model', the depth model: the batched
    depth service over `session` (the actors), or without a session a depth server in this process, so an
    evaluation, a collection or the robot runtime needs no depth service started."""
    from common.sim.wrappers import OracleDepth

    if (source or cfg.sim.depth_source) == "oracle":
        return OracleDepth(), None
    if session is not None:
        return make_model_depth_source(cfg, session, server), None
    from services.depth.server import build_server

    server = build_server(cfg).start()
    return ServedDepth(LocalDepthClient(server, make_spec(cfg.sim), cfg.depth.timeout_s, cfg.depth.retries)), server
