"""Hostile input during a real run: N malformed or mutated messages to each endpoint (inserts,
sample queries, priorities, depth requests, weights). No service dies, every bad message is
counted where it arrives, every bad query is answered. The run's env steps/s during the attack
against the clean rate before it is printed; the >= 80% goal is measured by `sesa bench fuzz`
(docs/results.md), speed goals are not asserted in tests. `make test` runs it with 300 messages an
endpoint; the 10,000-message soak (about 2 minutes of attack) runs in `make test-long`."""

import threading
import time

import pytest
import ray

from common.config import TransportConfig
from common.transport import Keys, open_session, request
from services.bench.fuzz import attack, endpoint_key, make_attack
from services.run.launcher import _alive, prepare, running

RATE = 500  # messages/s over all endpoints: the soak's attack is paced over the 100 s it is measured


def _rate(run, seconds: float) -> tuple[float, dict]:
    s0, t0 = run.poll(), time.monotonic()
    time.sleep(seconds)
    s1 = run.poll()
    return (s1["env_steps"] - s0["env_steps"]) / (time.monotonic() - t0), s1


@pytest.mark.parametrize("N", [300, pytest.param(10_000, marks=pytest.mark.long)], ids=["short", "soak"])
def test_bad_messages_to_every_endpoint_while_a_run_goes_on(tmp_path, N):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}", "sim.image_size=32",
                           "sim.depth_source=model", "train.total_env_steps=0"], resume=None)
    bad = make_attack(cfg, N)
    attack_s = len(bad) * N / RATE
    with running(cfg) as run:
        deadline = time.monotonic() + 120
        while run.poll()["updates"] < 5:
            assert time.monotonic() < deadline, "the run did not start learning"
            time.sleep(0.5)
        pids = [ray.get(h.pid.remote()) for h in (run.replay, run.learner, run.depth)]
        clean, before = _rate(run, min(15.0, 3.0 + N / 1000))
        session = open_session(TransportConfig(mode="client", connect=run.cfg.transport.connect))
        keys = Keys(cfg.run.name)
        for service in ("replay", "depth"):  # the attacker's session sees the services' endpoints first
            while request(session, keys.stats(service), None, 2.0) is None:
                time.sleep(0.2)
        # a link closed at a router would lose what it held
        closed_before = {n: r["links_closed"] for n, r in run.router.stats().items()}
        replies, unanswered = {"sample_request": 0, "depth_request": 0}, []
        attacker = threading.Thread(target=attack, args=(session, keys, bad, RATE),
                                    kwargs={"replies": replies, "unanswered": unanswered})
        attacker.start()
        under, after = _rate(run, attack_s)
        attacker.join(120)
        assert not attacker.is_alive()
        # A query whose reply did not come within the attacker's 10 s is asked again, so that every
        # bad query is counted where it arrives. A few at most: queries block rather than drop.
        assert len(unanswered) <= 10, unanswered
        for kind, i in unanswered:
            if any(request(session, endpoint_key(keys, kind), bad[kind][i], 10.0) is not None for _ in range(3)):
                replies[kind] += 1
        deadline = time.monotonic() + 60
        while True:  # until the last messages have reached their endpoints
            final, depth = run.poll(), ray.get(run.depth.stats.remote())
            arrived = (min(a["weights_rejected"] for a in final["actors"]) >= N and depth["rejected"] >= N
                       and final["replay"]["rejected"] - before["replay"]["rejected"] >= 3 * N)
            if arrived or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        # the attacker's own session closes below, after this
        closed = [c for n, r in run.router.stats().items() for c in r["links_closed"][len(closed_before[n]):]]
        session.close()
        assert [ray.get(h.pid.remote()) for h in (run.replay, run.learner, run.depth)] == pids  # nobody died
        assert all(a["pid"] == b["pid"] for a, b in zip(before["actors"], final["actors"]))
        pids += [a["pid"] for a in final["actors"]]
    # no worker of the run's Ray node is left behind (four once were, busy long after the test)
    assert not [pid for pid in pids if _alive(pid)]
    # Every bad message counted where it arrived: the replay's three endpoints, the depth server,
    # and every actor's weights listener; every bad query was answered.
    counts = {"replay": final["replay"]["rejected"] - before["replay"]["rejected"], "depth": depth["rejected"],
              "weights": [f["weights_rejected"] - b["weights_rejected"] for b, f in zip(before["actors"],
                                                                                     final["actors"])],
              "weights ring overflows": [f["weights_overflows"] for f in final["actors"]],
              "replies": replies, "asked again": len(unanswered), "links closed at the router": closed}
    again = sum(kind == "sample_request" for kind, _ in unanswered)  # counted twice if the first one was late
    why = str(counts)  # whole: pytest shortens a dict's repr
    assert 3 * N <= counts["replay"] <= 3 * N + again, why
    assert counts["depth"] >= N, why
    # every weights message counted, unless the actor's ring overflowed (counted; only the newest matter)
    assert all(w == N or (w < N and o) for w, o in zip(counts["weights"], counts["weights ring overflows"])), why
    assert replies == {"sample_request": N, "depth_request": N}, why
    print(f"\nclean {clean:.0f} env steps/s, under attack {under:.0f} ({under / clean:.2f}) at {RATE} msg/s; {counts}")
    assert under > 0  # the run goes on
