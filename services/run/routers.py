"""The run's Zenoh routers under Ray: one per node, off the driver.

Each node gets a router of its own: a Ray actor pinned to the node (its own process, with
`train.router_cpus` CPUs reserved), opened from the same settings as `sesa router`
(services/run/launcher.start_router). The head node's router (the driver's node) listens first; every
other node's router connects to it, and Zenoh's routers route between them. Each service connects to the
router of its own node (`node_config`), so a message between two services of one node stays on that
node, and a message for N subscribers on another node crosses the network once and fans out there (the
weights: the learner publishes once per version). The driver holds no Zenoh session: it talks to the
services through Ray only.

With access control (transport.weights_publishers / actor_publishers) the run keeps one router, the head
node's, for every service: a router judges a message by the user of the session it came in on, and Zenoh's
user/password authentication names only the connecting side of a link, so weights coming from the head's
router would reach a second router as from an unnamed session, denied (and a permissive second router
would let an actor's session publish weights to its own node).
"""

from __future__ import annotations

import dataclasses
import os

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
import zenoh

from common.config import Config, ConfigError, config_from_dict
from common.transport import free_port

ROUTER_START_S = 120.0  # a router's process is a Ray worker: its start can take long on a loaded machine
ANY_HOST = ("0.0.0.0", "[::]")


def router_name(run: str, node: str) -> str:
    """The Ray actor name of node `node`'s router (services look theirs up by it)."""
    return f"{run}-router-{node}"


class RouterActor:
    """One node's router: listens on `listen`, linked to the routers of `connect` (the head's), until its
    process ends. Its transport events say who is connected: clients (the services) and linked routers."""

    def __init__(self, cfg: dict, listen: str, connect: list[str], advertise: str):
        from services.run.launcher import start_router

        cfg = config_from_dict(cfg)
        self._endpoint = advertise
        self.clients_seen: set[str] = set()
        self.links_closed: list[str] = []
        self.session, _ = start_router(dataclasses.replace(cfg, train=dataclasses.replace(
            cfg.train, router_listen=listen)), connect)
        self._events = self.session.info.declare_transport_events_listener(self._on_event, history=True)

    def _on_event(self, event) -> None:
        t = event.transport
        if event.kind == zenoh.SampleKind.DELETE:
            self.links_closed.append(f"{t.whatami} {t.zid}")
        elif str(t.whatami) == "client":
            self.clients_seen.add(str(t.zid))

    def endpoint(self) -> str:
        return self._endpoint

    def stats(self) -> dict:
        transports = list(self.session.info.transports())
        return {"endpoint": self._endpoint, "zid": str(self.session.info.zid()), "pid": os.getpid(),
                "node": ray.get_runtime_context().get_node_id(),
                "clients": sorted(str(t.zid) for t in transports if str(t.whatami) == "client"),
                "clients_seen": sorted(self.clients_seen), "links_closed": list(self.links_closed),
                "routers": sorted(str(z) for z in self.session.info.routers_zid())}

    def pid(self) -> int:
        return os.getpid()

    def __repr__(self) -> str:
        return "router"


class Routers:
    """The driver's handles on the run's routers, by node id; `head`: the driver's node."""

    def __init__(self, handles: dict[str, ray.actor.ActorHandle], head: str):
        self.handles, self.head = handles, head

    def stats(self) -> dict[str, dict]:
        """Each node's router's stats, by node id (a router restarting is waited for)."""
        return dict(zip(self.handles, ray.get([h.stats.remote() for h in self.handles.values()])))


def _listen_host(cfg: Config, node_ip: str) -> str:
    """Where a node's router listens: the node's own address (what Ray reaches it on; 127.0.0.1 on a
    loopback node), or every interface with train.router_listen=<proto>/0.0.0.0:PORT."""
    host = cfg.train.router_listen.split("/", 1)[1].rsplit(":", 1)[0]
    return host if host in ANY_HOST else node_ip


def start_routers(cfg: Config) -> tuple[Routers, Config]:
    """A router on every alive node of the cluster (only the head's under access control), linked to
    the head's; returns them and the config whose transport reaches the head's router (for services on
    a node that has none, e.g. one that joined later)."""
    from common.config import to_dict
    from services.run.ray_actors import remote

    proto, port = cfg.train.router_listen.split("/", 1)[0], int(cfg.train.router_listen.rsplit(":", 1)[1])
    head = ray.get_runtime_context().get_node_id()
    nodes = {n["NodeID"]: n for n in ray.nodes() if n["Alive"]}
    if cfg.transport.weights_publishers or cfg.transport.actor_publishers:
        nodes = {head: nodes[head]}  # one router: see the module's docstring
    order = [head, *sorted(set(nodes) - {head})]  # the head's listens before the others connect to it
    if port and len({nodes[n]["NodeManagerAddress"] for n in order}) < len(order):
        raise ConfigError(f"train.router_listen={cfg.train.router_listen}: {len(order)} Ray nodes share an "
                          "address, so their routers cannot share a port: give port 0 (a free one each)")
    d, handles, endpoints = to_dict(cfg), {}, {}
    for node in order:
        pinned = NodeAffinitySchedulingStrategy(node, soft=False)
        ip = nodes[node]["NodeManagerAddress"]
        host = _listen_host(cfg, ip)
        # A free port picked on the node itself; a restarted router listens on the same one.
        node_port = port or ray.get(ray.remote(num_cpus=0)(free_port).options(scheduling_strategy=pinned)
                                    .remote(host if host not in ANY_HOST else ip), timeout=ROUTER_START_S)
        endpoints[node] = f"{proto}/{ip}:{node_port}"
        cpus = min(cfg.train.router_cpus, nodes[node]["Resources"].get("CPU", 0))  # --num-cpus=0 heads have none
        handles[node] = remote(RouterActor, "router", cfg.run.name, name=router_name(cfg.run.name, node),
                               num_cpus=cpus, scheduling_strategy=pinned, max_restarts=-1, max_task_retries=-1
                               ).remote(d, f"{proto}/{host}:{node_port}",
                                        [] if node == head else [endpoints[head]], endpoints[node])
        ray.get(handles[node].endpoint.remote(), timeout=ROUTER_START_S)  # listening
    client = dataclasses.replace(cfg.transport, mode="client", connect=[endpoints[head]], listen=[])
    return Routers(handles, head), dataclasses.replace(cfg, transport=client)


def node_config(cfg: Config) -> Config:
    """`cfg` with the transport of this node's router (under a run's Ray job), or as it is where this
    node has none: the head's router, which `start_routers` put in it."""
    try:
        router = ray.get_actor(router_name(cfg.run.name, ray.get_runtime_context().get_node_id()))
    except ValueError:
        return cfg
    endpoint = ray.get(router.endpoint.remote(), timeout=ROUTER_START_S)  # one Ray is restarting: once back
    return dataclasses.replace(cfg, transport=dataclasses.replace(cfg.transport, connect=[endpoint]))

