"""A receiver that stalls behind a router: what Zenoh's link timeout (`wait_before_close`) does to it.

These measure what Zenoh does in seconds, so two things besides Zenoh can change them, and the tests guard
against both: `isolated` runs each measurement in a process of its own (a session whose close gave up in one
measurement starves the next), and `unstalled` measures again where the machine stopped running the test."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from common.config import TransportConfig
from common.transport import (close_session, free_port, in_order, latest_value_publisher, open_session,
                              reliable_publisher, request)

log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[1]


def isolated(measure: str, **kwargs):
    """`measure(**kwargs)`, a function of this module named as a string, run in a fresh Python process: its
    result (through JSON, so a tuple comes back a list). A Zenoh session whose close gave up (10 s of flushing
    to a peer that stopped reading) lives on in its process with its tasks blocked on Zenoh's process-wide
    runtime, and every session opened after it in that process starves: after one such close the stall
    measurement got 179 of 300 in 132 s, after two the hung-subscriber one left 4 queries unanswered, the CI
    failure of 2026-12-23 to the figure. Its own process keeps one measurement's leftovers out of the next."""
    done = subprocess.run([sys.executable, "-m", "tests.stall", measure, json.dumps(kwargs)], cwd=ROOT,
                          capture_output=True, text=True, timeout=400)
    if done.stderr.strip():
        log.warning("%s(%s) said: %s", measure, kwargs, done.stderr.strip()[-2000:])
    if done.returncode:
        raise AssertionError(f"{measure}({kwargs}) exited {done.returncode}: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


class MachineWatch:
    """How long the machine stopped running this process while the block ran: the longest gap between a
    thread's 50 ms ticks. A paused VM or process finds its clock jumped when it runs again, and every Zenoh
    lease that ran out meanwhile closes its link, losing what was queued (SIGSTOP for 12 s, then SIGCONT, on
    the stall measurement: 261 of 300)."""

    def __init__(self, tick_s: float = 0.05):
        self.tick_s, self.longest_gap_s = tick_s, 0.0
        self._stop = threading.Event()

    def _watch(self, last: float) -> None:
        while True:
            stopped = self._stop.wait(self.tick_s)
            now = time.monotonic()
            self.longest_gap_s = max(self.longest_gap_s, now - last - self.tick_s)
            last = now
            if stopped:  # measured first: a pause that ends just before the block does is still seen
                return

    def __enter__(self) -> "MachineWatch":
        # the clock read here, not in the thread: a pause before the thread first runs is still seen
        self._thread = threading.Thread(target=self._watch, args=(time.monotonic(),), daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def unstalled(measure, *args, tries: int = 3, max_gap_s: float = 1.0, **kwargs):
    """`measure(*args, **kwargs)`, repeated where the machine stopped running this process `max_gap_s` or more
    during it (a stall is not what these measure); fails, saying so, where it did in every one of `tries`."""
    stalls = []
    for _ in range(tries):
        with MachineWatch() as watch:
            result = measure(*args, **kwargs)
        if watch.longest_gap_s < max_gap_s:
            return result
        stalls.append(f"{watch.longest_gap_s:.1f} s unscheduled (result {result!r})")
        log.warning("%s: the machine stalled, %s; measuring again", measure.__name__, stalls[-1])
    pytest.fail(f"the machine stalled in each of {tries} tries of {measure.__name__}: " + "; ".join(stalls))


@contextlib.contextmanager
def session(t: TransportConfig):
    """A session closed by `close_session`. What these helpers measure is the stall; a close after it that
    outlasts Zenoh's 10 s on a loaded machine (the queue to a stalled peer is flushed first) is logged."""
    s = open_session(t)
    try:
        yield s
    finally:
        close_session(s)


def stalled_subscriber_receives(block_close_s: float, stall_s: float = 2.5, n: int = 300,
                                router_ep: str | None = None) -> int:
    """Messages a subscriber gets out of `n` reliable blocking puts (200 KB each) when its callback
    stalls `stall_s` on the first one (the router's queue to it fills and blocks). The router is ours
    with `block_close_s`, or the one already listening on `router_ep`; the clients use `block_close_s`."""
    ep = router_ep or f"tcp/127.0.0.1:{free_port()}"
    t = TransportConfig(mode="client", connect=[ep], block_close_s=block_close_s)
    got = []

    def stall(sample):
        got.append(sample)
        if len(got) == 1:
            time.sleep(stall_s)

    router = contextlib.nullcontext() if router_ep else session(
        TransportConfig(mode="router", listen=[ep], block_close_s=block_close_s))
    with router, session(t) as slow, session(t) as sender:
        # on the receiving thread itself, where a stall holds up the link (behind the default callback
        # thread's queue it would not)
        sub = slow.declare_subscriber("t/stall", in_order(stall))
        time.sleep(0.3)
        pub = reliable_publisher(sender, "t/stall")
        for i in range(n):
            pub.put(i.to_bytes(4, "little") + bytes(200_000))
        # until all are in or none has come for the stall and 5 s more: a loaded machine delivers late, not less
        seen, since = len(got), time.monotonic()
        while len(got) < n and time.monotonic() - since < stall_s + 5:
            time.sleep(0.2)
            if len(got) > seen:
                seen, since = len(got), time.monotonic()
        time.sleep(0.5)
        sub.undeclare()
    return len(got)


HUNG_SUBSCRIBER = """
import sys, time
from common.config import TransportConfig
from common.transport import open_session
import zenoh
session = open_session(TransportConfig(mode="client", connect=[sys.argv[1]]))
subs = [session.declare_subscriber(k, zenoh.handlers.RingChannel(256)) for k in ("t/weights", "t/acks")]
print("ready", flush=True)
while True:  # reads everything while it runs; SIGSTOP makes it a hung process
    for s in subs:
        while s.try_recv() is not None:
            pass
    time.sleep(0.001)
"""


@contextlib.contextmanager
def hung_subscriber(ep: str):
    """HUNG_SUBSCRIBER's process on router `ep`, reading until the caller stops it (SIGSTOP); killed on exit
    (SIGKILL ends a stopped process too)."""
    hung = subprocess.Popen([sys.executable, "-c", HUNG_SUBSCRIBER, ep], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert hung.stdout.readline().strip() == "ready"
        yield hung
    finally:
        hung.kill()
        hung.wait()


WEIGHTS_PUBLISHERS = {"reliable": reliable_publisher, "latest_value": latest_value_publisher}


def flows_while_a_subscriber_hangs(weights_publisher: str, hang_s: float = 12.0) -> tuple[int, float]:
    """A subscriber process of a weights-like stream (1 MB puts, 20 a second, from WEIGHTS_PUBLISHERS'
    `weights_publisher`) and of a trickle of acks (reliable blocking) is stopped with SIGSTOP for `hang_s`;
    meanwhile two other sessions on the same router query each other. Returns (queries unanswered within 3 s,
    the slowest answer in seconds)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    t = TransportConfig(mode="client", connect=[ep])
    stop = threading.Event()
    with session(TransportConfig(mode="router", listen=[ep])) as _router, session(t) as learner, \
            session(t) as replay, session(t) as server, session(t) as asker:
        try:
            with hung_subscriber(ep) as hung:
                weights = WEIGHTS_PUBLISHERS[weights_publisher](learner, "t/weights")
                acks = reliable_publisher(replay, "t/acks")
                queryable = server.declare_queryable("t/svc", lambda q: q.reply("t/svc", bytes(300_000)))

                def flood(pub, payload: bytes, every_s: float) -> None:
                    while not stop.is_set():
                        pub.put(payload)
                        stop.wait(every_s)

                threads = [threading.Thread(target=flood, args=(weights, bytes(1_000_000), 0.05), daemon=True),
                           threading.Thread(target=flood, args=(acks, bytes(40), 0.01), daemon=True)]
                for th in threads:
                    th.start()
                time.sleep(1.0)
                os.kill(hung.pid, signal.SIGSTOP)
                unanswered, slowest, deadline = 0, 0.0, time.monotonic() + hang_s
                while time.monotonic() < deadline:
                    t0 = time.monotonic()
                    unanswered += request(asker, "t/svc", None, 3.0) is None
                    slowest = max(slowest, time.monotonic() - t0)
                    time.sleep(0.02)
                queryable.undeclare()
        finally:
            stop.set()  # after the kill, which frees the puts it blocked
    return unanswered, slowest


def stalled_after_a_close_that_gave_up() -> int:
    """`stalled_subscriber_receives` (120 s links) `isolated`, from a process holding a session whose close gave
    up: its reliable puts queued to a stopped subscriber (tests/test_stall.py). Made in this process instead,
    after such a close, it got 179 of 300 in 132 s."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    _router = open_session(TransportConfig(mode="router", listen=[ep]))  # left open: the process ends by os._exit
    with hung_subscriber(ep) as hung:
        time.sleep(1.0)  # its subscription reaches the router (stopped before that, it would get nothing to block on)
        os.kill(hung.pid, signal.SIGSTOP)

        def flood(pub):
            with contextlib.suppress(Exception):  # the close ends the puts it left blocked
                for _ in range(200):
                    pub.put(bytes(1_000_000))

        for _ in range(3):  # the close gives up nearly always, not always (timing)
            sender = open_session(TransportConfig(mode="client", connect=[ep]))
            threading.Thread(target=flood, args=(reliable_publisher(sender, "t/weights"),), daemon=True).start()
            time.sleep(3)
            if not close_session(sender):
                break
        else:
            raise AssertionError("no close gave up in 3 attempts")
    return isolated("stalled_subscriber_receives", block_close_s=120.0)


if __name__ == "__main__":  # `isolated`'s process: one measurement, its result as JSON on stdout
    try:
        print(json.dumps(globals()[sys.argv[1]](**json.loads(sys.argv[2]))), flush=True)
    except BaseException:
        log.exception("%s failed", sys.argv[1])
        sys.stderr.flush()
        os._exit(1)
    sys.stderr.flush()
    os._exit(0)  # not a normal exit, which a session that did not close would hold
