"""docker compose cannot run here (no engine): check what it would run, by construction."""

import re
from pathlib import Path

import yaml

from common.config import load_config
from services.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def compose():
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_every_service_command_parses_and_its_config_loads():
    services = compose()["services"]
    assert services
    for name, svc in services.items():
        cmd = svc["command"]
        if cmd[0] == "sesa":
            args = build_parser().parse_args(cmd[1:])
            load_config(args.preset, args.overrides)
        else:
            assert cmd[:2] == ["python", "-m"] and (ROOT / cmd[2].replace(".", "/")).exists(), name


def test_host_ports_bind_loopback_only():
    for name, svc in compose()["services"].items():
        for port in svc.get("ports", []):
            assert str(port).startswith("127.0.0.1:"), (name, port)


def test_image_is_pinned_and_runs_as_a_user():
    text = (ROOT / "deploy" / "Dockerfile").read_text()
    base = re.search(r"^FROM (\S+)", text, re.M).group(1)
    assert ":" in base and not base.endswith(":latest")
    users = re.findall(r"^USER (\S+)", text, re.M)
    assert users and users[-1] not in ("root", "0")
    for src in re.findall(r"^COPY (\S+) ", text, re.M):
        assert (ROOT / src).exists(), src
