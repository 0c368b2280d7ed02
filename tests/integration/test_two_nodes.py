"""The same run on a two-node Ray cluster on 127.0.0.1, with the actors on the second node."""

import subprocess
import sys

import pytest

from services.launcher import prepare, train

RAY = [sys.executable, "-m", "ray.scripts.scripts"]


@pytest.fixture
def two_node_cluster(tmp_path):
    from common.transport import free_port

    port = free_port()
    env_args = ["--node-ip-address=127.0.0.1", "--disable-usage-stats"]
    subprocess.run(RAY + ["start", "--head", f"--port={port}", "--num-cpus=3", "--include-dashboard=false",
                          "--resources={\"head\": 1}", *env_args], check=True, capture_output=True)
    try:
        subprocess.run(RAY + ["start", f"--address=127.0.0.1:{port}", "--num-cpus=2",
                              "--resources={\"rollout\": 10}", *env_args], check=True, capture_output=True)
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run(RAY + ["stop", "--force"], capture_output=True)


def test_run_on_two_nodes_with_actors_on_the_second(two_node_cluster, tmp_path):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}",
                           f"train.ray_address={two_node_cluster}", "actor.resource=rollout"], resume=None)
    out = train(cfg)
    assert out["rows_sent"] == out["rows_stored"] > 0 and out["replay_gaps"] == 0
    assert out["updates"] > 0 and out["last_eval"]["weight_version"] >= 0
    assert len(set(out["actor_nodes"])) == 1 and out["actor_nodes"][0] != out["driver_node"]
