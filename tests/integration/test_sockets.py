"""A default embedded run (`sesa train`, model depth so the depth server runs too) listens only on
loopback: every TCP listener and every bound UDP socket of every process of the run, Ray's
GCS, raylet and workers included, is on 127.0.0.1 (or ::1 / ::ffff:127.0.0.1)."""

import ipaddress
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from common.config import load_config
from common.metrics import target_file_name
from services.actor.process import actor_id
from tests.processes import session_pids, stop_session

ROOT = Path(__file__).resolve().parents[2]
TINY = load_config("tiny")
TARGETS = [target_file_name(TINY.run.name, s, TINY.run.name) for s in ("replay", "learner", "depth", "evaluator")] + \
    [target_file_name(TINY.run.name, "actor", actor_id(i)) for i in range(TINY.actor.actors)]


def _address(hex_addr: str) -> str:
    raw = bytes.fromhex(hex_addr)
    # /proc/net/* writes each 32-bit word in host (little-endian) order
    raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return socket.inet_ntop(socket.AF_INET if len(raw) == 4 else socket.AF_INET6, raw)


def sockets_of(pids: list[int]) -> list[tuple[str, str, int, int]]:
    """(protocol, address, port, pid) of every TCP listener and bound UDP socket the processes hold."""
    owner: dict[str, int] = {}
    for pid in pids:
        try:
            for fd in os.scandir(f"/proc/{pid}/fd"):
                link = os.readlink(fd.path)
                if link.startswith("socket:["):
                    owner[link[8:-1]] = pid
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            pass  # a process that ended meanwhile
    found = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
            f = line.split()
            local, state, inode = f[1], f[3], f[9]
            if inode in owner and (proto.startswith("udp") or state == "0A"):  # 0A: LISTEN
                addr, port = local.rsplit(":", 1)
                found.append((proto, _address(addr), int(port, 16), owner[inode]))
    return found


def _loopback(addr: str) -> bool:
    ip = ipaddress.ip_address(addr)
    return ip.is_loopback or (ip.version == 6 and ip.ipv4_mapped is not None and ip.ipv4_mapped.is_loopback)


def test_a_default_embedded_run_listens_only_on_loopback(tmp_path):
    targets = tmp_path / "run" / "prometheus"  # where `sesa train` has each process write its target
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "train", "--preset", "tiny", f"run.dir={tmp_path / 'run'}",
         f"replay.expert_dir={tmp_path / 'expert'}", "sim.depth_source=model", "train.total_env_steps=0",
         "train.max_minutes=5"],
        cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 180
        while not all((targets / name).exists() for name in TARGETS):  # every process serving
            assert proc.poll() is None, proc.stderr.read().decode()[-3000:]
            assert time.monotonic() < deadline, "the run's services did not all start"
            time.sleep(0.5)
        # Targets first: a process writes its file once it listens, so every port read here is listening
        # at the scan below (read after it, a file written meanwhile would name a port the scan missed).
        metrics_ports = {int(t["targets"][0].rsplit(":", 1)[1])
                         for p in targets.glob("*.json") for t in json.loads(p.read_text())}
        found = sockets_of(session_pids(proc.pid))
        names = {pid: Path(f"/proc/{pid}/comm").read_text().strip() for *_, pid in found}
    finally:
        stop_session(proc.pid)
    outside = [(proto, addr, port, names[pid]) for proto, addr, port, pid in found if not _loopback(addr)]
    assert not outside, f"listening beyond loopback: {outside}"
    # The listing sees the run's real listeners: every /metrics endpoint, and Ray's and Zenoh's.
    listening = {port for proto, _, port, _ in found if proto.startswith("tcp")}
    assert metrics_ports <= listening
    assert len(listening) > len(metrics_ports) + 2  # plus the router, Ray's GCS, raylet, workers
