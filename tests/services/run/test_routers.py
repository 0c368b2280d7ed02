"""Weights cross the network once per node: the learner publishes once per version, and the routers fan out.

Two routers as a run has them on two nodes (services/run/launcher.start_router, the second linked to the
first through a TCP proxy that counts the bytes from the head's side), the real WeightPublisher on the head's
router and N real WeightsListeners on the other's. Against it, one router for everyone: the far listeners'
sessions each cross the same proxy, and each version crosses it N times (so the count can fail)."""

import dataclasses
import socket
import threading
import time

import pytest

from common.config import Config, load_config
from common.spec import make_spec
from common.transport import Keys, close_session, free_port, open_session
from common.wire import make_schemas
from services.actor.weights import WeightsListener
from services.learner.sac import make_learner_state
from services.learner.service import WeightPublisher
from services.run.launcher import start_router
from services.run.routers import _listen_host

N, VERSIONS = 3, 5


class CountingProxy:
    """A TCP relay to `port` on 127.0.0.1 that counts the bytes flowing back (from `port`'s side)."""

    def __init__(self, port: int):
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port, self.target, self.back = self.server.getsockname()[1], port, 0
        self.lock, self.socks = threading.Lock(), [self.server]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                near, _ = self.server.accept()
            except OSError:
                return  # closed
            far = socket.create_connection(("127.0.0.1", self.target))
            self.socks += [near, far]
            threading.Thread(target=self._pipe, args=(near, far, False), daemon=True).start()
            threading.Thread(target=self._pipe, args=(far, near, True), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket, counted: bool) -> None:
        try:
            while data := src.recv(1 << 16):
                if counted:
                    with self.lock:
                        self.back += len(data)
                dst.sendall(data)
        except OSError:
            pass

    def close(self) -> None:
        for s in self.socks:
            s.close()


class CountingPut:
    """A publisher that counts its puts."""

    def __init__(self, pub):
        self.pub, self.puts = pub, 0

    def put(self, payload: bytes) -> None:
        self.puts += 1
        self.pub.put(payload)


def _router(cfg: Config, port: int, connect=()):
    return start_router(dataclasses.replace(cfg, train=dataclasses.replace(
        cfg.train, router_listen=f"tcp/127.0.0.1:{port}")), connect)


@pytest.mark.parametrize("layout, copies", [("router per node", 1), ("one router", N)])
def test_a_version_crosses_to_the_far_node_once_and_fans_out_there(layout, copies):
    cfg = load_config("tiny", ["run.name=fan"])
    spec, keys = make_spec(cfg.sim), Keys("fan")
    state = make_learner_state(spec, cfg.learner, seed=0)
    head_port, far_port = free_port(), free_port()
    head, head_client = _router(cfg, head_port)
    proxy = CountingProxy(head_port)
    through = f"tcp/127.0.0.1:{proxy.port}"  # the network between the nodes
    far = _router(cfg, far_port, [through])[0] if layout == "router per node" else None
    learner = open_session(head_client)
    far_ep = f"tcp/127.0.0.1:{far_port}" if far is not None else through
    actors = [open_session(dataclasses.replace(head_client, connect=[far_ep])) for _ in range(N)]
    publisher = WeightPublisher(learner, make_schemas(spec), keys, cfg.learner.variant, None)
    publisher.pubs = [(CountingPut(fast), final, avg) for fast, final, avg in publisher.pubs]
    policies = [make_learner_state(spec, cfg.learner, seed=1).nets.policy for _ in actors]
    listeners = [WeightsListener(s, keys, spec, p, cfg.learner.variant, cfg.transport.max_message_bytes)
                 for s, p in zip(actors, policies)]
    try:
        deadline = time.monotonic() + 60
        while min(x.latest_version for x in listeners) < 0:  # until every subscription is routed
            assert time.monotonic() < deadline, "the listeners never heard the learner"
            publisher.publish(state)
            time.sleep(0.2)
        size, before, puts = len(publisher._message(state, False)), proxy.back, publisher.pubs[0][0].puts
        for version in range(1, VERSIONS + 1):
            state.step = version
            publisher.publish(state)
            deadline = time.monotonic() + 30
            while min(x.latest_version for x in listeners) < version:  # each listener has it: next one
                assert time.monotonic() < deadline, f"version {version} did not reach every listener"
                time.sleep(0.01)
        time.sleep(0.5)  # nothing more on its way
        assert publisher.pubs[0][0].puts - puts == VERSIONS  # the learner: one put per version
        crossed = (proxy.back - before) / (VERSIONS * size)  # weights messages' worth of bytes per version
        assert round(crossed) == copies and crossed < copies + 0.1, (layout, crossed)
    finally:
        for x in listeners:
            x.close()
        for s in [*actors, learner, *([far] if far else []), head]:
            close_session(s)
        proxy.close()


def test_a_node_router_listens_on_its_node_address_or_every_interface():
    cfg = load_config("tiny")
    assert _listen_host(cfg, "10.0.0.7") == "10.0.0.7"  # the default's loopback host: the node's own address
    anywhere = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, router_listen="tcp/0.0.0.0:7447"))
    assert _listen_host(anywhere, "10.0.0.7") == "0.0.0.0"
