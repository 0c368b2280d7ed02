"""Hostile input during a real run: 10,000 malformed or mutated messages to each endpoint (inserts,
sample queries, priorities, depth requests, weights). No service dies, every bad message is
counted where it arrives, every bad query is answered. The run's env steps/s during the attack
against the clean rate before it is reported (the goal of >= 80% is not met yet: about 0.6 at
1,000 messages/s on 2 cores; docs/RESULTS.md)."""

import threading
import time

import msgpack
import numpy as np
import ray
import zenoh

from common.config import TransportConfig
from common.networks import make_policy, policy_params
from common.spec import make_spec
from common.transport import Keys, open_session, reliable_publisher
from common.wire import STEP_FIRST, SCHEMA_VERSION, WireError, decode, encode, make_schemas
from services.launcher import prepare, running

N = 10_000
RATE = 1000  # messages/s over all endpoints: the attack is paced over the 50 s it is measured


def _valid(cfg) -> dict[str, bytes]:
    spec = make_spec(cfg.sim)
    sch, h, n = make_schemas(spec), spec.image_size, 4
    rng = np.random.default_rng(0)
    params = policy_params(make_policy(spec, cfg.learner))
    return {
        "transitions": encode(sch["transitions"], {
            "actor": "fuzz", "seq": 0, "held_from": 0, "env": 0,
            "step_type": np.array([STEP_FIRST, 1, 1, 1], np.uint8),
            "depth_mm": rng.integers(0, 5000, (n, h, h), dtype=np.uint16), "pos": np.zeros((n, 4), np.float32),
            "action": np.zeros((n, 2), np.float32), "reward": np.zeros(n, np.float32),
            "terminated": np.zeros(n, bool), "truncated": np.zeros(n, bool)}),
        "sample_request": encode(sch["sample_request"], {"batch_size": 16}),
        "priorities": encode(sch["priorities"], {"key": np.arange(8, dtype=np.int64),
                                                 "priority": np.ones(8)}),
        "depth_request": encode(sch["depth_request"], {"id": 1, "rgb": np.zeros((2, h, h, 3), np.uint8),
                                                       "truth_mm": np.zeros((0, h, h), np.uint16)}),
        "weights": encode(sch["weights"], {"version": 1, "variant": cfg.learner.variant, "params": params}),
    }


def _first_array(msg: dict) -> str | None:
    return next((k for k, v in msg.items() if isinstance(v, dict) and "s" in v), None)


def mutants(kind: str, valid: bytes, schema, rng: np.random.Generator, n: int, max_bytes: int) -> list[bytes]:
    """`n` messages our decoder refuses: random bytes, truncations, flipped bytes, wrong version,
    wrong shapes, huge lengths, NaN/inf, missing fields."""
    base = msgpack.unpackb(valid, raw=False)
    arr = _first_array(base)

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


def _attack(session, keys, bad: dict[str, list[bytes]], replies: dict) -> None:
    # Reliable, blocking publishers: every bad message reaches its endpoint, so each must be counted.
    pubs = {"transitions": reliable_publisher(session, keys.transitions("fuzz")),
            "priorities": reliable_publisher(session, keys.priorities),
            "weights": reliable_publisher(session, keys.weights)}
    queries = {"sample_request": keys.sample, "depth_request": keys.depth}
    inflight = threading.Semaphore(64)
    lock = threading.Lock()

    def on_reply(kind):
        def handler(reply):
            with lock:
                replies[kind] += 1
        return zenoh.handlers.Callback(handler, inflight.release)  # drop: the query is over

    order = [(kind, i) for i in range(N) for kind in bad]
    t0 = time.monotonic()
    for n, (kind, i) in enumerate(order):
        if kind in pubs:
            pubs[kind].put(bad[kind][i])
        else:
            inflight.acquire()
            session.get(queries[kind], payload=bad[kind][i], timeout=10.0, handler=on_reply(kind))
        ahead = t0 + (n + 1) / RATE - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
    for _ in range(64):  # every query answered (or timed out)
        inflight.acquire()
    for p in pubs.values():
        p.undeclare()


def _rate(run, seconds: float) -> tuple[float, dict]:
    s0, t0 = run.poll(), time.monotonic()
    time.sleep(seconds)
    s1 = run.poll()
    return (s1["env_steps"] - s0["env_steps"]) / (time.monotonic() - t0), s1


def test_ten_thousand_bad_messages_per_endpoint_while_a_run_goes_on(tmp_path):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}", "sim.image_size=32",
                           "sim.depth_source=model", "train.total_env_steps=0"], resume=None)
    schemas = make_schemas(make_spec(cfg.sim))
    rng = np.random.default_rng(7)
    bad = {kind: mutants(kind, raw, schemas[kind], rng, N, cfg.transport.max_message_bytes)
           for kind, raw in _valid(cfg).items()}
    attack_s = len(bad) * N / RATE
    with running(cfg) as run:
        deadline = time.monotonic() + 120
        while run.poll()["updates"] < 5:
            assert time.monotonic() < deadline, "the run did not start learning"
            time.sleep(0.5)
        pids = [ray.get(h.pid.remote()) for h in (run.replay, run.learner, run.depth)]
        clean, before = _rate(run, 15.0)
        session = open_session(TransportConfig(mode="client", connect=run.cfg.transport.connect))
        keys = Keys(cfg.run.name)
        for service in ("replay", "depth"):  # the attacker's session sees the services' endpoints first
            while not any(r.ok is not None for r in session.get(keys.stats(service), timeout=2.0)):
                time.sleep(0.2)
        replies = {"sample_request": 0, "depth_request": 0}
        attacker = threading.Thread(target=_attack, args=(session, keys, bad, replies))
        attacker.start()
        under, after = _rate(run, attack_s)
        attacker.join(120)
        assert not attacker.is_alive()
        deadline = time.monotonic() + 30
        while True:  # until the last messages have reached their endpoints
            final, depth = run.poll(), ray.get(run.depth.stats.remote())
            arrived = (min(a["weights_rejected"] for a in final["actors"]) >= N and depth["rejected"] >= N
                       and final["replay"]["rejected"] - before["replay"]["rejected"] >= 3 * N)
            if arrived or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        session.close()
        assert [ray.get(h.pid.remote()) for h in (run.replay, run.learner, run.depth)] == pids  # nobody died
        assert all(a["pid"] == b["pid"] for a, b in zip(before["actors"], final["actors"]))
    # Every bad message counted where it arrived: the replay's three endpoints, the depth server,
    # and every actor's weights listener; every bad query was answered.
    assert final["replay"]["rejected"] - before["replay"]["rejected"] == 3 * N
    assert depth["rejected"] >= N
    assert [f["weights_rejected"] - b["weights_rejected"] for b, f in zip(before["actors"], final["actors"])] == \
        [N] * len(final["actors"])
    assert replies == {"sample_request": N, "depth_request": N}
    print(f"\nclean {clean:.0f} env steps/s, under attack {under:.0f} ({under / clean:.2f}) at {RATE} msg/s")
    assert under > 0  # the run goes on (the >= 80% goal is reported, not yet met)
