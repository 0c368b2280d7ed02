"""What the deploy tests share: the repository's deploy files, a real Prometheus, promtool."""

from __future__ import annotations

import contextlib
import json
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Iterator

import yaml

from common.transport import free_port

ROOT = Path(__file__).resolve().parents[2]


def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def dashboard_exprs() -> list[str]:
    dash = json.loads((ROOT / "deploy" / "grafana" / "dashboards" / "sesa.json").read_text())
    return [t["expr"] for p in dash["panels"] for t in p.get("targets", [])]


def get_json(url: str, timeout: float = 5.0) -> dict:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return json.loads(r.read())


def get_text(url: str, timeout: float = 5.0) -> str:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.read().decode()


def promtool(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(["promtool", *args], input=stdin, capture_output=True, text=True, timeout=60)


class Prometheus:
    """The HTTP API of a running Prometheus."""

    def __init__(self, base: str):
        self.base = base

    def query(self, expr: str) -> list[dict]:
        out = get_json(f"{self.base}/api/v1/query?" + urllib.parse.urlencode({"query": expr}))
        assert out["status"] == "success", out
        return out["data"]["result"]

    def targets(self) -> list[dict]:
        return get_json(f"{self.base}/api/v1/targets?state=active")["data"]["activeTargets"]


@contextlib.contextmanager
def prometheus(config: Path, storage: Path) -> Iterator[Prometheus]:
    """A real Prometheus on 127.0.0.1 (a free port), its data in `storage`; stopped on exit."""
    port = free_port()
    log = open(storage.parent / "prometheus.log", "w")
    proc = subprocess.Popen(["prometheus", f"--config.file={config}", f"--storage.tsdb.path={storage}",
                             f"--web.listen-address=127.0.0.1:{port}"], stdout=log, stderr=subprocess.STDOUT)
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 30
        while True:
            try:
                get_text(f"{base}/-/ready", timeout=1)
                break
            except OSError:
                assert proc.poll() is None and time.monotonic() < deadline, \
                    (storage.parent / "prometheus.log").read_text()[-3000:]
                time.sleep(0.2)
        yield Prometheus(base)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        log.close()
