"""A receiver that stalls behind a router: what Zenoh's link timeout (`wait_before_close`) does to it.

These measure what Zenoh does in seconds, which a machine that stops running the test for seconds changes:
`unstalled` repeats a measurement the machine stalled during."""

from __future__ import annotations

import contextlib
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
from common.transport import close_session, free_port, in_order, open_session, reliable_publisher, request

log = logging.getLogger(__name__)


def _pressure_full_s() -> float:
    """Seconds since boot in which every task waited on memory or on the disk (Linux PSI; 0 where absent)."""
    total = 0.0
    for kind in ("memory", "io"):
        try:
            line = Path(f"/proc/pressure/{kind}").read_text().splitlines()[1]
        except (OSError, IndexError):
            continue
        total += int(line.rsplit("total=", 1)[1]) / 1e6
    return total


class MachineWatch:
    """How long the machine stopped running this process while the block ran: the longest gap between a
    thread's 50 ms ticks (a paused VM or a starved process: on resume the clock has jumped and every Zenoh
    lease that ran out closes its link, losing what was queued, reproduced by SIGSTOP/SIGCONT on the test
    process), plus the seconds every task waited on memory or disk (/proc/pressure: code paged back in)."""

    def __init__(self, tick_s: float = 0.05):
        self.tick_s, self.longest_gap_s, self.pressure_s = tick_s, 0.0, 0.0
        self._stop = threading.Event()

    def _watch(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.tick_s):
            now = time.monotonic()
            self.longest_gap_s = max(self.longest_gap_s, now - last - self.tick_s)
            last = now

    def __enter__(self) -> "MachineWatch":
        self._pressure0 = _pressure_full_s()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.pressure_s = _pressure_full_s() - self._pressure0

    @property
    def stall_s(self) -> float:
        return self.longest_gap_s + self.pressure_s


def unstalled(measure, *args, tries: int = 3, max_stall_s: float = 1.0, **kwargs):
    """`measure(*args, **kwargs)`, repeated where the machine stalled `max_stall_s` or more during it (a
    stall is not what these measure); fails, saying so, where it stalled in every one of `tries`."""
    stalls = []
    for _ in range(tries):
        with MachineWatch() as watch:
            result = measure(*args, **kwargs)
        if watch.stall_s < max_stall_s:
            return result
        stalls.append(f"{watch.longest_gap_s:.1f} s unscheduled + {watch.pressure_s:.1f} s on memory/disk "
                      f"(result {result!r})")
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


def flows_while_a_subscriber_hangs(weights_publisher, hang_s: float = 12.0) -> tuple[int, float]:
    """A subscriber process of a weights-like stream (1 MB puts, 20 a second, from `weights_publisher`)
    and of a trickle of acks (reliable blocking) is stopped with SIGSTOP for `hang_s`; meanwhile two
    other sessions on the same router query each other. Returns (queries unanswered within 3 s, the
    slowest answer in seconds)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    t = TransportConfig(mode="client", connect=[ep])
    stop = threading.Event()
    with session(TransportConfig(mode="router", listen=[ep])) as _router, session(t) as learner, \
            session(t) as replay, session(t) as server, session(t) as asker:
        hung = subprocess.Popen([sys.executable, "-c", HUNG_SUBSCRIBER, ep], stdout=subprocess.PIPE, text=True,
                                cwd=Path(__file__).resolve().parents[1])
        try:
            assert hung.stdout.readline().strip() == "ready"
            weights, acks = weights_publisher(learner, "t/weights"), reliable_publisher(replay, "t/acks")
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
            hung.kill()  # SIGKILL ends a stopped process too
            hung.wait()
            stop.set()
    return unanswered, slowest
