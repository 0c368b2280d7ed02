"""What a run's summary (services/run/launcher.finish) must show of its routers: one per Ray node, each
its own process (not the driver), linked to the head's, and every actor on the router of its own node."""


def assert_router_per_node(out: dict, nodes: int) -> None:
    routers = out["routers"]  # node id -> that node's router's stats, taken while every service was up
    assert len(routers) == nodes and all(r["node"] == n for n, r in routers.items()), routers
    pids = [r["pid"] for r in routers.values()]
    assert out["driver_pid"] not in pids and len(set(pids)) == nodes, (out["driver_pid"], pids)
    head = routers[out["driver_node"]]
    for node, r in routers.items():  # linked: the head's router with each other's, both ways
        if node != out["driver_node"]:
            assert r["routers"] == [head["zid"]] and r["zid"] in head["routers"], routers
    assert len(head["routers"]) == nodes - 1, routers
    for node, router in zip(out["actor_nodes"], out["actor_routers"]):  # each actor on its node's router
        assert router == routers[node]["zid"], (node, router, routers)
        assert routers[node]["clients_seen"], routers  # a client of it
