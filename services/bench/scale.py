"""`sesa bench scale`: the per-operation costs of the parts that scale out, on the real services.

For each K measured: a Zenoh router (`sesa router`), K replay shards (`python -m services.replay --shard I`)
and K depth servers (`python -m services.depth --server I`), each a process of its own logging to
runs/bench-scale/, and then two phases, their budgets in counts:

- insert: N stub actors (a process each) step `steps` times: each step one real depth query of its `envs`
  synthetic frames (no rendering) to server i % K, and its rows, in chunks of actor.chunk_rows, through a
  real `TransitionWriter` to its shard (`shard_of`), at most actor.ack_window chunks unacknowledged;
- sample: a stub learner draws `updates` batches through the real sampler (`ShardedReplayClient` for K > 1,
  prefetched as the learner reads), waits `update_ms` per update (the update's own time on, say, a GPU)
  and sends each batch's priorities back to their shards.

The shards run with no rate limit (min_size 1, samples_per_insert 0): what is measured is the servers, not a
learner's pace. CPU seconds are each child's utime + stime from /proc over the phase: a shard's over the
insert phase per row stored, over the sample phase per sampled row; a depth server's per frame; the
router's over both phases per message it routed (every put, query and reply the clients sent or got, counted
at the clients). `saturates_first`: the part whose one process would need the most of a core for the
configured learner (1000 / update_ms updates/s of learner.batch_size, replay.samples_per_insert), from those
costs. Then `sesa bench pipeline`'s measurement (`run_pipeline_bench`) for the depth pipeline's figures.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import queue
import socket
import statistics
import sys
import tempfile
import threading
import time
import traceback

import numpy as np

from common.config import Config, TransportConfig, config_from_dict, to_dict
from common.spec import make_spec
from common.transport import Keys, close_session, free_port, open_session
from services.bench.children import ROOT, Child, bench_dir, config_preset
from services.bench.replay import _chunks
from services.replay.client import Prefetcher, ReplayClient, TransitionWriter
from services.replay.shards import ShardedReplayClient, shard_of

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
START_S = 180.0  # a child's start (torch, the table, the model) on a loaded machine


def cpu_s(pid: int) -> float:
    """The process's CPU seconds so far, all its threads (utime + stime of /proc/<pid>/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()  # after the command name, which may hold spaces
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


class Counted:
    """A shard's `ReplayClient`, counting the messages its calls put through the router (a query and its
    reply are two)."""

    def __init__(self, client: ReplayClient):
        self.client, self.messages, self._lock = client, 0, threading.Lock()

    def _count(self, n: int) -> None:
        with self._lock:
            self.messages += n

    def sample(self, *args, **kw):
        self._count(2)
        return self.client.sample(*args, **kw)

    def update_priorities(self, keys, priorities) -> None:
        self._count(1)
        self.client.update_priorities(keys, priorities)

    def stats(self) -> dict:
        self._count(2)
        return self.client.stats()


def _stub_actor(cfg_dict: dict, transport: TransportConfig, index: int, steps: int, envs: int, rate: float,
                out) -> None:
    """One stub actor's process: `steps` steps of `envs` synthetic frames at `rate` steps/s (0: at once)."""
    try:
        out.put(_act(config_from_dict(cfg_dict), transport, index, steps, envs, rate))
    except Exception:
        out.put({"actor": index, "error": traceback.format_exc()})


def _act(cfg: Config, transport: TransportConfig, index: int, steps: int, envs: int, rate: float) -> dict:
    from services.depth.client import DepthClient

    spec, K, actor = make_spec(cfg.sim), cfg.replay.shards, f"actor-{index}"
    keys = Keys(cfg.run.name).for_shard(shard_of(actor, K), K)
    rng, size, rows = np.random.default_rng(index), cfg.sim.image_size, cfg.actor.chunk_rows
    rgb = rng.integers(0, 256, (envs, size, size, 3), dtype=np.uint8)
    oracle = cfg.depth.model == "oracle"
    truth = rng.uniform(0.2, 2.0, (envs, size, size)).astype(np.float32) if oracle else None
    pool = _chunks(rng, 4, rows, cfg)
    acks = [0]
    session = open_session(transport)
    try:
        sub = session.declare_subscriber(keys.acks(actor), lambda _: acks.__setitem__(0, acks[0] + 1))
        writer = TransitionWriter(session, keys, spec, actor)
        depth = DepthClient(session, keys, spec, cfg.depth.timeout_s, cfg.depth.retries, send_truth=oracle,
                            server=index % cfg.depth.servers)
        window, pending, frames, t0 = cfg.actor.ack_window, 0, 0, time.monotonic()
        for step in range(steps):
            if rate > 0 and (wait := t0 + step / rate - time.monotonic()) > 0:
                time.sleep(wait)
            depth.predict_mm(rgb, truth)
            frames, pending = frames + envs, pending + envs
            while pending >= rows:
                if writer.next_seq - writer.acked > window and not writer.wait_acked(writer.next_seq - window, 60):
                    raise RuntimeError(f"{actor}: no ack for chunk {writer.next_seq - window} within 60 s")
                writer.send(0, pool[writer.next_seq % len(pool)])
                pending -= rows
        if writer.next_seq and not writer.wait_acked(writer.next_seq - 1, 120):
            raise RuntimeError(f"{actor}: its last chunk not acknowledged within 120 s")
        seconds = time.monotonic() - t0
        writer.close()
        sub.undeclare()
    finally:
        close_session(session)
    queries = depth.counts["requests"] + depth.counts["retries"]
    return {"actor": index, "rows": writer.next_seq * rows, "frames": frames, "seconds": seconds,
            "messages": writer.next_seq + writer.resent + acks[0] + 2 * queries}


def _wait_listening(endpoint: str, child: Child) -> None:
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + START_S
    while time.monotonic() < deadline:
        child.check_alive()
        with socket.socket() as s:
            if s.connect_ex((host, int(port))) == 0:
                return
        time.sleep(0.2)
    raise child.failure(f"the router did not listen on {endpoint} within {START_S:.0f}s")


def _wait_answers(ask, child: Child, what: str) -> None:
    deadline = time.monotonic() + START_S
    while time.monotonic() < deadline:
        child.check_alive()
        try:
            ask()
            return
        except (TimeoutError, RuntimeError):
            time.sleep(0.5)
    raise child.failure(f"{what} did not answer within {START_S:.0f}s")


def bench_config(cfg: Config, K: int, capacity: int) -> Config:
    """`cfg` with K shards and K depth servers, each shard holding every row sent, no rate limit, no experts."""
    return dataclasses.replace(
        cfg, replay=dataclasses.replace(cfg.replay, shards=K, capacity=capacity, expert_dir="", min_size=1,
                                        samples_per_insert=0.0, snapshot_every_s=0.0),
        depth=dataclasses.replace(cfg.depth, servers=K))


class Services:
    """The router, the K replay shards and the K depth servers of one measurement, as child processes."""

    def __init__(self, cfg: Config, tmp: str, run: int):
        K, folder = cfg.replay.shards, bench_dir("scale")
        preset, py = config_preset(cfg, folder), sys.executable
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        client = ["transport.mode=client", f"transport.connect=[{self.endpoint}]", "transport.listen=[]"]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.router = Child("router", [py, "-m", "services.cli", "router", "--preset", preset,
                                       f"train.router_listen={self.endpoint}"], folder / f"router-K{K}-{run}.log",
                            cwd=ROOT, env=env)
        self.shards, self.depths = [], []
        try:
            _wait_listening(self.endpoint, self.router)
            for i in range(K):
                self.shards.append(Child(f"replay shard {i}", [
                    py, "-m", "services.replay", *(["--shard", str(i)] if K > 1 else []), "--preset", preset,
                    f"replay.snapshot_dir={tmp}/shard-{i}", *client], folder / f"replay-{i}-K{K}-{run}.log",
                    cwd=ROOT, env=env))
                self.depths.append(Child(f"depth server {i}", [
                    py, "-m", "services.depth", "--server", str(i), "--preset", preset, *client],
                    folder / f"depth-{i}-K{K}-{run}.log", cwd=ROOT, env=env))
        except BaseException:
            self.stop()
            raise

    @property
    def transport(self) -> TransportConfig:
        return TransportConfig(mode="client", connect=[self.endpoint])

    def cpu(self) -> dict[str, float]:
        return {"router": cpu_s(self.router.proc.pid), "replay": sum(cpu_s(c.proc.pid) for c in self.shards),
                "depth": sum(cpu_s(c.proc.pid) for c in self.depths)}

    def check_alive(self) -> None:
        for c in (self.router, *self.shards, *self.depths):
            c.check_alive()

    def stop(self) -> None:
        for c in (*self.depths, *self.shards, self.router):
            c.kill()  # a bench's children have nothing to save


def _wait_ready(cfg: Config, services: Services, session, clients: list[ReplayClient]) -> None:
    from services.depth.client import DepthClient

    spec, size = make_spec(cfg.sim), cfg.sim.image_size
    for i, (client, shard) in enumerate(zip(clients, services.shards)):
        _wait_answers(client.stats, shard, f"replay shard {i}")
    for i, server in enumerate(services.depths):
        depth = DepthClient(session, Keys(cfg.run.name), spec, 1.0, 0, send_truth=cfg.depth.model == "oracle",
                            server=i)
        frame, truth = np.zeros((1, size, size, 3), np.uint8), np.ones((1, size, size), np.float32)
        _wait_answers(lambda: depth.predict_mm(frame, truth), server, f"depth server {i}")


def _insert_phase(cfg: Config, services: Services, actors: int, steps: int, envs: int, rate: float) -> dict:
    ctx = mp.get_context("spawn")  # each actor its own interpreter, as deployed
    out = ctx.Queue()
    procs = [ctx.Process(target=_stub_actor, args=(to_dict(cfg), services.transport, i, steps, envs, rate, out),
                         daemon=True) for i in range(actors)]
    cpu0, t0 = services.cpu(), time.perf_counter()
    for p in procs:
        p.start()
    results = []
    try:
        while len(results) < actors:
            services.check_alive()
            try:
                results.append(out.get(timeout=1.0))
            except queue.Empty:
                if not any(p.is_alive() for p in procs) and out.empty():
                    raise RuntimeError("a stub actor ended without a result") from None
    finally:
        for p in procs:
            p.join(30)
    seconds, cpu1 = time.perf_counter() - t0, services.cpu()
    if errors := [r["error"] for r in results if "error" in r]:
        raise RuntimeError("stub actor failed:\n" + errors[0])
    return {"seconds": seconds, "rows": sum(r["rows"] for r in results), "frames": sum(r["frames"] for r in results),
            "messages": sum(r["messages"] for r in results), "cpu": {k: cpu1[k] - cpu0[k] for k in cpu1}}


def _sample_phase(cfg: Config, services: Services, clients: list[Counted], updates: int, update_ms: float,
                  warmup: int = 5) -> dict:
    K, B = len(clients), cfg.learner.batch_size
    client = clients[0] if K == 1 else ShardedReplayClient(clients, cfg.replay, None, cfg.run.seed)
    rng = np.random.default_rng(2)
    prefetch = Prefetcher(client, B, depth=cfg.learner.prefetch)  # as the learner reads
    try:
        for u in range(warmup + updates):
            if u == warmup:
                cpu0, msgs0, t0 = services.cpu(), sum(c.messages for c in clients), time.perf_counter()
            batch = prefetch.get(30.0)
            time.sleep(update_ms / 1e3)  # the update itself
            client.update_priorities(batch["key"], rng.uniform(0.1, 2.0, len(batch["key"])))
        seconds, cpu1 = time.perf_counter() - t0, services.cpu()
    finally:
        prefetch.close()
        if K > 1:
            client.close()
    return {"seconds": seconds, "updates": updates, "rows": updates * B,
            "messages": sum(c.messages for c in clients) - msgs0, "cpu": {k: cpu1[k] - cpu0[k] for k in cpu1}}


def _stored_rows(clients: list[Counted]) -> int:
    return sum(int(c.client.stats()["agent_rows_total"]) for c in clients)


def measure(cfg: Config, K: int, actors: int, steps: int, envs: int, rate: float, updates: int, update_ms: float,
            run: int) -> dict:
    """One measurement at K shards and K depth servers: both phases, their counts and CPU seconds."""
    sent_rows = actors * (steps * envs // cfg.actor.chunk_rows) * cfg.actor.chunk_rows
    cfg = bench_config(cfg, K, capacity=max(1000, sent_rows))  # every row kept: stored rows are countable
    spec, keys = make_spec(cfg.sim), Keys(cfg.run.name)
    with tempfile.TemporaryDirectory() as tmp:
        services = Services(cfg, tmp, run)
        try:
            session = open_session(services.transport)
            try:
                clients = [Counted(ReplayClient(session, keys.for_shard(i, K), spec, timeout_s=10)) for i in range(K)]
                _wait_ready(cfg, services, session, [c.client for c in clients])
                insert = _insert_phase(cfg, services, actors, steps, envs, rate)
                stored = _stored_rows(clients)
                sample = _sample_phase(cfg, services, clients, updates, update_ms)
            finally:
                close_session(session)
        finally:
            services.stop()
    return {"K": K, "insert": insert, "sample": sample, "stored_rows": stored, "lost_rows": insert["rows"] - stored}


def costs(m: dict) -> dict:
    """One measurement's per-operation costs (CPU seconds) and rates."""
    ins, smp = m["insert"], m["sample"]
    return {"cpu_s_per_insert": ins["cpu"]["replay"] / ins["rows"],
            "cpu_s_per_sample": smp["cpu"]["replay"] / smp["rows"],
            "cpu_s_per_batch": smp["cpu"]["replay"] / smp["updates"],
            "cpu_s_per_depth_frame": ins["cpu"]["depth"] / ins["frames"],
            "cpu_s_per_routed_msg": (ins["cpu"]["router"] + smp["cpu"]["router"]) / (ins["messages"] + smp["messages"]),
            "messages_per_row": ins["messages"] / ins["rows"], "messages_per_update": smp["messages"] / smp["updates"],
            "replay_batches_per_s": smp["updates"] / smp["seconds"],
            "depth_frames_per_s": ins["frames"] / ins["seconds"], "inserted_rows_per_s": ins["rows"] / ins["seconds"]}


def demand(c: dict, updates_per_s: float, batch: int, samples_per_insert: float) -> dict[str, float]:
    """The cores one process of each part needs for a learner of `updates_per_s` updates of `batch`."""
    rows_per_s = updates_per_s * batch / samples_per_insert  # = env steps/s: one row per env step
    return {"replay": updates_per_s * batch * c["cpu_s_per_sample"] + rows_per_s * c["cpu_s_per_insert"],
            "depth": rows_per_s * c["cpu_s_per_depth_frame"],
            "router": (updates_per_s * c["messages_per_update"] + rows_per_s * c["messages_per_row"])
            * c["cpu_s_per_routed_msg"]}


def run_scale_bench(cfg: Config, shards: tuple[int, ...] = (1, 2), actors: int = 4, steps: int = 200, envs: int = 8,
                    rate: float = 0.0, updates: int = 200, update_ms: float = 4.0, repeats: int = 3,
                    pipeline: dict | None = None, log=print) -> dict:
    """Every K of `shards` measured `repeats` times, alternating; each figure the median over the repeats.
    `pipeline`: run_pipeline_bench's arguments."""
    from services.bench.pipeline import run_pipeline_bench

    runs: dict[int, list[dict]] = {K: [] for K in shards}
    lost = 0
    for r in range(repeats):
        for K in shards:
            m = measure(cfg, K, actors, steps, envs, rate, updates, update_ms, r)
            lost += m["lost_rows"]
            runs[K].append(costs(m))
            c = runs[K][-1]
            log(f"repeat {r + 1}/{repeats}, K={K}: {c['replay_batches_per_s']:.0f} batches/s, "
                f"{c['depth_frames_per_s']:.0f} depth frames/s, {c['inserted_rows_per_s']:.0f} rows/s; "
                f"{m['lost_rows']} rows lost")
    med = {K: {k: statistics.median(run[k] for run in rs) for k in rs[0]} for K, rs in runs.items()}
    k0 = shards[0]
    base = med[k0]  # the per-operation costs: one shard, one depth server
    pipe = run_pipeline_bench(cfg, log=log, **(pipeline or {}))
    U, B, R = 1e3 / update_ms, cfg.learner.batch_size, cfg.replay.samples_per_insert
    need = demand(base, U, B, R)
    out = {"replay_batches_per_s": {str(K): med[K]["replay_batches_per_s"] for K in shards},
           "depth_frames_per_s": {str(K): med[K]["depth_frames_per_s"] for K in shards},
           "depth_pipeline_speedup": pipe["speedup"], "depth_pipeline_of_ideal": pipe["of_ideal"],
           "depth_pipeline_C_ms": pipe["C_ms"], "depth_pipeline_L_ms": pipe["L_ms"], "depth_pipeline_G": pipe["G"],
           "cpu_s_per_sample": base["cpu_s_per_sample"], "cpu_s_per_sample_unit": "sampled batch row",
           "cpu_s_per_batch": base["cpu_s_per_batch"], "cpu_s_per_insert": base["cpu_s_per_insert"],
           "cpu_s_per_depth_frame": base["cpu_s_per_depth_frame"], "cpu_s_per_routed_msg": base["cpu_s_per_routed_msg"],
           "costs_at_K": k0, "demand_cores": need, "saturates_first": max(need, key=need.get),
           "learner": {"updates_per_s": U, "batch": B, "samples_per_insert": R, "env_steps_per_s": U * B / R},
           "lost_rows": lost, "per_k": {str(K): med[K] for K in shards},
           "batches_per_s_ratio": {str(K): statistics.median(a["replay_batches_per_s"] / b["replay_batches_per_s"]
                                                             for a, b in zip(runs[K], runs[k0])) for K in shards},
           "actors": actors, "steps": steps, "envs": envs, "rate": rate, "updates": updates, "update_ms": update_ms,
           "repeats": repeats, "image_size": cfg.sim.image_size, "depth_model": cfg.depth.model,
           "cpu_count": os.cpu_count(), "pipeline": pipe}
    return out
