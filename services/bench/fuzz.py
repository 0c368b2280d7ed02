"""Hostile input for every Zenoh endpoint of a run, and `sesa bench fuzz`.

`mutants` makes messages our decoder refuses (random bytes, truncations, flipped bytes, wrong
version, missing or extra fields, wrong shapes, dtypes, huge lengths, NaN/inf) from one valid
message per endpoint; `attack` sends them paced at a given rate. The fuzz test checks that each
one is counted where it arrives; the bench measures what an attack costs a run: env steps/s in
attack windows against clean windows in between (same run, alternating), with the CPU each
process spent, to show where the cost goes.
"""

from __future__ import annotations

import os
import queue
import statistics
import threading
import time

import msgpack
import numpy as np
import zenoh

from common.config import Config, TransportConfig
from common.networks import make_policy, policy_params
from common.spec import DEPTH_MM, RGB, STEP_FIRST, STEP_MID, STEP_TYPE, Spec, make_rows, make_spec
from common.transport import Keys, open_session, reliable_publisher
from common.wire import SCHEMA_VERSION, WireError, decode, encode, make_schemas
from services.bench.children import print_ray_logs
from services.bench.names import KINDS

QUERIES = ("sample_request", "depth_request")  # the kinds sent as queries; the others are published


def endpoint_key(keys: Keys, kind: str) -> str:
    """The key expression a message of `kind` is sent to."""
    return {"transitions": keys.transitions("fuzz"), "priorities": keys.priorities, "weights": keys.weights,
            "sample_request": keys.sample, "depth_request": keys.depth}[kind]


def valid_messages(cfg: Config, spec: Spec | None = None) -> dict[str, bytes]:
    """One well-formed message per endpoint kind (the seeds the mutants are made from), for
    `spec` (default: the config's; a test may pass one with another row signature)."""
    spec = spec or make_spec(cfg.sim)
    sch, depth, n = make_schemas(spec), spec.row(DEPTH_MM), 4
    rng = np.random.default_rng(0)
    params = policy_params(make_policy(spec, cfg.learner))
    rows = make_rows(spec.row_signature, n)  # every field of the row signature: zeros but for these two
    rows[STEP_TYPE][:] = [STEP_FIRST] + [STEP_MID] * (n - 1)  # an episode's first rows
    rows[DEPTH_MM][:] = rng.integers(0, 5000, rows[DEPTH_MM].shape, dtype=depth.dtype)
    return {
        "transitions": encode(sch["transitions"], {"actor": "fuzz", "seq": 0, "held_from": 0, "env": 0, **rows}),
        "sample_request": encode(sch["sample_request"], {"batch_size": 16, "learner": "fuzz", "drawn": 0,
                                                         "others": 0}),
        "priorities": encode(sch["priorities"], {"key": np.arange(8, dtype=np.int64),
                                                 "priority": np.ones(8)}),
        "depth_request": encode(sch["depth_request"], {"id": 1, "rgb": np.zeros((2, *spec[RGB].shape), spec[RGB].dtype),
                                                       "truth_mm": np.zeros((0, *depth.shape), depth.dtype)}),
        "weights": encode(sch["weights"], {"version": 1, "variant": cfg.learner.variant, "params": params}),
    }


def _first_array(msg: dict) -> str | None:
    return next((k for k, v in msg.items() if isinstance(v, dict) and "s" in v), None)


def mutants(valid: bytes, schema, rng: np.random.Generator, n: int, max_bytes: int) -> list[bytes]:
    """`n` messages our decoder refuses, made from `valid` in turn by each way of spoiling it."""
    arr = _first_array(msgpack.unpackb(valid, raw=False))

    def flipped():
        b = bytearray(valid)
        for i in rng.integers(0, len(b), 1 + int(rng.integers(0, 4))):
            b[i] ^= int(rng.integers(1, 256))
        return bytes(b)

    def edited(change):
        m = msgpack.unpackb(valid, raw=False)  # a fresh copy to change
        change(m)
        return msgpack.packb(m, use_bin_type=True)

    def nonfinite(m):
        """NaN or inf into the first float array (top level, or in a map of arrays as in weights)."""
        arrays = [v for v in m.values() if isinstance(v, dict) and "d" in v]
        arrays += [a for v in m.values() if isinstance(v, dict) and "d" not in v for a in v.values()]
        for a in arrays:
            if isinstance(a, dict) and a.get("d") in ("<f4", "<f8") and a["b"]:
                x = np.frombuffer(a["b"], a["d"]).copy()
                x[int(rng.integers(0, len(x)))] = rng.choice([np.nan, np.inf, -np.inf])
                a["b"] = x.tobytes()
                return

    makers = [
        lambda: rng.bytes(int(rng.integers(0, 300))),
        lambda: valid[:int(rng.integers(0, len(valid)))],
        flipped,
        lambda: edited(lambda m: m.update(v=SCHEMA_VERSION + 1 + int(rng.integers(0, 100)))),
        lambda: edited(lambda m: m.pop(next(k for k in m if k not in ("v", "k"))) and None),
        lambda: edited(lambda m: m.update(extra=1)),
        lambda: edited(nonfinite),
    ]
    if arr is not None:
        makers += [
            lambda: edited(lambda m: m[arr].update(s=[int(x) + 1 for x in m[arr]["s"]])),   # wrong shape
            lambda: edited(lambda m: m[arr].update(s=[2**40] + list(m[arr]["s"][1:]))),     # huge length
            lambda: edited(lambda m: m[arr].update(d="<f8" if m[arr]["d"] != "<f8" else "<i8")),  # wrong dtype
        ]
    out: list[bytes] = []
    tries = 0
    while len(out) < n:
        raw = makers[tries % len(makers)]()  # some makers cannot spoil every kind: they are skipped
        tries += 1
        if not raw:  # an empty payload may not reach an endpoint as a message at all
            continue
        try:
            decode(schema, raw, max_bytes)
        except WireError:
            out.append(raw)
    return out


def make_attack(cfg: Config, n: int, kinds=KINDS, seed: int = 7) -> dict[str, list[bytes]]:
    """`n` refused messages for each of `kinds`."""
    schemas = make_schemas(make_spec(cfg.sim))
    rng = np.random.default_rng(seed)
    valid = valid_messages(cfg)
    return {k: mutants(valid[k], schemas[k], rng, n, cfg.transport.max_message_bytes) for k in kinds}


def attack(session: zenoh.Session, keys: Keys, bad: dict[str, list[bytes]], rate: float,
           seconds: float | None = None, replies: dict[str, int] | None = None,
           unanswered: list[tuple[str, int]] | None = None) -> int:
    """Send `bad` round-robin over its kinds at `rate` messages/s: each list once, or cycled for
    `seconds`. Publishers and queriers block rather than drop (every message reaches its endpoint).
    With `replies` (a dict), at most 64 queries are in flight, every server reply is counted there,
    and each query that got none (timed out) is listed in `unanswered` as (kind, index); without,
    replies are not read (a flood does not wait for answers, and reading them is the attacker's
    own CPU, on the machine it attacks in the bench). Returns messages sent."""
    pubs = {k: reliable_publisher(session, endpoint_key(keys, k)) for k in bad if k not in QUERIES}
    queriers = {k: session.declare_querier(endpoint_key(keys, k), timeout=10.0,
                                           congestion_control=zenoh.CongestionControl.BLOCK)
                for k in bad if k in QUERIES}
    counting = replies is not None
    inflight, pending = threading.Semaphore(64), queue.SimpleQueue()

    def read_replies():
        # Replies are read from each query's channel on this thread: a Python callback per reply,
        # run on Zenoh's own threads, costs the attacker half again as much CPU per query.
        while (item := pending.get()) is not None:
            kind, i, channel = item
            got = sum(r.ok is not None for r in channel)  # a timeout is an error reply of Zenoh's own
            replies[kind] = replies.get(kind, 0) + got
            if not got and unanswered is not None:
                unanswered.append((kind, i))
            inflight.release()

    if counting:
        reader = threading.Thread(target=read_replies, daemon=True)
        reader.start()
    kinds, length = list(bad), min(len(v) for v in bad.values())
    total = len(kinds) * length if seconds is None else int(seconds * rate)
    t0 = time.monotonic()
    for n in range(total):
        kind, i = kinds[n % len(kinds)], (n // len(kinds)) % length
        if kind in pubs:
            pubs[kind].put(bad[kind][i])
        elif counting:
            inflight.acquire()
            pending.put((kind, i, queriers[kind].get(payload=bad[kind][i])))
        else:
            queriers[kind].get(payload=bad[kind][i])  # its replies go to a channel nobody reads
        ahead = t0 + (n + 1) / rate - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
    if counting:
        pending.put(None)
        reader.join()  # every query answered (or timed out)
    for d in (*pubs.values(), *queriers.values()):
        d.undeclare()
    return total


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system, all threads) a live process has used."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _total_cpu_s() -> float:
    with open("/proc/stat") as f:
        busy = [int(x) for x in f.readline().split()[1:]]
    return (sum(busy) - busy[3] - busy[4]) / os.sysconf("SC_CLK_TCK")  # all but idle and iowait


def _window(run, pids: dict[str, int], seconds: float, work=None) -> dict:
    """Env steps/s and CPU seconds per process over `seconds`, with `work` running meanwhile."""
    s0, c0, all0, t0 = run.poll()["env_steps"], {k: _cpu_s(p) for k, p in pids.items()}, _total_cpu_s(), \
        time.monotonic()
    if work is None:
        time.sleep(seconds)
    else:
        work()
    dt = time.monotonic() - t0
    cpu = {k: (_cpu_s(p) - c0[k]) / dt for k, p in pids.items()}
    cpu["other"] = (_total_cpu_s() - all0) / dt - sum(cpu.values())
    return {"steps_per_s": (run.poll()["env_steps"] - s0) / dt, "cpu": cpu}


def _attacker(conn, cfg_dict: dict, connect: list[str], per_kind: int, rate: float) -> None:
    """The bench's attacker, a process of its own (a stranger on the bus): runs `(kinds, seconds)`
    commands from `conn`, answering each with the number of messages sent."""
    from common.config import config_from_dict

    cfg = config_from_dict(cfg_dict)
    bad = make_attack(cfg, per_kind)
    session = open_session(TransportConfig(mode="client", connect=connect))
    conn.send("ready")
    while (command := conn.recv()) is not None:
        kinds, seconds = command
        conn.send(attack(session, Keys(cfg.run.name), {k: bad[k] for k in kinds}, rate, seconds))
    session.close()


def run_fuzz_bench(cfg: Config, rate: float, seconds: float, rounds: int, kinds: list[str]) -> dict:
    """For each of `kinds` (and "all": every kind at once), `rounds` attack windows of `seconds` at
    `rate` messages/s, each between two clean windows; the median ratio of env steps/s under attack
    to the mean of the clean windows on either side, and the extra CPU each process spent under
    attack (median over rounds, in cores)."""
    import multiprocessing

    import ray

    from common.config import to_dict
    from services.run.launcher import running

    plans = {k: [k] for k in kinds} | {"all": list(KINDS)}
    result: dict = {"rate_msg_per_s": rate, "seconds": seconds, "rounds": rounds, "kinds": {}}
    with running(cfg) as run:
        print_ray_logs()
        ctl, end = multiprocessing.get_context("spawn").Pipe()
        attacker = multiprocessing.get_context("spawn").Process(
            target=_attacker, args=(end, to_dict(cfg), run.cfg.transport.connect, max(100, int(rate * seconds)), rate),
            daemon=True)
        attacker.start()
        try:
            if not ctl.poll(300) or ctl.recv() != "ready":
                raise RuntimeError("the attacker process did not start")
            deadline = time.monotonic() + 180
            while run.poll()["updates"] < 5:
                if time.monotonic() > deadline:
                    raise RuntimeError("the run did not start learning within 180 s")
                time.sleep(0.5)
            st = run.poll()
            pids = {"attacker": attacker.pid, "driver": os.getpid(),
                    **{f"router-{i}": r["pid"] for i, r in enumerate(run.router.stats().values())},
                    "replay": ray.get(run.replay.pid.remote()), "learner": ray.get(run.learner.pid.remote())}
            if run.depth is not None:
                pids["depth"] = ray.get(run.depth.pid.remote())
            pids |= {f"actor-{i}": a["pid"] for i, a in enumerate(st["actors"])}

            def attack_window():
                ctl.send((plan, seconds))
                ctl.recv()

            for name, plan in plans.items():
                ratios, extra = [], []
                clean = [_window(run, pids, seconds)]
                for _ in range(rounds):  # each attack window against the clean ones on both sides (drift cancels)
                    under = _window(run, pids, seconds, attack_window)
                    clean.append(_window(run, pids, seconds))
                    around = clean[-2:]
                    ratios.append(under["steps_per_s"] / statistics.mean(c["steps_per_s"] for c in around))
                    extra.append({k: under["cpu"][k] - statistics.mean(c["cpu"][k] for c in around)
                                  for k in under["cpu"]})
                cores = {k: round(statistics.median(e[k] for e in extra), 3) for k in extra[0]}
                result["kinds"][name] = {"ratio_median": round(statistics.median(ratios), 3),
                                         "ratios": [round(r, 3) for r in ratios], "extra_cpu_cores": cores}
                print(f"{name:15s} under attack / clean {statistics.median(ratios):.2f} "
                      f"({', '.join(f'{r:.2f}' for r in ratios)}); extra CPU (cores): "
                      + ", ".join(f"{k} {v:+.2f}" for k, v in cores.items()), flush=True)
        finally:
            ctl.send(None)
            attacker.join(30)
    return result
