"""`sesa train`: compose the services into one run, on one machine or on a Ray cluster.

Embedded default (`train.ray_address=''`): a local Ray node on 127.0.0.1 and a Zenoh router on
loopback in this process; the same code joins an existing cluster with `train.ray_address=auto`
(what `ray job submit -- sesa train ...` gives it). The run directory holds the resolved config,
the expert data reference, learner checkpoints, replay snapshots, CSV logs and PNG curves.
Ctrl-C stops cleanly (checkpoint and snapshot); `--resume RUN_DIR` goes on from there.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import signal
import time
from pathlib import Path
from typing import Iterator

import ray
from tqdm import tqdm
import zenoh

from common.config import Config, ConfigError, dump_yaml, load_config, to_dict
from common.transport import free_port, open_session, weights_key

log = logging.getLogger("sesa.launcher")


def run_dir(cfg: Config) -> Path:
    return Path(cfg.run.dir).resolve() / cfg.run.name


def resolve_paths(cfg: Config) -> Config:
    """Absolute paths: Ray workers need not share our working directory."""
    rd = run_dir(cfg)
    replay = dataclasses.replace(cfg.replay, snapshot_dir=str(Path(cfg.replay.snapshot_dir or rd / "replay").resolve()),
                                 expert_dir=str(Path(cfg.replay.expert_dir).resolve()) if cfg.replay.expert_dir else "")
    learner = dataclasses.replace(cfg.learner,
                                  checkpoint_dir=str(Path(cfg.learner.checkpoint_dir or rd / "learner").resolve()))
    # Every process of the run writes its /metrics target here (deploy/prometheus/ray.yml reads it).
    sd_dir = Path(cfg.metrics.sd_dir or rd.parent / "prometheus").resolve()
    metrics = dataclasses.replace(cfg.metrics, sd_dir=str(sd_dir))
    transport = dataclasses.replace(cfg.transport, **{
        k: str(Path(getattr(cfg.transport, k)).resolve()) for k in TRANSPORT_FILES if getattr(cfg.transport, k)})
    return dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, dir=str(Path(cfg.run.dir).resolve())),
                               replay=replay, learner=learner, metrics=metrics, transport=transport)


# The transport's files (certificates, keys, passwords, the weights key): absolute for Ray's workers too.
TRANSPORT_FILES = ("tls_root_ca", "tls_cert", "tls_key", "auth_password_file", "auth_dictionary_file",
                   "weights_key_file")


def prepare(preset: str, overrides: list[str], resume: str | None) -> Config:
    """The run's config: fresh from a preset, or the saved one of RUN_DIR with new overrides on top."""
    if resume:
        saved = Path(resume) / "config.yaml"
        if not saved.exists():
            raise ConfigError(f"--resume {resume}: no config.yaml there (not a run directory)")
        cfg = load_config(saved, overrides)
    else:
        cfg = load_config(preset, overrides)
        if (run_dir(cfg) / "config.yaml").exists():
            raise ConfigError(f"{run_dir(cfg)} already holds a run; pass --resume {run_dir(cfg)} to continue "
                              "it, or choose another run.name")
    cfg = resolve_paths(cfg)
    weights_key(cfg.transport)  # a missing or short key fails here, not in a Ray worker
    if cfg.replay.expert_dir:  # before the run directory exists: a refusal here leaves nothing behind
        from services.actor.collect import collect_expert

        print(json.dumps(collect_expert(cfg, cfg.expert.episodes, cfg.replay.expert_dir)))
    run_dir(cfg).mkdir(parents=True, exist_ok=True)
    (run_dir(cfg) / "config.yaml").write_text(dump_yaml(cfg))
    return cfg


def start_router(cfg: Config):
    """The run's Zenoh router; returns (session, the client transport config that reaches it)."""
    listen = cfg.train.router_listen
    if listen.endswith(":0"):
        host = listen.split("/", 1)[1].rsplit(":", 1)[0]
        listen = f"{listen[:-2]}:{free_port(host)}"
    # With the run's TLS and authentication settings: the router is what strangers would reach.
    router = open_session(dataclasses.replace(cfg.transport, mode="router", listen=[listen], connect=[]))
    return router, dataclasses.replace(cfg.transport, mode="client", connect=[listen], listen=[])


def init_ray(cfg: Config) -> None:
    # Under `ray job submit` Ray sets RAY_ADDRESS: join that cluster instead of starting one.
    address = cfg.train.ray_address or os.environ.get("RAY_ADDRESS", "")
    if not address or address.split("://")[-1].split(":")[0] in ("127.0.0.1", "localhost"):
        # Ray trades 127.0.0.1 for the host's address unless told the node is local-only; its knob is
        # this variable, read when ray is imported: set it for the node's processes and for this one.
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
        ray._private.ray_constants.ENABLE_RAY_CLUSTER = False
    if address:
        ray.init(address=address, log_to_driver=False)
    else:  # one local node, everything on loopback
        ray.init(_node_ip_address="127.0.0.1", include_dashboard=False, log_to_driver=False,
                 num_cpus=max(2, cfg.actor.actors + 3))


class Run:
    """The services of one run as Ray actors, polled for progress."""

    def __init__(self, cfg: Config, router: zenoh.Session, steps_before: int = 0):
        from services.ray_actors import EvaluatorActor, RolloutActor, ServiceActor

        self.cfg, self.dir, self.steps_before = cfg, run_dir(cfg), steps_before
        self.router = router  # the driver's Zenoh session (its transport events, for tests)
        d = to_dict(cfg)
        # A crashed service is restarted by Ray and comes back from its snapshot / checkpoint;
        # calls made meanwhile wait for it (max_task_retries) instead of failing the run.
        again = {"max_restarts": cfg.train.service_restarts, "max_task_retries": -1}
        self.replay = ServiceActor.options(name=f"{cfg.run.name}-replay", **again).remote("replay", d)
        ray.get(self.replay.stats.remote())  # seeded (or restored) and serving before anyone sends
        self.depth = None
        if cfg.sim.depth_source == "model":  # the paper's setting: the policy sees predicted depth
            self.depth = ServiceActor.options(name=f"{cfg.run.name}-depth", **again).remote("depth", d)
            ray.get(self.depth.stats.remote())
        self.learner = ServiceActor.options(name=f"{cfg.run.name}-learner", **again).remote("learner", d)
        self.evaluator = EvaluatorActor.options(**again).remote(d, str(self.dir / "eval.csv"))
        placement = {"resources": {cfg.actor.resource: 1}} if cfg.actor.resource else {}
        self.actors = [RolloutActor.options(max_restarts=cfg.actor.max_restarts, max_task_retries=-1, **placement)
                       .remote(d, i, str(self.dir / "episodes" / f"actor-{i}.csv")) for i in range(cfg.actor.actors)]
        self.evals: list[dict] = []

    def poll(self) -> dict:
        actors = ray.get([a.stats.remote() for a in self.actors])
        learner, replay = ray.get([self.learner.stats.remote(), self.replay.stats.remote()])
        for name, st in (("learner", learner), ("replay", replay), *(("actor", a) for a in actors)):
            if st.get("error"):
                raise RuntimeError(f"{name} failed: {st['error']}")
        return {"env_steps": sum(a["env_steps"] for a in actors) + self.steps_before,
                "updates": learner["updates"], "weight_version": min(a["weight_version"] for a in actors),
                "replay_size": replay["size"], "gaps": replay["gaps"], "actors": actors, "replay": replay}

    def evaluate(self, env_steps: int, updates: int) -> dict:
        row = ray.get(self.evaluator.evaluate.remote(env_steps, updates))
        self.evals.append(row)
        return row

    def stop_actors(self) -> None:
        ray.get([a.stop.remote() for a in self.actors])

    def stop(self) -> None:
        ray.get(self.evaluator.close.remote())
        if self.depth is not None:
            ray.get(self.depth.stop.remote())
        ray.get(self.learner.stop.remote())   # final checkpoint
        ray.get(self.replay.stop.remote())    # final snapshot


def _done(cfg: Config, steps: int, t0: float) -> bool:
    t = cfg.train
    return (t.total_env_steps and steps >= t.total_env_steps) or (t.max_minutes and time.monotonic() - t0
                                                                  >= 60 * t.max_minutes)


@contextlib.contextmanager
def running(cfg: Config, steps_before: int = 0) -> Iterator[Run]:
    """Router, Ray and every service of the run; torn down on exit, whatever happened."""
    router, transport = start_router(cfg)
    cfg = dataclasses.replace(cfg, transport=transport)
    init_ray(cfg)
    try:
        yield Run(cfg, router, steps_before)
    finally:
        ray.shutdown()
        router.close()


def _drive(run: Run, cfg: Config, t0: float, before: int) -> None:
    """The progress loop: poll, evaluate every `actor.eval_every_steps`, stop at the limits or Ctrl-C."""
    next_eval = (before // cfg.actor.eval_every_steps + 1) * cfg.actor.eval_every_steps
    bar = tqdm(total=cfg.train.total_env_steps or None, unit="step", desc="env steps")
    stats = run.poll()
    try:
        while not _done(cfg, stats["env_steps"], t0):
            time.sleep(cfg.train.poll_s)
            stats = run.poll()
            bar.n = stats["env_steps"]
            if stats["env_steps"] >= next_eval:
                row = run.evaluate(stats["env_steps"], stats["updates"])
                next_eval += cfg.actor.eval_every_steps
                bar.write(f"eval @ {row['env_steps']} steps: success {row['success_rate']:.0%}, "
                          f"return {row['mean_return']:.1f}")
            last = run.evals[-1]["success_rate"] if run.evals else float("nan")
            bar.set_postfix(updates=stats["updates"], version=stats["weight_version"], eval_success=last)
            bar.refresh()
    except KeyboardInterrupt:
        bar.write("stopping (Ctrl-C): checkpointing the learner and snapshotting the replay")
    finally:
        bar.close()


def finish(run: Run, t0: float) -> dict:
    """Final evaluation, actors drained (everything sent is acked), learner and replay saved."""
    stats = run.poll()
    run.evaluate(stats["env_steps"], stats["updates"])
    run.stop_actors()
    stats = run.poll()
    run.stop()
    (run.dir / "progress.json").write_text(json.dumps({"env_steps": stats["env_steps"], "updates": stats["updates"]}))
    return {"run_dir": str(run.dir), "env_steps": stats["env_steps"], "updates": stats["updates"],
            "replay_gaps": stats["gaps"], "replay_duplicates": stats["replay"]["duplicates"],
            "evaluations": len(run.evals),
            "rows_sent": sum(a["rows_sent"] for a in stats["actors"]),
            "rows_stored": stats["replay"]["agent_rows_total"],
            "seqs": {a["actor"]: [a["next_seq"] - 1, a["acked"]] for a in stats["actors"]},
            "actor_nodes": [a["node"] for a in stats["actors"]],
            "driver_node": ray.get_runtime_context().get_node_id(),
            "last_eval": run.evals[-1], "wall_s": round(time.monotonic() - t0, 1)}


def train(cfg: Config) -> dict:
    """Run until `train.total_env_steps` / `train.max_minutes` or Ctrl-C; returns a summary."""
    from services.plots import plot_run

    progress = run_dir(cfg) / "progress.json"
    before = json.loads(progress.read_text())["env_steps"] if progress.exists() else 0
    t0 = time.monotonic()

    def on_sigterm(signum, frame):  # docker stop / ray job stop / kill: the same clean stop as Ctrl-C
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        with running(cfg, before) as run:
            _drive(run, cfg, t0, before)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the shutdown itself is not interrupted
            summary = finish(run, t0)
    finally:
        signal.signal(signal.SIGTERM, previous)
    plot_run(run_dir(cfg))
    return summary
