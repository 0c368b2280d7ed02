"""`sesa bench depth`: the depth server's frames/s and latency, batching on vs off.

Setup: a Zenoh router in this process, the server as its own process (`python -m services.depth`,
so clients and server do not share an interpreter lock), and C clients, each with its own
Zenoh session and `inflight` one-frame requests kept in flight (an actor stepping that many
envs, each env's frame sent as soon as it is rendered). Each client is a closed loop: a reply
immediately sends that slot's next request. Latency is measured at the client, from sending
a request to holding its decoded reply.

Modes: "on" is the configured batcher (depth.max_batch, depth.max_wait_ms); "off" is
depth.max_batch=1, depth.max_wait_ms=0: one forward pass per frame, i.e. per request, the
server without a batcher. "bare" is the model alone in this process on the same frames
(upload, forward, mm conversion), at batch 1 and at depth.max_batch: the ceiling the server
is held to.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from common.config import Config, TransportConfig
from common.spec import make_spec
from common.transport import Keys, free_port, open_session
from common.wire import decode, make_schemas, peek_kind

ROOT = Path(__file__).resolve().parents[2]
WARMUP_S = 1.0


def _frames(cfg: Config, n: int) -> np.ndarray:
    from services.depth.data import TEST_SEED, render_scenes

    return render_scenes(cfg.sim, range(TEST_SEED, TEST_SEED + max(1, n // 8)), 8).rgb[:n]


def bare_rate(cfg: Config, rgb: np.ndarray, batch: int, seconds: float) -> float:
    """Frames/s of the server's own predict function called directly, `batch` frames a call."""
    from services.depth.server import make_predict

    predict = make_predict(cfg)[0]
    x = np.ascontiguousarray(np.resize(rgb, (batch,) + rgb.shape[1:]))
    for _ in range(5):
        predict(x, None)
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        predict(x, None)
        calls += 1
    return calls * batch / (time.perf_counter() - t0)


class _Loop:
    """One client: `inflight` slots, each re-sending its request as soon as the reply is in."""

    def __init__(self, session, key: str, schemas: dict, payload: bytes, inflight: int, timeout_s: float):
        self.session, self.key, self.schemas, self.payload, self.timeout_s = session, key, schemas, payload, timeout_s
        self.lat: list[float] = []
        self.errors = 0
        self.lock = threading.Lock()
        self.running = True
        for _ in range(inflight):
            self._send()

    def _send(self) -> None:
        t0 = time.perf_counter()
        self.session.get(self.key, payload=self.payload, timeout=self.timeout_s,
                         handler=lambda reply: self._on_reply(reply, t0))

    def _on_reply(self, reply, t0: float) -> None:
        ok = reply.ok is not None
        if ok:
            raw = reply.ok.payload.to_bytes()
            ok = peek_kind(raw) == "depth_reply"
            if ok:
                decode(self.schemas["depth_reply"], raw)  # what an actor pays per reply
        with self.lock:
            if ok:
                self.lat.append(time.perf_counter() - t0)
            else:
                self.errors += 1
        if self.running:
            self._send()

    def take(self) -> tuple[list[float], int]:
        with self.lock:
            lat, err, self.lat, self.errors = self.lat, self.errors, [], 0
        return lat, err


def _closed_loop(sessions: list, cfg: Config, payload: bytes, inflight: int, seconds: float) -> dict:
    schemas = make_schemas(make_spec(cfg.sim))
    key = Keys(cfg.run.name).depth
    loops = [_Loop(s, key, schemas, payload, inflight, cfg.depth.timeout_s) for s in sessions]
    time.sleep(WARMUP_S)
    for lp in loops:
        lp.take()
    t0 = time.perf_counter()
    time.sleep(seconds)
    took = [lp.take() for lp in loops]
    dt = time.perf_counter() - t0
    for lp in loops:
        lp.running = False
    time.sleep(0.2)  # let the last replies drain
    lat = np.array([x for ls, _ in took for x in ls]) * 1e3
    return {"frames_per_s": len(lat) / dt, "p50_ms": float(np.percentile(lat, 50)) if len(lat) else None,
            "p99_ms": float(np.percentile(lat, 99)) if len(lat) else None, "requests": int(len(lat)),
            "errors": int(sum(e for _, e in took))}


def _start_server(cfg: Config, endpoint: str, overrides: list[str]) -> subprocess.Popen:
    args = [sys.executable, "-m", "services.depth", f"run.name={cfg.run.name}", "transport.mode=client",
            f"transport.connect=[{endpoint}]", *_depth_overrides(cfg), *overrides]
    return subprocess.Popen(args, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _depth_overrides(cfg: Config) -> list[str]:
    d = cfg.depth
    return [f"depth.{k}={getattr(d, k)}" for k in ("max_batch", "max_wait_ms", "queue_frames", "model", "device",
                                                   "precision", "memory_format", "threads")] + \
        ([f"depth.model_path={d.model_path}"] if d.model_path else [])


def _wait_ready(session, cfg: Config, payload: bytes, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    key, deadline = Keys(cfg.run.name).depth, time.time() + timeout_s
    while time.time() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"depth server exited: {proc.stderr.read().decode()[-2000:]}")
        for reply in session.get(key, payload=payload, timeout=1.0):
            if reply.ok is not None:
                return
    raise TimeoutError(f"depth server did not answer within {timeout_s}s")


def run_depth_bench(cfg: Config, clients: tuple[int, ...] = (1, 2, 4), seconds: float = 4.0, inflight: int = 8,
                    log: Callable[[str], None] = print) -> dict:
    from services.depth.client import DepthClient

    rgb = _frames(cfg, 64)
    res: dict = {"image_size": cfg.sim.image_size, "inflight_per_client": inflight, "max_batch": cfg.depth.max_batch,
                 "max_wait_ms": cfg.depth.max_wait_ms, "model": cfg.depth.model, "threads": cfg.depth.threads,
                 "bare": {}, "on": {}, "off": {}}
    import torch

    from common.runtime import resolve_runtime

    if cfg.depth.threads:
        torch.set_num_threads(cfg.depth.threads)
    res["runtime"] = resolve_runtime(cfg.depth.device, cfg.depth.precision, cfg.depth.memory_format).describe()
    for b in sorted({1, cfg.depth.max_batch}):
        res["bare"][f"batch_{b}"] = bare_rate(cfg, rgb, b, min(seconds, 3.0))
        log(f"bare model, batch {b}: {res['bare'][f'batch_{b}']:.0f} frames/s")
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(TransportConfig(mode="router", listen=[ep]))
    client_cfg = TransportConfig(mode="client", connect=[ep])
    sessions = [open_session(client_cfg) for _ in range(max(clients))]
    try:
        probe = DepthClient(sessions[0], Keys(cfg.run.name), make_spec(cfg.sim), send_truth=cfg.depth.model == "oracle")
        truth = np.full((1, cfg.sim.image_size, cfg.sim.image_size), 1.0, np.float32)
        payload = probe.encode_request(rgb[:1], truth)[1]
        for mode, over in (("on", []), ("off", ["depth.max_batch=1", "depth.max_wait_ms=0"])):
            proc = _start_server(cfg, ep, over)
            try:
                _wait_ready(sessions[0], cfg, payload, proc)
                stats = DepthClient(sessions[0], Keys(cfg.run.name), make_spec(cfg.sim)).stats
                for c in clients:
                    s0 = stats()
                    r = _closed_loop(sessions[:c], cfg, payload, inflight, seconds)
                    s1 = stats()
                    r["mean_batch"] = (s1["frames"] - s0["frames"]) / max(1, s1["batches"] - s0["batches"])
                    res[mode][str(c)] = r
                    log(f"batching {mode}, {c} client(s): {r['frames_per_s']:.0f} frames/s, p50 {r['p50_ms']:.1f} ms, "
                        f"p99 {r['p99_ms']:.1f} ms, mean batch {r['mean_batch']:.1f}, {r['errors']} errors")
            finally:
                proc.terminate()
                proc.wait(30)
    finally:
        for s in sessions:
            s.close()
        router.close()
    c = str(max(clients))
    res["goals"] = {"on_over_off": res["on"][c]["frames_per_s"] / res["off"][c]["frames_per_s"],
                    "on_over_bare": res["on"][c]["frames_per_s"] / res["bare"][f"batch_{cfg.depth.max_batch}"],
                    "p99_ms": res["on"][c]["p99_ms"]}
    return res


def format_bench(res: dict) -> str:
    lines = [f"depth server, {res['image_size']}x{res['image_size']}, {res['runtime']}, {res['inflight_per_client']} "
             f"one-frame requests in flight per client, max_batch {res['max_batch']}, max_wait {res['max_wait_ms']} ms",
             f"{'clients':>8} {'on f/s':>9} {'p50':>7} {'p99':>7} | {'off f/s':>9} {'p50':>7} {'p99':>7} | on/off"]
    for c in (k for k in res["on"] if k.isdigit()):
        on, off = res["on"][c], res["off"][c]
        lines.append(f"{c:>8} {on['frames_per_s']:9.0f} {on['p50_ms']:7.1f} {on['p99_ms']:7.1f} | "
                     f"{off['frames_per_s']:9.0f} {off['p50_ms']:7.1f} {off['p99_ms']:7.1f} | "
                     f"{on['frames_per_s'] / off['frames_per_s']:.2f}x")
    lines.append("bare model: " + ", ".join(f"{k.replace('_', ' ')} {v:.0f} frames/s" for k, v in res["bare"].items()))
    g = res["goals"]
    lines.append(f"goals at {max(int(k) for k in res['on'] if k.isdigit())} clients: on/off {g['on_over_off']:.2f}x "
                 f"(>= 4), on/bare {g['on_over_bare']:.0%} (>= 80%), p99 {g['p99_ms']:.1f} ms (<= 50)")
    return "\n".join(lines)
