"""A receiver that stalls behind a router: what Zenoh's link timeout (`wait_before_close`) does to it."""

from __future__ import annotations

import contextlib
import time

from common.config import TransportConfig
from common.transport import free_port, in_order, open_session, reliable_publisher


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

    router = contextlib.nullcontext() if router_ep else open_session(
        TransportConfig(mode="router", listen=[ep], block_close_s=block_close_s))
    with router, open_session(t) as slow, open_session(t) as sender:
        # on the receiving thread itself, where a stall holds up the link (behind the default callback
        # thread's queue it would not)
        sub = slow.declare_subscriber("t/stall", in_order(stall))
        time.sleep(0.3)
        pub = reliable_publisher(sender, "t/stall")
        for i in range(n):
            pub.put(i.to_bytes(4, "little") + bytes(200_000))
        deadline = time.monotonic() + stall_s + 5
        while len(got) < n and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(0.5)
        sub.undeclare()
    return len(got)
