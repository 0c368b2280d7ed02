"""`sesa bench stall`: messages lost in transit when a receiver stalls, with Zenoh's default
shared-memory transport (puts, queries and replies over 3 KB) against ours
(`common.transport.make_zenoh_config`: replies only).

Three processes on 127.0.0.1, as in a run: a router, a receiver and a sender. The sender sends
reliable, blocking puts of three sizes (300 B, 8 KB, 300 KB) and a query, paced at `rate`
messages/s; the receiver counts every message, and now and then stalls in a callback (as the
replay server's sample queryable waits for its rate limiter, or an actor holds the interpreter
lock), which backs up the router and the sender. Anything not counted was lost on the way: with
shared memory for puts, Zenoh 1.10 hands payloads over 3 KB through a pool that can reclaim a
buffer before a stalled receiver reads it, and the message is dropped with only a debug-level
log line.
A busy-loop process (`hogs`) loads the machine as a test suite does.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import random
import threading
import time

import zenoh

from common.config import TransportConfig
from common.transport import free_port, make_zenoh_config, reliable_publisher

SIZES = {"small": 300, "medium": 8_000, "large": 300_000}  # bytes: under and over Zenoh's 3 KB threshold
SUB_STALL_P, QUERY_STALL_P = 0.002, 0.01  # chance that one message's callback stalls


def _conf(ep: str, mode: str, shm: bool) -> zenoh.Config:
    """Our session config; with `shm`, Zenoh's default use of shared memory put back."""
    t = TransportConfig(mode=mode, listen=[ep] if mode == "router" else [], connect=[] if mode == "router" else [ep])
    conf = make_zenoh_config(t)
    if shm:
        conf.insert_json5("transport/shared_memory/transport_optimization/messages",
                          json.dumps(["put", "query", "reply"]))
    return conf


def _router(ep: str, shm: bool, stop) -> None:
    with zenoh.open(_conf(ep, "router", shm)):
        stop.wait()


def _receiver(ep: str, shm: bool, stall_s: float, seed: int, ready, stop, out) -> None:
    rng, lock = random.Random(seed), threading.Lock()
    counts = dict.fromkeys([*SIZES, "query"], 0)

    def maybe_stall(kind: str, p: float) -> None:
        with lock:
            counts[kind] += 1
            pause = rng.uniform(0.5, stall_s) if rng.random() < p else 0.0
        time.sleep(pause)  # on Zenoh's receive thread: nothing behind it on this link moves meanwhile

    def on_query(query) -> None:
        maybe_stall("query", QUERY_STALL_P)
        query.reply(query.key_expr, b"ok")

    with zenoh.open(_conf(ep, "client", shm)) as s:
        decl = [s.declare_subscriber(f"stall/{k}", lambda sample, k=k: maybe_stall(k, SUB_STALL_P))
                for k in SIZES if k != "large"]
        decl.append(s.declare_queryable("stall/query", on_query))
        # The large ones wait in a channel read by a thread every 10 ms, as an actor's weights do
        # (a FIFO: when full it blocks the link rather than dropping, so any loss is in transit).
        large = s.declare_subscriber("stall/large", zenoh.handlers.FifoChannel(256))
        ready.set()
        stopping = False
        while not stopping:  # one last drain after the stop
            stopping = stop.wait(0.01)
            while large.try_recv() is not None:
                counts["large"] += 1
        for d in (*decl, large):
            d.undeclare()
    out.put(counts)


def _sender(ep: str, shm: bool, n: int, rate: float, out) -> None:
    with zenoh.open(_conf(ep, "client", shm)) as s:
        pubs = {k: reliable_publisher(s, f"stall/{k}") for k in SIZES}
        querier = s.declare_querier("stall/query", timeout=10.0, congestion_control=zenoh.CongestionControl.BLOCK)
        payloads = {k: bytes(size) for k, size in SIZES.items()}
        per_round, pending, t0 = len(SIZES) + 1, [], time.monotonic()
        for i in range(n):
            for k in SIZES:
                pubs[k].put(payloads[k])
            pending.append(querier.get(payload=b"q"))
            ahead = t0 + (i + 1) * per_round / rate - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
        answered = sum(any(r.ok is not None for r in channel) for channel in pending)
        out.put({"answered": answered, "send_s": round(time.monotonic() - t0, 1)})


def _hog(stop) -> None:
    while not stop.is_set():
        pass


def _trial(shm: bool, n: int, rate: float, stall_s: float, seed: int, hogs: int, drain_s: float) -> dict:
    ctx, ep = mp.get_context("spawn"), f"tcp/127.0.0.1:{free_port()}"
    stop_router, stop_receiver, ready, out = ctx.Event(), ctx.Event(), ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=_hog, args=(stop_router,), daemon=True) for _ in range(hogs)]
    procs.append(ctx.Process(target=_router, args=(ep, shm, stop_router), daemon=True))
    receiver = ctx.Process(target=_receiver, args=(ep, shm, stall_s, seed, ready, stop_receiver, out), daemon=True)
    sender = ctx.Process(target=_sender, args=(ep, shm, n, rate, out), daemon=True)
    try:
        for p in procs:
            p.start()
        time.sleep(1.0)  # the router listens
        receiver.start()
        if not ready.wait(30):
            raise RuntimeError("the receiver did not start")
        time.sleep(0.5)  # its declarations reach the router
        sender.start()
        sent = out.get(timeout=n * (len(SIZES) + 1) / rate + 120)
        time.sleep(drain_s)  # what the router still holds reaches the receiver
        stop_receiver.set()
        got = out.get(timeout=30)
    finally:
        stop_router.set()
        for p in (*procs, receiver, sender):
            p.join(10)
            if p.is_alive():
                p.kill()
    lost = {k: n - got[k] for k in SIZES}
    return {"zenoh_default": shm, "lost": lost, "lost_total": sum(lost.values()),
            "queries_unanswered": n - sent["answered"], "send_s": sent["send_s"]}


def run_stall_bench(rounds: int = 3, n: int = 4000, rate: float = 500.0, stall_s: float = 2.0,
                    hogs: int = 1, drain_s: float = 15.0) -> dict:
    """`rounds` trials each with Zenoh's shared memory for puts and queries (its default) and
    without (ours), alternating; messages lost per size."""
    trials = []
    for r in range(rounds):
        for shm in (True, False):
            t = _trial(shm, n, rate, stall_s, seed=r, hogs=hogs, drain_s=drain_s)
            trials.append(t)
            print(f"round {r + 1}/{rounds} {'Zenoh default' if shm else 'ours         '}: lost {t['lost']} "
                  f"of {n} each, queries unanswered {t['queries_unanswered']} (sent in {t['send_s']} s)", flush=True)
    total = {shm: sum(t["lost_total"] for t in trials if t["zenoh_default"] == shm) for shm in (True, False)}
    return {"messages_per_kind": n, "rate": rate, "stall_s": stall_s, "hogs": hogs, "rounds": rounds,
            "lost_zenoh_default": total[True], "lost_ours": total[False], "trials": trials}
