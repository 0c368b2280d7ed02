"""`ray job submit` exactly as docs/deploy/ray.md says, against a local Ray head on 127.0.0.1.

The head runs in a session of its own and is stopped by signalling that session (only the
processes this test started): `ray stop` would stop every Ray process on the machine.
"""

import json
import os
import re
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from common.transport import free_port
from services.run.launcher import RAY_START_TIMEOUT, RAY_START_TRIES
from tests.deploy.helpers import ROOT, compose
from tests.integration.routers import assert_router_per_node
from tests.processes import stop_session

BIN = Path(sys.executable).parent


def docs_submit_command() -> list[str]:
    """The `ray job submit ...` command of the Ray page (docs/deploy/ray.md), continuation lines joined."""
    text = (ROOT / "docs" / "deploy" / "ray.md").read_text().replace("\\\n", " ")
    lines = [ln for ln in text.splitlines() if ln.strip().startswith("ray job submit")]
    assert len(lines) == 1, lines
    return shlex.split(lines[0].split("#")[0])


@pytest.fixture
def ray_head():
    temp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # short: Ray's socket paths live under it
    # Loopback for every Ray process: without this Ray trades 127.0.0.1 for the host's address.
    # Token authentication stays on (Ray's default), with a token of this test's own.
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "PATH": f"{BIN}:{os.environ['PATH']}",
           "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    dashboard = free_port()
    ports = {"--port": free_port(), "--dashboard-port": dashboard, "--ray-client-server-port": free_port(),
             "--dashboard-agent-listen-port": free_port(), "--metrics-export-port": free_port()}
    start = [str(BIN / "ray"), "start", "--head", "--node-ip-address=127.0.0.1", "--dashboard-host=127.0.0.1",
             *(f"{k}={v}" for k, v in ports.items()), f"--temp-dir={temp}", "--num-cpus=5", "--disable-usage-stats",
             "--log-style=record", "--log-color=false"]
    try:
        # Ray gives the head's node a fixed 30 s to register, which a loaded machine can overrun (as
        # services/run/launcher.init_ray, tried again after what the failed start left is ended)
        for attempt in range(RAY_START_TRIES):
            head = subprocess.Popen(start, env=env, start_new_session=True, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
            out, _ = head.communicate(timeout=120)
            if head.returncode == 0 or RAY_START_TIMEOUT not in out or attempt == RAY_START_TRIES - 1:
                break
            stop_session(head.pid)
        assert head.returncode == 0, out[-3000:]
        assert "Local node IP: 127.0.0.1" in out, out[-3000:]  # the head is on loopback
        yield f"http://127.0.0.1:{dashboard}", env
    finally:
        stop_session(head.pid)
        shutil.rmtree(temp, ignore_errors=True)


def test_ray_job_submit_as_the_readme_says_trains(ray_head, tmp_path):
    address, env = ray_head
    cmd = docs_submit_command()
    sep = cmd.index("--")
    assert cmd[sep + 1:sep + 5] == ["python", "-m", "services.cli", "train"]
    submit = cmd[:sep + 1]
    submit[submit.index("--address") + 1] = address
    job = ["python", "-m", "services.cli", "train", "--preset", "tiny", f"run.dir={tmp_path}",
           f"replay.expert_dir={tmp_path / 'expert'}", "train.total_env_steps=300",
           "replay.shards=2"]  # two replay Ray actors with a CPU each on the cluster (docs/REPLAY.md#shards)
    done = subprocess.run([str(BIN / "ray"), *submit[1:], *job], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=400)
    out = done.stdout + done.stderr
    assert done.returncode == 0 and re.search(r"Job '\S+' succeeded", out), out[-5000:]
    summary = [json.loads(ln) for ln in done.stdout.splitlines() if ln.startswith("{") and '"updates"' in ln]
    assert summary, out[-5000:]
    s = summary[-1]
    assert s["updates"] > 0 and s["rows_stored"] == s["rows_sent"] > 0 and s["replay_gaps"] == 0
    assert_router_per_node(s, nodes=1)  # the head's router in a process of its own, not the job's driver
    run = tmp_path / "tiny"
    assert list((run / "learner").glob("ckpt-*.sesa"))
    assert all(list((run / "replay" / f"shard-{i}").glob("snapshot-*.json")) for i in (0, 1))


def test_cluster_example_is_a_valid_ray_cluster_config():
    import yaml
    from ray.autoscaler._private.util import prepare_config, validate_config

    cfg = yaml.safe_load((ROOT / "deploy" / "ray" / "cluster.yaml").read_text())
    validate_config(prepare_config(cfg))  # the schema `ray up` checks, after its defaults are filled in
    assert any("rollout" in c for c in cfg["worker_start_ray_commands"])  # what actor.resource=rollout needs
    # An unqualified tag is a local image: pulling it would ask Docker Hub for someone else's (or none).
    image = cfg["docker"]["image"]
    assert cfg["docker"]["pull_before_run"] is ("/" in image and "." in image.split("/")[0]), image
    assert image == compose()["services"]["learner"]["image"]  # the image compose builds
    assert re.search(r"apt-get install [^\n]*\brsync\b", (ROOT / "deploy" / "Dockerfile").read_text())  # `ray up`
    env = yaml.safe_load((ROOT / "deploy" / "ray" / "runtime_env.yaml").read_text())
    assert {".venv", "runs", "data"} <= set(env["excludes"])
