"""`sesa bench pipeline`: an actor's depth round trip off its env step's critical path (actor.depth_pipeline).

One rollout worker of `envs` envs asks a stub depth server (`StubDepth`, in a process of its own) that
answers every request a fixed latency L after it arrived, with the depth the request carried (the oracle's
wire): a sleep, no CPU, so what is measured is the actor, through its real client (`ServedDepth` over
Zenoh). C, the blocking loop's own compute per step of all its envs, is measured against the same stub at
L = 0; then the blocking loop (G = 1) and G groups against L, on the same envs (the same seeds: the same
episodes), alternating, `repeats` times; each figure is the median. The ideal speedup of G groups is
(L + C) / max(L + C/G, C): a group's turn is its own compute and one round trip, and the actor's core
does C per step of all its envs whatever G is. Speedup and of_ideal are medians of each repeat's own
ratios (its three runs adjacent in time, under one machine load). `run_pipeline_bench` is what `sesa bench scale` calls too.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import multiprocessing as mp
import statistics
import threading
import time

import zenoh

from common.config import Config, TransportConfig, validate
from common.spec import Spec, make_spec
from common.transport import Keys, close_session, free_port, open_session
from common.wire import decode, encode, make_schemas
from services.bench.names import PIPELINE_STEPS

ZERO, DELAYED = 0, 1   # the stub's two depth servers (Keys.depth_of): latency 0 and latency L


class StubDepth:
    """A depth queryable that answers each request `latency_s` after it arrived with the truth it carried
    (what the oracle depth server replies), from a thread that sleeps until the next reply is due.
    `hold` > 1 keeps every reply until that many requests are waiting: a loop that waits for each reply
    before its next request then never hears back. `most_in_flight`: the most requests unanswered at once."""

    def __init__(self, session: zenoh.Session, keys: Keys, spec: Spec, latency_s: float, server: int = 0,
                 hold: int = 1):
        self.schemas, self.latency_s, self.hold = make_schemas(spec), latency_s, hold
        self.cond = threading.Condition()
        self.waiting: list = []  # heap of (due, order, query, reply bytes)
        self.requests, self.most_in_flight, self.stopping = 0, 0, False
        self._order = itertools.count()
        self._thread = threading.Thread(target=self._run, name="stub-depth", daemon=True)
        self._thread.start()
        self._decl = session.declare_queryable(keys.depth_of(server), self._on_query)

    def _on_query(self, query) -> None:
        req = decode(self.schemas["depth_request"], query.payload.to_bytes())
        reply = encode(self.schemas["depth_reply"], {"id": req["id"], "depth_mm": req["truth_mm"]})
        with self.cond:
            heapq.heappush(self.waiting, (time.monotonic() + self.latency_s, next(self._order), query, reply))
            self.requests += 1
            self.most_in_flight = max(self.most_in_flight, len(self.waiting))
            self.cond.notify()

    def _due(self) -> list:
        """The replies due now (all of them, or none while fewer than `hold` wait); waits for one to be."""
        with self.cond:
            while not self.stopping:
                now = time.monotonic()
                if len(self.waiting) >= self.hold and self.waiting[0][0] <= now:
                    due = []
                    while self.waiting and self.waiting[0][0] <= now:
                        due.append(heapq.heappop(self.waiting))
                    return due
                self.cond.wait(self.waiting[0][0] - now if len(self.waiting) >= self.hold else None)
            return []

    def _run(self) -> None:
        while due := self._due():
            for _, _, query, reply in due:
                query.reply(query.key_expr, reply)
                query.drop()

    def close(self) -> None:
        self._decl.undeclare()
        with self.cond:
            self.stopping = True
            self.cond.notify()
        self._thread.join(5)


def _serve_stub(transport: TransportConfig, run: str, cfg_dict: dict, latency_s: float, ready, stop) -> None:
    """The stub's process: server ZERO at latency 0, server DELAYED at `latency_s`, until `stop`."""
    from common.config import config_from_dict

    spec = make_spec(config_from_dict(cfg_dict).sim)
    session = open_session(transport)
    stubs = [StubDepth(session, Keys(run), spec, 0.0, ZERO), StubDepth(session, Keys(run), spec, latency_s, DELAYED)]
    ready.set()
    stop.wait()
    for s in stubs:
        s.close()
    close_session(session)


class _Discard:
    """The writer interface, storing nothing (the replay is not what is measured)."""
    next_seq, acked, resent = 0, -1, 0

    def send(self, env: int, rows: dict) -> int:
        self.next_seq += 1
        self.acked = self.next_seq - 1
        return self.acked

    def wait_acked(self, seq: int, timeout_s: float) -> bool:
        return True


def bench_config(cfg: Config, envs: int, groups: int) -> Config:
    """`cfg` with an actor of `envs` envs in `groups` groups asking the oracle depth server over Zenoh."""
    actor = dataclasses.replace(cfg.actor, envs_per_actor=envs, depth_pipeline=groups)
    validate(actor, "actor")  # a G the envs cannot make is refused, named
    return dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, depth_source="model"),
                               depth=dataclasses.replace(cfg.depth, model="oracle"), actor=actor)


def _seconds_per_step(worker, steps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(steps):
        worker.step()
    worker.flush(0.0)  # the last steps' depth in: a pipelined loop's steps counted whole
    return (time.perf_counter() - t0) / steps


def run_pipeline_bench(cfg: Config, envs: int = 16, groups: int = 4, latency_ms: float = 20.0, steps: int = PIPELINE_STEPS,
                       warmup: int = 5, repeats: int = 9, log=print) -> dict:
    """C, L, G, speedup (the blocking loop's s/step over the pipelined one's at L) and of_ideal (speedup over
    the ideal): the medians over the repeats of each repeat's own figures."""
    from common.config import to_dict
    from services.actor.worker import worker_from
    from services.depth.client import DepthClient, ServedDepth

    bench_config(cfg, envs, groups)  # a bad G refused before anything starts
    cfg = dataclasses.replace(cfg, depth=dataclasses.replace(cfg.depth, timeout_s=max(cfg.depth.timeout_s, 10.0)))
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(TransportConfig(mode="router", listen=[ep]))
    client = TransportConfig(mode="client", connect=[ep])
    ctx = mp.get_context("spawn")  # the stub's own interpreter: its replies never wait for the actor's GIL
    ready, stop = ctx.Event(), ctx.Event()
    stub = ctx.Process(target=_serve_stub, args=(client, cfg.run.name, to_dict(cfg), latency_ms / 1e3, ready, stop),
                       daemon=True)
    stub.start()
    session = open_session(client)
    workers = {}
    try:
        if not ready.wait(60):
            raise RuntimeError("the stub depth server did not start within 60 s")
        for name, g, server in (("C", 1, ZERO), ("blocking", 1, DELAYED), ("pipelined", groups, DELAYED)):
            c = bench_config(cfg, envs, g)
            depth = ServedDepth(DepthClient.from_config(session, c, server=server), c.depth.patience_s)
            workers[name] = w = worker_from(c, "actor-0", 0, depth, _Discard())  # same seeds: the same episodes
            for _ in range(warmup):
                w.step()
        runs = {name: [] for name in workers}
        for r in range(repeats):
            for name, w in workers.items():
                runs[name].append(_seconds_per_step(w, steps))
            log(f"repeat {r + 1}/{repeats}: " + ", ".join(f"{n} {1e3 * v[-1]:.1f} ms/step" for n, v in runs.items()))
    finally:
        for w in workers.values():
            w.close()
        close_session(session)
        stop.set()
        stub.join(30)
        router.close()
    L = latency_ms / 1e3
    # each repeat's three runs are adjacent in time: ratios within a repeat see one machine load
    speedups = [b / p for b, p in zip(runs["blocking"], runs["pipelined"])]
    ideals = [(L + c) / max(L + c / groups, c) for c in runs["C"]]
    med = {name: statistics.median(v) for name, v in runs.items()}
    return {"envs": envs, "G": groups, "L_ms": latency_ms, "C_ms": 1e3 * med["C"], "steps": steps, "repeats": repeats,
            "blocking_ms_per_step": 1e3 * med["blocking"], "pipelined_ms_per_step": 1e3 * med["pipelined"],
            "speedup": statistics.median(speedups), "ideal": statistics.median(ideals),
            "of_ideal": statistics.median([s / i for s, i in zip(speedups, ideals)]),
            "runs_ms": {name: [round(1e3 * x, 2) for x in v] for name, v in runs.items()},
            "image_size": cfg.sim.image_size}
