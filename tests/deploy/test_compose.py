"""docker-compose.yml against the code. Without a Docker engine (`make image-test` has one), every
check that needs no container is made on the files (the compose specification's schema, commands,
config, ports, volumes, CPUs and threads, Prometheus and Grafana wiring, the image's pins and layers,
hadolint), and every service's command - the router's included - and every health check command is
run locally, as written, in its compose start order, on 127.0.0.1 (the compose hostnames and volumes
mapped to loopback and temporary folders by `key=value` overrides appended to its command)."""

from __future__ import annotations

import contextlib
import dataclasses
import fnmatch
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import yaml

from common.config import Config, load_config, to_dict
from common.metrics import target_file_name
from common.service import service_parser
from common.transport import free_port, make_zenoh_config
from services.actor.__main__ import build_parser as actor_parser
from services.cli import build_parser
from tests.deploy.helpers import ROOT, compose, get_text
from tests.stall import isolated, unstalled

METRICS_SERVICES = ("replay-0", "replay-1", "depth", "learner", "actor-0", "actor-1", "evaluator")  # long-running, our image
GPU_SERVICES = {"learner-gpu": "learner", "depth-gpu": "depth"}  # the gpu profile's, each in place of its twin
# The Compose Specification's JSON schema, as published (github.com/compose-spec/compose-spec,
# schema/compose-spec.json at 170098ba07d9, Apache-2.0), checked with the jsonschema library.
COMPOSE_SCHEMA = Path(__file__).with_name("compose-spec.json")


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
    if module == "services.replay" and cfg.replay.shards > 1:
        return {"run": cfg.run.name, "service": "replay", "instance": f"{cfg.run.name}-shard-{cfg.replay.shard}"}
    return {"run": cfg.run.name, "service": module.split(".")[1], "instance": cfg.run.name}


def paths_used(name: str, cmd: list[str], cfg: Config) -> list[str]:
    """The folders a service reads or writes, by what it is."""
    if cmd[0] == "sesa":
        return {"collect-expert": [cfg.replay.expert_dir], "router": []}[cmd[1]]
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
    assert set(METRICS_SERVICES) | {"zenoh", "collect-expert", "prometheus", "grafana", *GPU_SERVICES} \
        == set(services)
    for name, svc in project_services().items():
        cmd = svc["command"]
        if cmd[0] != "sesa":
            package = ROOT / cmd[2].replace(".", "/")
            assert (package / "__main__.py").exists(), name
        command_config(cmd)


def test_the_file_follows_the_compose_specification():
    schema = json.loads(COMPOSE_SCHEMA.read_text())
    jsonschema.Draft7Validator.check_schema(schema)
    errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}"
              for e in jsonschema.Draft7Validator(schema).iter_errors(compose())]
    assert not errors, errors


def router_cfg() -> Config:
    return command_config(compose()["services"]["zenoh"]["command"])


def test_the_router_is_sesa_router_with_the_services_transport_settings():
    zenoh = compose()["services"]["zenoh"]
    assert zenoh["image"] == "sesa-sac:0.1.0" and zenoh["command"][:2] == ["sesa", "router"]
    cfg = router_cfg()
    port = int(cfg.train.router_listen.rsplit(":", 1)[1])
    assert cfg.train.router_listen == f"tcp/0.0.0.0:{port}" and "ports" not in zenoh  # the compose network only
    # The router's Zenoh config is the one every session of ours has (common/transport.py): scouting off,
    # and a blocked link closed only after transport.block_close_s (120 s), not zenohd's 5 s.
    conf = make_zenoh_config(dataclasses.replace(cfg.transport, mode="router", listen=[cfg.train.router_listen],
                                                 connect=[]))
    scouting = json.loads(conf.get_json("scouting"))
    assert scouting["multicast"]["enabled"] is False and scouting["gossip"]["enabled"] is False
    block = json.loads(conf.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close"))
    assert block == int(cfg.transport.block_close_s * 1e6) >= 60_000_000
    for name, svc in project_services().items():
        if name in METRICS_SERVICES:
            t = command_config(svc["command"]).transport
            assert (t.mode, t.connect) == ("client", [f"tcp/zenoh:{port}"]), name
            assert svc["depends_on"]["zenoh"]["condition"] == "service_healthy", name


@contextlib.contextmanager
def compose_router(tmp: Path, *extra: str):
    """The compose `zenoh` service's command, run locally on a free loopback port; yields its endpoint."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    svc = compose()["services"]["zenoh"]
    log = tmp / f"router-{ep.rsplit(':', 1)[1]}.log"
    proc = subprocess.Popen(local_command(svc["command"]) + [f"train.router_listen={ep}", *extra], cwd=ROOT,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)
    try:
        run_health_check("zenoh", ep, tmp, want=0, attempts=20, proc=proc)
        yield ep
    finally:
        proc.send_signal(signal.SIGTERM)
        try:  # a clean exit is the check; the wait is for a loaded machine (at load 30-40 the router's close took > 30 s)
            assert proc.wait(timeout=120) == 0, log.read_text()[-2000:]
        finally:
            proc.kill()


def test_the_compose_router_loses_nothing_to_a_receiver_stalled_past_zenohs_5_s(tmp_path):
    # zenohd's default wait_before_close (5 s) closed a stalled receiver's link and lost what was queued;
    # the compose router's settings keep the link through a 6.5 s stall (the clients are ours in both).
    with compose_router(tmp_path) as ep:
        assert unstalled(isolated, "stalled_subscriber_receives", block_close_s=120.0, stall_s=6.5, router_ep=ep) == 300
    with compose_router(tmp_path, "transport.block_close_s=5") as ep:  # the old router's setting
        assert isolated("stalled_subscriber_receives", block_close_s=120.0, stall_s=6.5, router_ep=ep) < 300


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
        if name != "collect-expert":  # healthy = answers its stats query through the router (common/health.py)
            test = svc["healthcheck"]["test"]
            assert test[0] == "CMD" and test[1:4] == ["sesa", "health", health_name(name)], (name, test)
            assert command_config(test[1:]).transport == cfg.transport, name  # it asks where the service is
    shards = [n for n in services if n.startswith("replay-")]
    assert [command_config(services[n]["command"]).replay.shard for n in shards] == list(range(len(shards))) and \
        command_config(services["learner"]["command"]).replay.shards == len(shards)  # one service a shard
    for name in shards:
        replay, collect = mounts(services[name]), mounts(services["collect-expert"])
        assert replay["/data"] == collect["/data"]  # the replay reads what collect-expert wrote
        assert services[name]["depends_on"]["collect-expert"]["condition"] == "service_completed_successfully"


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


def health_name(service: str) -> str:
    """The name a compose service answers `sesa health` under (common/health.py)."""
    return {"zenoh": "router", **GPU_SERVICES}.get(service, service)


def test_the_gpu_profile_runs_the_learner_and_depth_server_on_a_reserved_gpu_from_the_cuda_image():
    services = compose()["services"]
    assert {n for n, s in services.items() if "profiles" in s} == set(GPU_SERVICES)  # the rest run by default
    for name, twin in GPU_SERVICES.items():
        gpu, cpu = services[name], services[twin]
        assert gpu["profiles"] == ["gpu"], name
        # the twin's service but for the image, the device and the reservation
        own = ("profiles", "build", "image", "command", "networks", "deploy")
        assert {k: v for k, v in gpu.items() if k not in own} == {k: v for k, v in cpu.items() if k not in own}, name
        assert gpu["command"] == [*cpu["command"], f"{twin}.device=cuda"]  # no GPU: it fails, not a CPU run
        cfg = command_config(gpu["command"])
        assert getattr(cfg, twin).device == "cuda" and cfg.transport == command_config(cpu["command"]).transport
        assert gpu["image"] == cpu["image"] + "-cuda" and gpu["build"]["args"]["TORCH_VARIANT"].startswith("cu")
        assert {k: v for k, v in gpu["build"].items() if k != "args"} == cpu["build"]  # the one Dockerfile
        (device,) = gpu["deploy"]["resources"]["reservations"]["devices"]
        assert device["driver"] == "nvidia" and device["capabilities"] == ["gpu"] and len(device["device_ids"]) == 1
        # the twin's hostname, so Prometheus scrapes it where it scrapes the twin
        assert gpu["networks"]["default"]["aliases"] == [twin]
    for name, svc in services.items():  # whoever waits for the depth server waits for the gpu one in its place
        deps = svc.get("depends_on", {})
        if "depth" in deps:
            assert deps["depth-gpu"] == {**deps["depth"], "required": False}, name
    text = dockerfile()  # the CUDA image is a build argument of the one Dockerfile; the default stays CPU
    assert re.search(r"^ARG TORCH_VARIANT=cpu$", text, re.M)
    assert re.search(r"^ARG TORCH_INDEX=https://download.pytorch.org/whl/\$\{TORCH_VARIANT\}$", text, re.M)
    assert "+${TORCH_VARIANT}" in text and "+cpu" not in text


def test_each_container_has_its_cpus_and_threads_to_match():
    for name, svc in project_services().items():
        cfg = command_config(svc["command"])
        threads = {"learner": cfg.learner.threads, "depth": cfg.depth.server_threads}.get(name, 1)
        assert svc["cpus"] >= 1 and threads == svc["cpus"] or (name == "depth" and 1 <= threads <= svc["cpus"]), \
            (name, svc["cpus"], threads)
        omp = int(svc["environment"]["OMP_NUM_THREADS"])
        assert 1 <= omp <= svc["cpus"], name
    assert project_services()["learner"]["cpus"] > 1  # the learner's batch updates use what it is given


def test_every_project_service_has_an_init_and_the_amd64_platform():
    # init: PID 1 forwards SIGTERM, so `docker compose down` stops a service at once instead of after 10 s;
    # amd64: pybullet 3.2.7 has no aarch64 wheel (an arm64 host emulates the image instead of compiling it)
    for name, svc in project_services().items():
        assert svc["init"] is True and svc["platform"] == "linux/amd64", name


def dockerfile() -> str:
    return (ROOT / "deploy" / "Dockerfile").read_text()


def test_image_is_pinned_by_digest_and_runs_as_a_user():
    text = dockerfile()
    base = re.search(r"^ARG BASE=(\S+)", text, re.M).group(1)
    assert re.fullmatch(r"python:3\.11\.\d+-slim-bookworm@sha256:[0-9a-f]{64}", base), base
    assert re.search(r"^FROM \$\{BASE\}$", text, re.M)
    users = re.findall(r"^USER (\S+)", text, re.M)
    assert users and users[-1] not in ("root", "0")
    for src in re.findall(r"^COPY (\S+) ", text, re.M):
        assert (ROOT / src).exists(), src


def test_dependencies_are_a_layer_of_their_own_before_the_code():
    steps = re.findall(r"^(COPY|RUN) (.+?)(?=^\w|\Z)", dockerfile(), re.M | re.S)
    copies = [i for i, (op, _) in enumerate(steps) if op == "COPY"]
    assert steps[copies[0]][1].split() == ["pyproject.toml", "./"]  # the first COPY: dependencies only
    deps = next(i for i, (op, body) in enumerate(steps) if op == "RUN" and "requirements.txt" in body)
    assert copies[0] < deps < copies[1]
    code = [body for op, body in steps if op == "RUN" and "-e ." in body]
    assert len(code) == 1 and "--no-deps" in code[0]  # the code layer installs nothing else
    apt = re.findall(r"apt-get install -y --no-install-recommends ([\w .-]+?)\s*\\", dockerfile())
    assert apt == ["rsync"]  # `ray up` needs it; no GL: the renderer and OpenCV are headless


def docker_ignored(path: str, patterns: list[str]) -> bool:
    """.dockerignore's rule: the last pattern matching the path or a folder above it decides."""
    parts = path.split("/")
    ignored = False
    for pat in patterns:
        neg = pat.startswith("!")
        pat = pat.lstrip("!").rstrip("/")
        prefixes = ["/".join(parts[:i]) for i in range(1, len(parts) + 1)]
        if any(fnmatch.fnmatch(p, pat) or (pat.startswith("**/") and fnmatch.fnmatch(p.split("/")[-1], pat[3:]))
               for p in prefixes):
            ignored = not neg
    return ignored


def test_the_build_context_is_what_the_image_copies():
    lines = (ROOT / ".dockerignore").read_text().splitlines()
    patterns = [ln.strip() for ln in lines if ln.strip() and not ln.startswith("#")]
    for heavy in (".venv/bin/python", "runs/x/config.yaml", "data/expert/a.npz", ".git/HEAD", "docs/results.md",
                  ".bench-trees/x/y.py", "common/__pycache__/spec.cpython-311.pyc"):
        assert docker_ignored(heavy, patterns), heavy
    for src in re.findall(r"^COPY (\S+) ", dockerfile(), re.M):
        files = [p for p in (ROOT / src).rglob("*") if p.is_file() and "__pycache__" not in p.parts] \
            if (ROOT / src).is_dir() else [ROOT / src]
        for f in files:
            assert not docker_ignored(str(f.relative_to(ROOT)), patterns), f


def test_hadolint_finds_nothing_in_the_dockerfile():
    out = subprocess.run([str(Path(sys.executable).parent / "hadolint"), str(ROOT / "deploy" / "Dockerfile")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


# ---- the commands, run ----------------------------------------------------------------------------

def needed(svc: dict) -> dict:
    """A service's depends_on without what it does not require (the gpu profile's, absent by default)."""
    return {d: c for d, c in svc.get("depends_on", {}).items() if c.get("required", True)}


def start_order() -> list[str]:
    """The project services but the router (started first) in an order depends_on allows."""
    services, order = {n: s for n, s in project_services().items() if n != "zenoh"}, []
    while len(order) < len(services):
        for name, svc in services.items():
            if name not in order and all(d in order or d == "zenoh" for d in needed(svc)):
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


def health_check(name: str, router: str) -> list[str]:
    """The compose health check of service `name`, as written, asking through `router`."""
    test = compose()["services"][name]["healthcheck"]["test"]
    assert test[0] == "CMD", test
    return local_command(test[1:]) + [f"transport.connect=[{router}]"]


def run_health_check(name: str, router: str, tmp: Path, want: int, attempts: int = 1,
                     proc: subprocess.Popen | None = None) -> None:
    """Run `name`'s health check until it exits `want` (0 healthy, 1 not), at most `attempts` times."""
    for _ in range(attempts):
        out = subprocess.run(health_check(name, router), cwd=ROOT, capture_output=True, text=True, timeout=60)
        if out.returncode == want:
            return
        assert proc is None or proc.poll() is None, f"{name} exited {proc.returncode}"
        time.sleep(0.5)
    raise AssertionError((name, want, out.returncode, out.stdout[-500:], out.stderr[-1500:]))


def start_local(name: str, router: str, tmp: Path, *extra: str) -> tuple[subprocess.Popen, Path]:
    """Service `name`'s compose command, run locally against `router`; its output in tmp/<name>.log."""
    svc = compose()["services"][name]
    cmd = svc["command"]
    args = local_overrides(svc, command_config(cmd), router, tmp) + list(extra)
    log = tmp / f"{name}.log"
    return subprocess.Popen(local_command(cmd) + args, cwd=ROOT, env={**os.environ, **svc.get("environment", {})},
                            stdout=open(log, "w"), stderr=subprocess.STDOUT), log


def test_every_service_command_and_health_check_runs_locally(tmp_path):
    services, procs, logs = project_services(), {}, {}
    sd = tmp_path / "sd"
    router_ep = f"tcp/127.0.0.1:{free_port()}"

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

    def healthy(name: str) -> bool:  # what compose asks: the health check command, as written
        return subprocess.run(health_check(name, router_ep), cwd=ROOT, capture_output=True,
                              timeout=60).returncode == 0

    try:
        run_health_check("zenoh", router_ep, tmp_path, want=1)  # no router yet: unhealthy
        procs["zenoh"], logs["zenoh"] = start_local("zenoh", router_ep, tmp_path, f"train.router_listen={router_ep}")
        wait("the router to be healthy", lambda: healthy("zenoh"))
        # A service not started yet is unhealthy although the router answers (checked side by side; each
        # check gives up after its own 3 s, so the wait is only for six interpreters starting on a busy machine).
        before = {n: subprocess.Popen(health_check(n, router_ep), cwd=ROOT, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL) for n in METRICS_SERVICES}
        assert {n: p.wait(timeout=300) for n, p in before.items()} == dict.fromkeys(METRICS_SERVICES, 1)
        for name in start_order():
            svc = services[name]
            for dep, cond in needed(svc).items():
                if cond["condition"] == "service_completed_successfully":
                    wait(f"{dep} to finish", lambda: procs[dep].poll() == 0, 300)
                else:
                    wait(f"{dep} to be healthy", lambda: healthy(dep))
            procs[name], logs[name] = start_local(name, router_ep, tmp_path)
        for name in METRICS_SERVICES:
            wait(f"{name} to be healthy", lambda: healthy(name))
        # Data flows between the containers' commands: actors -> depth -> actors -> replay.
        wait("transitions stored", lambda: sum(metric_value(get_text(url(n)), "sesa_replay_inserted_rows_total")
                                               for n in ("replay-0", "replay-1")) > 0)
        for name in ("actor-0", "actor-1"):
            assert metric_value(get_text(url(name)), "sesa_env_steps_total") > 0, name
        assert metric_value(get_text(url("depth")), "sesa_depth_frames_total") > 0
        wait("an evaluation", (tmp_path / "volumes" / "runs" / "default" / "eval.csv").exists)
    finally:
        for name in reversed(list(procs)):  # docker compose down: SIGTERM, dependents first, the router last
            if procs[name].poll() is None:
                procs[name].send_signal(signal.SIGTERM)
                try:
                    procs[name].wait(timeout=60)
                except subprocess.TimeoutExpired:
                    procs[name].kill()
                    procs[name].wait()
    assert {n: p.returncode for n, p in procs.items()} == {n: 0 for n in procs}, \
        {n: logs[n].read_text()[-1500:] for n in procs if procs[n].returncode}
    assert not list(sd.glob("*.json"))  # each clean stop removed its target file
    volumes = tmp_path / "volumes"
    assert all(list((volumes / "snapshots" / f"shard-{i}").glob("snapshot-*.json")) for i in (0, 1))  # shards
    assert list((volumes / "checkpoints").glob("ckpt-*.sesa"))     # the learner's final checkpoint
    assert list((volumes / "expert-data" / "expert").iterdir())    # collect-expert's episodes
    assert (volumes / "runs" / "default" / "eval.csv").exists()    # the evaluator's, on the runs volume


def test_a_service_cut_off_from_the_router_is_unhealthy_though_its_metrics_answer(tmp_path):
    with compose_router(tmp_path) as ours, compose_router(tmp_path) as other:
        depth, log = start_local("depth", other, tmp_path)  # on a router the run's services do not use
        try:
            run_health_check("depth", other, tmp_path, want=0, attempts=120, proc=depth)
            metrics = json.loads(next((tmp_path / "sd").glob("*.json")).read_text())[0]["targets"][0]
            assert "sesa_depth" in get_text(f"http://{metrics}/metrics")  # the old health check: up
            run_health_check("depth", ours, tmp_path, want=1)             # the new one, on the run's router: down
        finally:
            depth.send_signal(signal.SIGTERM)
            assert depth.wait(timeout=60) == 0, log.read_text()[-2000:]
