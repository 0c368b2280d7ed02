"""The same run on a two-node Ray cluster on 127.0.0.1, with the actors on the second node: a router on
each node, the actors on the second node's, and two replay shards (one a CPU)."""

import pytest

from services.run.launcher import prepare, train
from tests.integration.routers import assert_router_per_node


@pytest.fixture
def two_node_cluster(monkeypatch):
    import ray
    from ray.cluster_utils import Cluster

    # Loopback for every Ray process: without this Ray trades 127.0.0.1 for the host's address (and
    # `ray start` refuses a second node then, so the nodes are started in-process by Cluster).
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    monkeypatch.setattr(ray._private.ray_constants, "ENABLE_RAY_CLUSTER", False)
    cluster = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 6, "resources": {"head": 1}, "node_ip_address": "127.0.0.1", "include_dashboard": False})
    # each node's router holds a CPU (train.router_cpus), as each replay shard and rollout actor (actor.resource)
    # do: node 2 fits both actors wherever Ray puts the shards
    cluster.add_node(num_cpus=5, resources={"rollout": 10}, node_ip_address="127.0.0.1")
    try:
        yield cluster.address
    finally:
        cluster.shutdown()


def test_run_on_two_nodes_with_actors_on_the_second(two_node_cluster, tmp_path):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}",
                           f"train.ray_address={two_node_cluster}", "actor.resource=rollout", "replay.shards=2"],
                  resume=None)
    out = train(cfg)
    assert out["rows_sent"] == out["rows_stored"] > 0 and out["replay_gaps"] == 0
    assert out["updates"] > 0 and out["last_eval"]["weight_version"] >= 0
    assert len(set(out["actor_nodes"])) == 1 and out["actor_nodes"][0] != out["driver_node"]
    assert_router_per_node(out, nodes=2)
    for shard in (0, 1):  # both shards served and snapshotted (actor-0 writes to shard 0, actor-1 to shard 1)
        assert list((tmp_path / "tiny" / "replay" / f"shard-{shard}").glob("snapshot-*.json")), shard
