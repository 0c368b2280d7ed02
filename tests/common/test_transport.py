import json
import logging
import threading
import time

import pytest
import zenoh

from common.config import ConfigError, TransportConfig
from common.transport import (Keys, close_session, free_port, make_zenoh_config, open_session, reliable_publisher,
                              request)
from tests.stall import isolated, unstalled


def test_safe_defaults():
    conf = json.loads(make_zenoh_config(TransportConfig()).get_json("scouting"))
    assert conf["multicast"]["enabled"] is False and conf["gossip"]["enabled"] is False


def test_only_replies_use_shared_memory():
    # Zenoh's same-host shared-memory pool can drop a message whose buffer is reclaimed before a
    # stalled receiver reads it (`sesa bench stall`): puts and queries go by socket, replies (whose
    # asker times out and asks again) keep the pool's speed.
    shm = json.loads(make_zenoh_config(TransportConfig()).get_json("transport/shared_memory"))
    assert shm["transport_optimization"]["messages"] == ["reply"]


def test_endpoints_must_be_explicit():
    with pytest.raises(ConfigError, match="explicit"):
        make_zenoh_config(TransportConfig(connect=["127.0.0.1:7447"]))


def test_keys_stay_under_the_run_prefix():
    k = Keys("run1")
    assert k.transitions("a0") == "sesa/run1/replay/insert/a0"
    assert all(x.startswith("sesa/run1/") for x in (k.sample, k.priorities, k.depth, k.weights, k.acks()))
    with pytest.raises(ConfigError):
        Keys("a/b")


def test_reliable_pub_sub_and_query_over_loopback():
    ep = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys("t")
    got, done = [], threading.Event()
    with open_session(TransportConfig(mode="router", listen=[ep])), \
            open_session(TransportConfig(mode="client", connect=[ep])) as a, \
            open_session(TransportConfig(mode="client", connect=[ep])) as b:
        def on_sample(s):
            got.append(s.payload.to_bytes())
            if len(got) == 200:
                done.set()
        sub = b.declare_subscriber(keys.transitions("*"), on_sample)
        qbl = b.declare_queryable(keys.sample, lambda q: q.reply(q.key_expr, b"batch:" + q.payload.to_bytes()))
        time.sleep(0.3)
        pub = reliable_publisher(a, keys.transitions("a0"))
        for i in range(200):
            pub.put(i.to_bytes(4, "little"))
        assert done.wait(5.0)
        assert [int.from_bytes(x, "little") for x in got] == list(range(200))  # in order, none lost
        replies = list(a.get(keys.sample, payload=b"8", timeout=2.0))
        assert [r.ok.payload.to_bytes() for r in replies] == [b"batch:8"]
        sub.undeclare()
        qbl.undeclare()


def test_a_request_waits_for_a_responder_that_is_not_up_yet():
    # Zenoh ends a query nobody has declared for at once, with no reply, also in the moments after
    # a responder comes back in a new session (eclipse-zenoh/zenoh#2767: the CI failure of the
    # depth bench's first stats query after its server restarted). `request` asks again until its
    # timeout is spent, so a responder that appears within it answers.
    ep = f"tcp/127.0.0.1:{free_port()}"
    t = TransportConfig(mode="client", connect=[ep])
    with open_session(TransportConfig(mode="router", listen=[ep])), open_session(t) as asker:
        assert request(asker, "t/late", b"?", 0.3) is None  # nobody up: None, after the timeout
        for round_ in range(3):  # each round a new responder session, as a restarted server
            with open_session(t) as responder:
                up = threading.Timer(0.3, lambda: responder.declare_queryable(
                    "t/late", lambda q: q.reply(q.key_expr, b"round %d" % round_)))
                up.start()
                try:
                    assert request(asker, "t/late", b"?", 10.0) == b"round %d" % round_
                finally:
                    up.join()


def test_a_hung_weights_subscriber_holds_up_no_other_flow():
    # Blocking weights to a stopped process fill the router's queue to it and hold the router's
    # forwarding (every flow through it) for transport.block_close_s: queries between two other
    # sessions go unanswered. The learner's latest-value publisher drops what the stopped one cannot take.
    unanswered, _ = isolated("flows_while_a_subscriber_hangs", weights_publisher="reliable", hang_s=8.0)
    assert unanswered > 0
    unanswered, slowest = unstalled(isolated, "flows_while_a_subscriber_hangs", weights_publisher="latest_value")
    assert unanswered == 0 and slowest < 2.0, (unanswered, slowest)


def test_a_stalled_receiver_loses_nothing_to_a_closed_link():
    # Zenoh closes a link whose blocking send waited block_close_s: shown with 1 s against a 2.5 s stall
    assert isolated("stalled_subscriber_receives", block_close_s=1.0) < 300
    assert unstalled(isolated, "stalled_subscriber_receives", block_close_s=TransportConfig().block_close_s) == 300


def test_a_close_zenoh_gives_up_on_is_logged_not_raised(caplog):
    # Zenoh raises where a close outlasts its 10 s of flushing; a service on its way out logs it and goes on
    class DoesNotClose:
        def close(self):
            raise zenoh.ZError("close operation timed out!")

    with caplog.at_level(logging.WARNING, logger="common.transport"):
        assert close_session(DoesNotClose()) is False
    assert "did not close in time (close operation timed out!)" in caplog.text
    session = open_session(TransportConfig(mode="router", listen=[f"tcp/127.0.0.1:{free_port()}"]))
    assert close_session(session) and session.is_closed()
