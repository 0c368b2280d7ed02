"""docker-compose.yml against the code. There is no Docker engine here, so: every check that
needs no container is made on the files (commands, config, ports, volumes, Prometheus and
Grafana wiring, image pins), and every project service's command is run locally, with its own
arguments, in its compose start order, on 127.0.0.1 (the compose hostnames and volumes mapped
to loopback and temporary folders by `key=value` overrides appended to its command)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from common.config import Config, TransportConfig, load_config, to_dict
from common.metrics import target_file_name
from common.service import service_parser
from common.transport import free_port, open_session
from services.actor.__main__ import build_parser as actor_parser
from services.cli import build_parser
from tests.deploy.helpers import ROOT, compose, get_text

METRICS_SERVICES = ("replay", "depth", "learner", "actor-0", "actor-1", "evaluator")  # long-running, our image


def project_services() -> dict:
    """The services that run the project image, by name."""
    return {n: s for n, s in compose()["services"].items() if s.get("image") == "sesa-sac:0.1.0"}


def command_args(cmd: list[str]):
    """The parsed arguments of a compose command, by the entry point's own parser."""
    if cmd[0] == "sesa":
        return build_parser().parse_args(cmd[1:])
    assert cmd[:2] == ["python", "-m"], cmd
    module = cmd[2]
    if module == "services.actor":
        return actor_parser().parse_args(cmd[3:])
    return service_parser(module.split(".")[1]).parse_args(cmd[3:])


def command_config(cmd: list[str], extra: list[str] = ()) -> Config:
    args = command_args(cmd)
    return load_config(args.preset, [*args.overrides, *extra])


def labels_of(cmd: list[str], cfg: Config) -> dict:
    """The run/service/instance labels the process puts on its series (common/metrics.py)."""
    module = cmd[2]
    if module == "services.actor":
        args = command_args(cmd)
        return {"run": cfg.run.name, "service": "evaluator", "instance": cfg.run.name} if args.role == "eval" else \
            {"run": cfg.run.name, "service": "actor", "instance": f"actor-{args.index}"}
    return {"run": cfg.run.name, "service": module.split(".")[1], "instance": cfg.run.name}


def paths_used(name: str, cmd: list[str], cfg: Config) -> list[str]:
    """The folders a service reads or writes, by what it is."""
    if cmd[0] == "sesa":
        return [cfg.expert.out]
    return {"services.replay": [cfg.replay.expert_dir, cfg.replay.snapshot_dir],
            "services.learner": [cfg.learner.checkpoint_dir],
            "services.depth": [],
            "services.actor": [cfg.run.dir]}[cmd[2]]


def mounts(svc: dict) -> dict[str, str]:
    """mount target -> volume (or host path) of a service."""
    out = {}
    for v in svc.get("volumes", []):
        src, target = v.split(":")[:2]
        out[target] = src
    return out


# ---- the file, checked against the code ---------------------------------------------------------

def test_every_service_command_exists_and_its_config_loads():
    services = compose()["services"]
    assert set(METRICS_SERVICES) | {"zenoh", "collect-expert", "prometheus", "grafana"} == set(services)
    for name, svc in project_services().items():
        cmd = svc["command"]
        if cmd[0] != "sesa":
            package = ROOT / cmd[2].replace(".", "/")
            assert (package / "__main__.py").exists(), name
        command_config(cmd)


def test_zenoh_router_is_the_pinned_official_image_without_scouting():
    zenoh = compose()["services"]["zenoh"]
    pin = re.search(r'"eclipse-zenoh==([\d.]+)"', (ROOT / "pyproject.toml").read_text()).group(1)
    assert zenoh["image"] == f"eclipse/zenoh:{pin}"
    cmd = zenoh["command"]
    assert "--no-multicast-scouting" in cmd and "scouting/gossip/enabled:false" in cmd
    listen = cmd[cmd.index("-l") + 1]
    port = int(listen.rsplit(":", 1)[1])
    assert listen == f"tcp/0.0.0.0:{port}" and "ports" not in zenoh  # reachable on the compose network only
    for name, svc in project_services().items():
        if name in METRICS_SERVICES:
            t = command_config(svc["command"]).transport
            assert (t.mode, t.connect) == ("client", [f"tcp/zenoh:{port}"]), name
            assert "zenoh" in svc["depends_on"], name


def test_prometheus_config_names_every_service_on_its_metrics_port():
    prom = yaml.safe_load((ROOT / "deploy" / "prometheus" / "compose.yml").read_text())
    (job,) = prom["scrape_configs"]
    assert job["honor_labels"] is True
    found = {tuple(sc["targets"]): sc["labels"] for sc in job["static_configs"]}
    want = {}
    for name in METRICS_SERVICES:
        cmd = compose()["services"][name]["command"]
        cfg = command_config(cmd)
        assert cfg.metrics.host == "0.0.0.0" and cfg.metrics.sd_dir == "", name
        want[(f"{name}:{cfg.metrics.port}",)] = labels_of(cmd, cfg)
    assert found == want


def test_ports_volumes_and_health_checks_match_what_the_services_read():
    services = compose()["services"]
    declared = set(compose()["volumes"])
    dockerfile = (ROOT / "deploy" / "Dockerfile").read_text()
    for name, svc in services.items():
        for port in svc.get("ports", []):
            assert str(port).startswith("127.0.0.1:"), (name, port)
        for target, src in mounts(svc).items():
            assert src in declared or (ROOT / src).exists(), (name, src)
        if name != "collect-expert":
            assert "healthcheck" in svc, name
    for name, svc in project_services().items():
        cmd, there = svc["command"], mounts(svc)
        cfg = command_config(cmd)
        for path in paths_used(name, cmd, cfg):
            assert any(path == t or path.startswith(t + "/") for t in there), (name, path, there)
        for target in there:
            assert re.search(rf"mkdir -p [^\n]*{target}\b", dockerfile) and re.search(
                rf"chown sesa:sesa [^\n]*{target}\b", dockerfile), (name, target)  # a new volume is the user's
        if name in METRICS_SERVICES:
            assert f"127.0.0.1:{cfg.metrics.port}/metrics" in " ".join(svc["healthcheck"]["test"]), name
    replay, collect = mounts(services["replay"]), mounts(services["collect-expert"])
    assert replay["/data"] == collect["/data"]  # the replay reads what collect-expert wrote
    assert services["replay"]["depends_on"]["collect-expert"]["condition"] == "service_completed_successfully"


def test_prometheus_and_grafana_are_pinned_and_wired_together():
    services = compose()["services"]
    prom, grafana = services["prometheus"], services["grafana"]
    for svc in services.values():
        if "image" in svc:
            assert re.search(r":[\w.-]+$", svc["image"]) and not svc["image"].endswith(":latest"), svc["image"]
    listen = next(a for a in prom["command"] if a.startswith("--web.listen-address="))
    port = listen.rsplit(":", 1)[1]
    assert f"127.0.0.1:{port}:{port}" in prom["ports"]
    assert mounts(prom)["/etc/prometheus/prometheus.yml"] == "./deploy/prometheus/compose.yml"
    g = mounts(grafana)
    assert g["/etc/grafana/provisioning"] == "./deploy/grafana/provisioning"
    prov = ROOT / "deploy" / "grafana" / "provisioning"
    (ds,) = yaml.safe_load((prov / "datasources" / "prometheus.yml").read_text())["datasources"]
    assert ds["url"] == f"http://prometheus:{port}"
    (provider,) = yaml.safe_load((prov / "dashboards" / "sesa.yml").read_text())["providers"]
    assert g[provider["options"]["path"]] == "./deploy/grafana/dashboards"
    dash = json.loads((ROOT / "deploy" / "grafana" / "dashboards" / "sesa.json").read_text())
    uids = {t["datasource"]["uid"] for p in dash["panels"] for t in p.get("targets", [])}
    assert uids == {ds["uid"]}


def test_image_is_pinned_and_runs_as_a_user():
    text = (ROOT / "deploy" / "Dockerfile").read_text()
    base = re.search(r"^FROM (\S+)", text, re.M).group(1)
    assert ":" in base and not base.endswith(":latest")
    users = re.findall(r"^USER (\S+)", text, re.M)
    assert users and users[-1] not in ("root", "0")
    for src in re.findall(r"^COPY (\S+) ", text, re.M):
        assert (ROOT / src).exists(), src


# ---- the commands, run ----------------------------------------------------------------------------

def start_order() -> list[str]:
    """The project services in an order depends_on allows (the router is started by the test)."""
    services, order = project_services(), []
    while len(order) < len(services):
        for name, svc in services.items():
            if name not in order and all(d in order or d == "zenoh" for d in svc.get("depends_on", {})):
                order.append(name)
    return order


def local_overrides(svc: dict, cfg: Config, router: str, tmp: Path) -> list[str]:
    """Compose hostnames and volumes mapped to loopback and temporary folders; one host, so free ports."""
    out = [f"transport.connect=[{router}]", "metrics.host=127.0.0.1", "metrics.port=0",
           f"metrics.sd_dir={tmp / 'sd'}", "expert.episodes=2",  # short: 2 expert episodes, not 200,
           "actor.eval_every_steps=64", "actor.eval_episodes=1", "sim.max_episode_steps=60"]  # an evaluation soon
    there = mounts(svc)
    for section, values in to_dict(cfg).items():
        for key, value in values.items():
            for target, src in there.items():
                if isinstance(value, str) and (value == target or value.startswith(target + "/")):
                    out.append(f"{section}.{key}={tmp / 'volumes' / src}{value[len(target):]}")
    return out


def local_command(cmd: list[str]) -> list[str]:
    exe = Path(sys.executable)
    return [str(exe.parent / "sesa"), *cmd[1:]] if cmd[0] == "sesa" else [str(exe), *cmd[1:]]


def metric_value(text: str, name: str) -> float:
    return sum(float(ln.rsplit(" ", 1)[1]) for ln in text.splitlines() if ln.startswith(name + "{"))


def test_every_service_command_starts_locally(tmp_path):
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(TransportConfig(mode="router", listen=[router_ep]))  # stands in for the zenohd image
    services, procs, logs = project_services(), {}, {}
    sd = tmp_path / "sd"

    def url(name: str) -> str:
        cmd = services[name]["command"]
        labels = labels_of(cmd, command_config(cmd))
        f = sd / target_file_name(**labels)
        return f"http://{json.loads(f.read_text())[0]['targets'][0]}/metrics" if f.exists() else ""

    def wait(what: str, ok, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not ok():
            dead = {n: p.returncode for n, p in procs.items() if p.poll() not in (None, 0)}
            assert not dead and time.monotonic() < deadline, \
                (what, dead, {n: logs[n].read_text()[-1500:] for n in logs})
            time.sleep(0.5)

    def healthy(name: str) -> bool:  # what the compose health check asks: /metrics answers
        try:
            return bool(url(name)) and "sesa_" in get_text(url(name))
        except OSError:
            return False

    try:
        for name in start_order():
            svc = services[name]
            for dep, cond in svc.get("depends_on", {}).items():
                if cond["condition"] == "service_completed_successfully":
                    wait(f"{dep} to finish", lambda: procs[dep].poll() == 0, 300)
                elif dep != "zenoh":
                    wait(f"{dep} to be healthy", lambda: healthy(dep))
            cmd = svc["command"]
            extra = local_overrides(svc, command_config(cmd), router_ep, tmp_path)
            logs[name] = tmp_path / f"{name}.log"
            procs[name] = subprocess.Popen(local_command(cmd) + extra, cwd=ROOT, env={**os.environ, **svc.get(
                "environment", {})}, stdout=open(logs[name], "w"), stderr=subprocess.STDOUT)
        for name in METRICS_SERVICES:
            wait(f"{name} to be healthy", lambda: healthy(name))
        # Data flows between the containers' commands: actors -> depth -> actors -> replay.
        wait("transitions stored", lambda: metric_value(get_text(url("replay")), "sesa_replay_inserted_rows_total") > 0)
        for name in ("actor-0", "actor-1"):
            assert metric_value(get_text(url(name)), "sesa_env_steps_total") > 0, name
        assert metric_value(get_text(url("depth")), "sesa_depth_frames_total") > 0
        wait("an evaluation", (tmp_path / "volumes" / "runs" / "default" / "eval.csv").exists)
    finally:
        for name in reversed(list(procs)):  # docker compose down: SIGTERM, dependents first
            if procs[name].poll() is None:
                procs[name].send_signal(signal.SIGTERM)
                try:
                    procs[name].wait(timeout=60)
                except subprocess.TimeoutExpired:
                    procs[name].kill()
                    procs[name].wait()
        router.close()
    assert {n: p.returncode for n, p in procs.items()} == {n: 0 for n in procs}, \
        {n: logs[n].read_text()[-1500:] for n in procs if procs[n].returncode}
    assert not list(sd.glob("*.json"))  # each clean stop removed its target file
    volumes = tmp_path / "volumes"
    assert list((volumes / "snapshots").glob("snapshot-*.json"))   # the replay's final snapshot
    assert list((volumes / "checkpoints").glob("ckpt-*.sesa"))     # the learner's final checkpoint
    assert list((volumes / "expert-data" / "expert").iterdir())    # collect-expert's episodes
    assert (volumes / "runs" / "default" / "eval.csv").exists()    # the evaluator's, on the runs volume
