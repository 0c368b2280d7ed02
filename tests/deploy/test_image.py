"""The project image on a real Docker engine (opt-in: `make image-test`, which sets SESA_IMAGE_TEST=1).

No image registry is reachable here, so the base is made locally (deploy/image/base.sh: debootstrap)
and handed to deploy/Dockerfile as its BASE build argument; torch's CPU wheel comes from a local index
(TORCH_INDEX), everything else from PyPI with the host's CA bundle as a build secret. Then service
containers run from the image as its non-root user, on named volumes, on an internal network of their
own (no published ports): collect-expert for a few episodes, then the router, replay, learner and an
actor for a minute; every row the actor published is stored. Figures go to $SESA_IMAGE_TEST_OUT.
"""

from __future__ import annotations

import functools
import http.server
import json
import os
import re
import secrets
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.deploy.helpers import ROOT, compose

pytestmark = pytest.mark.skipif(os.environ.get("SESA_IMAGE_TEST") != "1", reason="opt-in: make image-test")

DOCKER = os.environ.get("DOCKER", "docker")
BASE = "sesa-base:bookworm"
IMAGE = compose()["services"]["learner"]["image"]
CA_BUNDLE = "/etc/ssl/certs/ca-certificates.crt"
RUN_FOR_S = 60
# 2 cores: no depth service, one learner thread, one replay server (compose runs two shards)
SHORT = ["sim.depth_source=oracle", "learner.threads=1", "replay.shards=1"]


def docker(*args: str, timeout: float = 600, check: bool = True) -> subprocess.CompletedProcess:
    out = subprocess.run([DOCKER, *args], capture_output=True, text=True, timeout=timeout)
    assert not check or out.returncode == 0, (args, out.stdout[-3000:], out.stderr[-3000:])
    return out


def torch_index(folder: Path):
    """A local package index holding the torch wheel pip already has (served on 127.0.0.1)."""
    (folder / "torch").mkdir(parents=True)
    subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "-q", "-d", str(folder / "torch"),
                    "torch==2.13.0+cpu"], check=True, timeout=600)
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args) -> None:  # pip asks for every dependency here first: 404s, not news
            pass

    handler = functools.partial(Quiet, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def build(context: Path, torch_index_url: str) -> tuple[float, str]:
    """Build the project image from `context` with deploy/Dockerfile; (seconds, BuildKit's plain log)."""
    t0 = time.monotonic()
    out = docker("build", "--progress", "plain", "--network", "host", "--secret", f"id=ca,src={CA_BUNDLE}",
                 "--build-arg", f"BASE={BASE}", "--build-arg", f"TORCH_INDEX={torch_index_url}",
                 "-f", str(ROOT / "deploy" / "Dockerfile"), "-t", IMAGE, str(context), timeout=3600)
    return round(time.monotonic() - t0, 1), out.stdout + out.stderr


def cached_steps(log: str) -> dict[str, bool]:
    """Each RUN step of a BuildKit plain log -> whether it came from the cache."""
    steps = dict(re.findall(r"^#(\d+) \[[^\]]*\] RUN (.*)$", log, re.M))
    cached = set(re.findall(r"^#(\d+) CACHED$", log, re.M))
    return {cmd: sid in cached for sid, cmd in steps.items()}


def wait_healthy(container: str, name: str, timeout_s: float = 180) -> None:
    deadline = time.monotonic() + timeout_s
    while docker("exec", container, "sesa", "health", name, "--preset", "compose", check=False).returncode:
        state = docker("inspect", "-f", "{{.State.Running}}", container).stdout.strip()
        assert state == "true" and time.monotonic() < deadline, docker("logs", container, check=False).stderr[-3000:]
        time.sleep(2)


def test_the_image_builds_and_its_containers_store_every_row(tmp_path):
    figures: dict = {}
    subprocess.run([str(ROOT / "deploy" / "image" / "base.sh"), BASE], check=True, timeout=1800,
                   env={**os.environ, "DOCKER": DOCKER})
    index = torch_index(tmp_path / "index")
    url = f"http://127.0.0.1:{index.server_address[1]}/"
    context = tmp_path / "context"  # a copy of what the image copies, to edit below
    for src in (".dockerignore", "pyproject.toml", "README.md", "common", "services", "deploy/configs"):
        (context / src).parent.mkdir(parents=True, exist_ok=True)
        if (ROOT / src).is_dir():
            shutil.copytree(ROOT / src, context / src, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(ROOT / src, context / src)
    figures["build_s"], _ = build(context, url)
    # A code edit rebuilds the code layer only: the dependencies' layer comes from the cache.
    with open(context / "common" / "health.py", "a") as f:
        f.write("# an edit\n")
    figures["rebuild_after_a_code_edit_s"], log = build(context, url)
    steps = cached_steps(log)
    (deps,) = [c for c in steps if "requirements.txt" in c]
    (code,) = [c for c in steps if "-e ." in c]
    assert steps[deps] and not steps[code], steps
    index.shutdown()
    figures["image_bytes"] = int(docker("image", "inspect", "-f", "{{.Size}}", IMAGE).stdout)
    # The CA bundle was a secret: no layer holds it.
    assert docker("run", "--rm", IMAGE, "sh", "-c", "ls /run/secrets 2>/dev/null | wc -l").stdout.strip() == "0"

    tag = f"sesa-it-{secrets.token_hex(3)}"
    net, vols = tag, {v: f"{tag}-{v}" for v in ("expert-data", "snapshots", "checkpoints", "runs")}
    containers: list[str] = []

    def run(name: str, *cmd: str, volumes: dict[str, str], alias: str | None = None) -> str:
        c = f"{tag}-{name}"
        docker("run", "-d", "--init", "--name", c, "--network", net, *(["--network-alias", alias] if alias else []),
               *(a for src, dst in volumes.items() for a in ("-v", f"{vols[src]}:{dst}")), IMAGE, *cmd)
        containers.append(c)
        return c

    docker("network", "create", "--internal", net)  # the containers reach each other and nothing else
    try:
        t1 = time.monotonic()
        out = docker("run", "--rm", "--network", net, "-v", f"{vols['expert-data']}:/data", IMAGE, "sesa",
                     "collect-expert", "--preset", "compose", "expert.episodes=4", *SHORT)
        figures["collect_expert_s"] = round(time.monotonic() - t1, 1)
        router = run("zenoh", "sesa", "router", "--preset", "compose", volumes={}, alias="zenoh")
        wait_healthy(router, "router")
        replay = run("replay", "python", "-m", "services.replay", "--preset", "compose", *SHORT,
                     volumes={"expert-data": "/data", "snapshots": "/snapshots"})
        wait_healthy(replay, "replay")
        learner = run("learner", "python", "-m", "services.learner", "--preset", "compose", *SHORT,
                      volumes={"checkpoints": "/checkpoints", "runs": "/runs"})
        actor = run("actor-0", "python", "-m", "services.actor", "--index", "0", "--preset", "compose", *SHORT,
                    volumes={"runs": "/runs"})
        wait_healthy(learner, "learner")
        wait_healthy(actor, "actor-0")
        assert docker("exec", replay, "id", "-u").stdout.strip() == "10001"  # the image's user, not root
        time.sleep(RUN_FOR_S)

        stops = {}
        for c in (actor, learner, replay, router):  # as `docker compose down`: dependents first
            t2 = time.monotonic()
            if c == replay:
                before = json.loads(docker("exec", replay, "sesa", "health", "replay", "--preset", "compose").stdout)
            docker("stop", "-t", "120", c)
            stops[c.removeprefix(tag + "-")] = round(time.monotonic() - t2, 1)
            assert docker("inspect", "-f", "{{.State.ExitCode}}", c).stdout.strip() == "0", \
                docker("logs", c, check=False).stderr[-3000:]
        assert stops["zenoh"] < 10  # the init forwards SIGTERM: no 10 s wait for a kill
        final = [ln for ln in docker("logs", actor).stderr.splitlines() if "stopped: {" in ln]
        sent = json.loads(final[-1].split("stopped: ", 1)[1])
        # `docker compose up` again: the router and the replay come back from their volumes, holding every row
        # the actor published (chunks still queued when it stopped were stored as the replay stopped).
        docker("start", router)
        wait_healthy(router, "router")
        docker("start", replay)
        wait_healthy(replay, "replay")
        after = json.loads(docker("exec", replay, "sesa", "health", "replay", "--preset", "compose").stdout)
        figures.update(rows_published=sent["rows_sent"], rows_stored=int(after["agent_rows_total"]),
                       rows_stored_when_the_actor_stopped=int(before["agent_rows_total"]),
                       gaps=int(after["gaps"] + before["gaps"]), duplicates=int(after["duplicates"] + before["duplicates"]),
                       expert_rows=int(after["expert_rows"]), stop_s=stops)
        assert sent["rows_sent"] == after["agent_rows_total"] > 0 and figures["gaps"] == 0, figures
        for c in (replay, router):
            docker("stop", "-t", "120", c)
        # The volumes are the user's, and hold what the services wrote.
        ls = docker("run", "--rm", *(a for v in ("snapshots", "checkpoints") for a in ("-v", f"{vols[v]}:/{v}")),
                    IMAGE, "sh", "-c", "stat -c %u /snapshots /checkpoints && ls /snapshots /checkpoints").stdout
        assert ls.split()[:2] == ["10001", "10001"] and "snapshot-" in ls and "ckpt-" in ls, ls
    finally:
        for c in containers:
            docker("rm", "-f", c, check=False)
        docker("network", "rm", net, check=False)
        docker("volume", "rm", *vols.values(), check=False)
    figures["image_mb"] = round(figures["image_bytes"] / 1e6)
    if os.environ.get("SESA_IMAGE_TEST_OUT"):
        Path(os.environ["SESA_IMAGE_TEST_OUT"]).write_text(json.dumps(figures, indent=2) + "\n")
    print(json.dumps(figures))
