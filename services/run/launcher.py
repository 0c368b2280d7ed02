"""`sesa train`: compose the services into one run, on one machine or on a Ray cluster.

Embedded default (`train.ray_address=''`): a local Ray node on 127.0.0.1 with its Zenoh router on
loopback, a Ray actor of its own (one router per node: services/run/routers.py); the same code joins
an existing cluster with `train.ray_address=auto` (what `ray job submit -- sesa train ...` gives it).
The run directory holds the resolved config, the expert data reference, learner checkpoints, replay
snapshots, CSV logs and PNG curves.
Ctrl-C stops collection and learning at once, then checkpoints and snapshots; a second Ctrl-C skips
the final evaluation. `--resume RUN_DIR` goes on from there.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Iterator

import ray
from tqdm import tqdm

from common.build import CONFIG, build, run_paths, snapshot_root
from common.config import Config, ConfigError, dump_yaml, load_config, to_dict
from common.durable import atomic_write_bytes
from common.health import declare_stats
from common.metrics import target_file_name
from common.service import signals_to
from common.spec import ORACLE_DEPTH
from common.transport import Keys, free_port, open_session, weights_key
from services.run.routers import Routers, start_routers

log = logging.getLogger("sesa.launcher")


def run_dir(cfg: Config) -> Path:
    return run_paths(cfg).root.resolve()


def resolve_paths(cfg: Config) -> Config:
    """Absolute paths: Ray workers need not share our working directory."""
    paths = run_paths(cfg)
    replay = dataclasses.replace(cfg.replay, snapshot_dir=str(snapshot_root(cfg).resolve()),
                                 expert_dir=str(Path(cfg.replay.expert_dir).resolve()) if cfg.replay.expert_dir else "")
    learner = dataclasses.replace(cfg.learner, checkpoint_dir=str(paths.checkpoints.resolve()))
    # Every process of the run writes its /metrics target here (deploy/prometheus/ray.yml reads it).
    sd_dir = Path(cfg.metrics.sd_dir or paths.root.resolve().parent / "prometheus").resolve()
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
        saved = Path(resume) / CONFIG
        if not saved.exists():
            raise ConfigError(f"--resume {resume}: no config.yaml there (not a run directory)")
        cfg = load_config(saved, overrides)
    else:
        cfg = load_config(preset, overrides)
        if run_paths(cfg).config.exists():
            raise ConfigError(f"{run_dir(cfg)} already holds a run; pass --resume {run_dir(cfg)} to continue "
                              "it, or choose another run.name")
    cfg = resolve_paths(cfg)
    weights_key(cfg.transport)  # a missing or short key fails here, not in a Ray worker
    if cfg.replay.expert_dir:  # before the run directory exists: a refusal here leaves nothing behind
        from services.evaluation.collect import collect_expert

        print(json.dumps(collect_expert(cfg, cfg.expert.episodes, cfg.replay.expert_dir)))
    paths = run_paths(cfg)
    paths.root.mkdir(parents=True, exist_ok=True)
    paths.config.write_text(dump_yaml(cfg))
    return cfg


def start_router(cfg: Config, connect: list[str] | tuple = ()):
    """A Zenoh router on `train.router_listen`, linked to the routers at `connect`; returns (session, the
    client transport config that reaches it). `sesa router` runs one; under Ray each node's router is one
    (services/run/routers.py)."""
    listen = cfg.train.router_listen
    if listen.endswith(":0"):
        host = listen.split("/", 1)[1].rsplit(":", 1)[0]
        listen = f"{listen[:-2]}:{free_port(host)}"
    # With the run's TLS and authentication settings: the router is what strangers would reach.
    router = open_session(dataclasses.replace(cfg.transport, mode="router", listen=[listen], connect=list(connect)))
    started = time.monotonic()
    # `sesa health router`; Zenoh keeps a queryable declared until its session closes
    declare_stats(router, Keys(cfg.run.name), "router", lambda: {"uptime_s": time.monotonic() - started})
    return router, dataclasses.replace(cfg.transport, mode="client", connect=[listen], listen=[])


RAY_START_TRIES = 3  # Ray gives a new local node a fixed 30 s to register; a loaded machine can need more
RAY_START_TIMEOUT = "timed out during startup"  # Ray raises a bare Exception for it; its message tells it
NODE_EXIT_S = 10.0  # how long a local Ray node's processes get to end after ray.shutdown() before a SIGKILL


def init_ray(cfg: Config, tries: int | None = None) -> None:
    # Under `ray job submit` Ray sets RAY_ADDRESS: join that cluster instead of starting one.
    address = cfg.train.ray_address or os.environ.get("RAY_ADDRESS", "")
    if not address or address.split("://")[-1].split(":")[0] in ("127.0.0.1", "localhost"):
        # Ray trades 127.0.0.1 for the host's address unless told the node is local-only; its knob is
        # this variable, read when ray is imported: set it for the node's processes and for this one.
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
        ray._private.ray_constants.ENABLE_RAY_CLUSTER = False
    if address:
        ray.init(address=address, log_to_driver=False)
        return
    tries = tries or RAY_START_TRIES
    for attempt in range(1, tries + 1):  # one local node, everything on loopback
        try:  # address="local": a node of its own, not one a `ray start` on this machine left running
            ray.init(address="local", _node_ip_address="127.0.0.1", include_dashboard=False, log_to_driver=False,
                     num_cpus=max(2, cfg.actor.actors + 2 + cfg.replay.shards) + math.ceil(cfg.train.router_cpus))
            return
        except Exception as e:
            if RAY_START_TIMEOUT not in str(e) or attempt == tries:
                raise
            tqdm.write(f"ray: the local node did not start in time (try {attempt} of {tries}); starting another")
            ray.shutdown()
            _end_children()  # the half-started node holds its ports: a new one beside it never registers


def _descendants() -> set[int]:
    """Every process below this one."""
    below: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])  # the name in () may hold spaces
        except (OSError, IndexError, ValueError):
            continue  # ended meanwhile
        below.setdefault(ppid, []).append(int(stat.parent.name))
    out, todo = set(), list(below.get(os.getpid(), []))
    while todo:
        pid = todo.pop()
        out.add(pid)
        todo += below.get(pid, [])
    return out


def _end_children() -> None:
    """SIGKILL every process below this one: before the run's services start, only a local Ray node's."""
    for pid in _descendants():
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def reap(pids: set[int], grace_s: float = NODE_EXIT_S) -> list[str]:
    """Wait up to `grace_s` for `pids` to end, then SIGKILL the rest; returns their command lines. A local
    Ray node's workers outlive `ray.shutdown()` when one does not see its raylet go (seen after the wire fuzz
    test: four service workers, orphaned, still busy 39 minutes on)."""
    deadline = time.monotonic() + grace_s
    while (left := [p for p in pids if _alive(p)]) and time.monotonic() < deadline:
        time.sleep(0.1)
    killed = []
    for pid in left:
        with contextlib.suppress(OSError):
            killed.append(Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip())
            os.kill(pid, signal.SIGKILL)
    return killed


class Run:
    """The services of one run as Ray actors, polled for progress."""

    def __init__(self, cfg: Config, router: Routers, steps_before: int = 0):
        from services.run.ray_actors import EvaluatorActor, RolloutActor, ServiceActor, remote

        self.cfg, self.paths, self.steps_before = cfg, run_paths(cfg), steps_before
        self.router = router  # the run's routers, one per node (their stats, for tests)
        d, name = to_dict(cfg), cfg.run.name
        # A crashed service is restarted by Ray and comes back from its snapshot / checkpoint;
        # calls made meanwhile wait for it (max_task_retries) instead of failing the run.
        again = {"max_restarts": cfg.train.service_restarts, "max_task_retries": -1}
        self.replays = start_replays(cfg, again)
        wait_placed({f"replay-{i}": r for i, r in enumerate(self.replays)}, cfg.train.placement_timeout_s)
        self.replay = self.replays[0]  # the one server, or shard 0 (the benches and fault tests kill it)
        ray.get([r.stats.remote() for r in self.replays])  # seeded (or restored) and serving before anyone sends
        self.depths, self.depth_model = [], ORACLE_DEPTH
        if cfg.sim.depth_source == "model":  # the paper's setting: the policy sees predicted depth
            self.depths = [remote(ServiceActor, Keys.depth_service(i), name, num_gpus=cfg.ray.depth_gpus,
                                  **again).remote("depth", d, i) for i in range(cfg.depth.servers)]  # actor i: i % K
            self.depth_model = ray.get([s.stats.remote() for s in self.depths])[0]["model"]  # bf16 only with AMX or CUDA
        self.depth = self.depths[0] if self.depths else None  # server 0, the evaluator's
        self.learner = remote(ServiceActor, "learner", name, num_gpus=cfg.ray.learner_gpus,
                              **again).remote("learner", d)
        self.evaluator = remote(EvaluatorActor, "evaluator", name, **again).remote(d, str(self.paths.eval_csv))
        placement = {"resources": {cfg.actor.resource: 1}} if cfg.actor.resource else {}
        self.actors = [remote(RolloutActor, f"actor-{i}", name, max_restarts=cfg.actor.max_restarts,
                              max_task_retries=-1, **placement).remote(d, i, str(self.paths.episodes / f"actor-{i}.csv"))
                       for i in range(cfg.actor.actors)]
        wait_placed({"learner": self.learner, "evaluator": self.evaluator, **{f"depth-{i}": d for i, d in
                     enumerate(self.depths)}, **{f"actor-{i}": a for i, a in enumerate(self.actors)}},
                    cfg.train.placement_timeout_s)
        self.evals: list[dict] = []
        self.last_eval: ray.ObjectRef | None = None

    def poll(self) -> dict:
        actors = ray.get([a.stats.remote() for a in self.actors])
        learner, *replays = ray.get([self.learner.stats.remote(), *(r.stats.remote() for r in self.replays)])
        replay = summed(replays)
        for name, st in (("learner", learner), ("replay", replay), *(("actor", a) for a in actors)):
            if st.get("error"):
                raise RuntimeError(f"{name} failed: {st['error']}")
        return {"env_steps": sum(a["env_steps"] for a in actors) + self.steps_before,
                "updates": learner["updates"], "weight_version": min(a["weight_version"] for a in actors),
                "learner_runtime": learner.get("runtime"),  # device/precision/layout: bf16 only with AMX or CUDA
                "replay_size": replay["size"], "gaps": replay["gaps"], "actors": actors, "replay": replay,
                # training episodes cut at sim.max_episode_steps (this run's actors; a restart counts from 0)
                "timeouts": sum(a["timeouts"] for a in actors)}

    def evaluate(self, env_steps: int, updates: int, **kwargs) -> ray.ObjectRef:
        """An evaluation, started: `ray.get` the ref for its row (the driver keeps polling meanwhile)."""
        self.last_eval = self.evaluator.evaluate.remote(env_steps, updates, **kwargs)
        return self.last_eval

    def halt(self) -> None:
        """Stop collecting and learning at once, in parallel: the actors stop stepping and drain (all they
        sent acknowledged), the learner stops updating, publishes its last weights and checkpoints. The
        replay admits the actors' last chunks first: with the learner gone, the rate limiter would not."""
        ray.get([r.drain.remote() for r in self.replays])
        ray.get([a.stop.remote() for a in self.actors] + [self.learner.stop.remote()])

    def save_replay(self) -> None:
        ray.get([r.stop.remote() for r in self.replays])  # final snapshots, after the actors drained

    def close(self) -> None:
        """Evaluator and depth server down. An evaluator still running episodes (a skipped or abandoned
        evaluation) would take its close only after them: it is killed, its /metrics target removed here."""
        if self.last_eval is not None and not ray.wait([self.last_eval], timeout=0)[0]:
            ray.kill(self.evaluator, no_restart=True)
            if self.cfg.metrics.sd_dir:
                (Path(self.cfg.metrics.sd_dir) / target_file_name(**build(self.cfg).labels("evaluator"))
                 ).unlink(missing_ok=True)
        else:
            ray.get(self.evaluator.close.remote())
        ray.get([s.stop.remote() for s in self.depths])


def wait_placed(actors: dict, timeout_s: float) -> None:
    """Every one of `actors` ({name: handle}) started within `timeout_s` (0: as long as it takes), else a
    RuntimeError naming those Ray could not place: a run whose actors fit no node would sit at 0 env steps."""
    if not timeout_s:
        return
    refs = {a.pid.remote(): name for name, a in actors.items()}
    _, pending = ray.wait(list(refs), num_returns=len(refs), timeout=timeout_s)
    if pending:
        free = {k: round(v, 2) for k, v in sorted(ray.available_resources().items()) if not k.startswith("node:")}
        raise RuntimeError(f"{', '.join(sorted(refs[r] for r in pending))} not started within "
                           f"train.placement_timeout_s={timeout_s:g}: no node has the resources they ask for "
                           f"(free now: {free}); add nodes or CPUs, or ask for less (actor.actors, actor.resource, "
                           "replay.shards, train.router_cpus, ray.*_gpus)")


def start_replays(cfg: Config, options: dict) -> list:
    """The run's replay.shards replay servers as Ray actors: one, `replay`, as ever; or `replay-<i>`, each with
    its shard index and a CPU of its own (a shard is busy all the time, and Ray gives an actor none by default)."""
    from services.run.ray_actors import ServiceActor, remote

    K = cfg.replay.shards
    if K == 1:
        return [remote(ServiceActor, "replay", cfg.run.name, **options).remote("replay", to_dict(cfg))]
    return [remote(ServiceActor, f"replay-{i}", cfg.run.name, num_cpus=1, **options).remote(
        "replay", to_dict(dataclasses.replace(cfg, replay=dataclasses.replace(cfg.replay, shard=i))))
        for i in range(K)]


def summed(stats: list[dict]) -> dict:
    """The replay shards' stats as one server's: counts added up, the first error."""
    if len(stats) == 1:
        return stats[0]
    out = {k: sum(st[k] for st in stats) for k, v in stats[0].items() if isinstance(v, (int, float))}
    return {**out, "error": next((st["error"] for st in stats if st.get("error")), None)}


class Stop:
    """Ctrl-C / SIGTERM while a run is up: the first asks the run to stop, a second skips the final
    evaluation. Handlers only count, so no stop lands in the middle of a checkpoint or snapshot."""

    def __init__(self):
        self.count = 0
        self.event = threading.Event()

    def __call__(self, signum=None, frame=None) -> None:
        self.count += 1
        self.event.set()
        if self.count == 1:
            print(f"\nstopping ({signal.Signals(signum).name if signum else 'asked'}): collection and learning halt "
                  "now, then checkpoint and snapshot; Ctrl-C again skips the final evaluation", file=sys.stderr)

    def installed(self) -> contextlib.AbstractContextManager["Stop"]:
        return signals_to(self)


@contextlib.contextmanager
def running(cfg: Config, steps_before: int = 0, stop: Stop | None = None) -> Iterator[Run]:
    """Ray, the routers and every service of the run; torn down on exit, whatever happened. `stop` takes
    SIGINT/SIGTERM from just after ray.init, which installs a SIGTERM handler of its own that would end
    the driver uncleanly."""
    before = _descendants()
    init_ray(cfg)
    try:
        routers, cfg = start_routers(cfg)  # the driver holds no Zenoh session: Ray actors, one a node
        with stop.installed() if stop is not None else contextlib.nullcontext():
            yield Run(cfg, routers, steps_before)
    finally:
        node = _descendants() - before  # a local node's processes (none when joining a cluster)
        ray.shutdown()  # the routers go with it, after the services closed their sessions
        if killed := reap(node):
            log.warning("%d processes of the local Ray node outlived ray.shutdown() by %.0f s, killed: %s",
                        len(killed), NODE_EXIT_S, killed)


class Progress:
    """The run's progress bar: env steps against `train.total_env_steps`, or elapsed against
    `train.max_minutes` when only time limits the run; tqdm gives the rate and the ETA."""

    def __init__(self, cfg: Config, before: int, t0: float):
        t = cfg.train
        self.by_time, self.t0 = bool(t.max_minutes and not t.total_env_steps), t0
        if self.by_time:
            self.bar = tqdm(total=round(60 * t.max_minutes), unit="s", desc="elapsed",
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s "
                                       "[{elapsed}<{remaining}{postfix}]")
            self.bar.start_t -= time.monotonic() - t0  # its clock from the run's start, as `n` is
        else:
            self.bar = tqdm(total=t.total_env_steps or None, initial=before, unit="step", desc="env steps")
        self.limit_s = 60 * t.max_minutes

    def update(self, stats: dict, evaluating: bool, last_success: float) -> None:
        elapsed = time.monotonic() - self.t0
        self.bar.n = min(elapsed, self.bar.total) if self.by_time else stats["env_steps"]
        post = {"steps": stats["env_steps"]} if self.by_time else {}
        if self.limit_s and not self.by_time:
            post["time_left"] = f"{max(0.0, self.limit_s - elapsed) / 60:.1f}min"
        post.update(updates=stats["updates"], version=stats["weight_version"], timeouts=stats["timeouts"],
                    eval_success=last_success)
        if evaluating:
            post["eval"] = "running"
        self.bar.set_postfix(post, refresh=False)
        self.bar.refresh()


def _drive(run: Run, cfg: Config, t0: float, before: int, stop: Stop) -> ray.ObjectRef | None:
    """The progress loop: poll, evaluate every `actor.eval_every_steps` (the loop goes on while the
    evaluator works), until the limits or a stop; returns the evaluation still running, if any."""
    next_eval = (before // cfg.actor.eval_every_steps + 1) * cfg.actor.eval_every_steps
    progress, pending = Progress(cfg, before, t0), None
    stats = run.poll()
    try:
        while not stop.count and not _done(cfg, stats["env_steps"], t0):
            stop.event.wait(cfg.train.poll_s)
            stats = run.poll()
            save_progress(run.paths.progress, stats, since=before)
            if pending is not None and ray.wait([pending], timeout=0)[0]:
                row = ray.get(pending)
                run.evals.append(row)
                progress.bar.write(f"eval @ {row['env_steps']} steps: success {row['success_rate']:.0%}, "
                                   f"return {row['mean_return']:.1f}")
                pending = None
            if pending is None and stats["env_steps"] >= next_eval:
                pending = run.evaluate(stats["env_steps"], stats["updates"])
                next_eval += cfg.actor.eval_every_steps
            progress.update(stats, pending is not None, run.evals[-1]["success_rate"] if run.evals else float("nan"))
    finally:
        progress.bar.close()
    return pending


def save_progress(path: Path, stats: dict, saved: bool = False, since: int = 0) -> None:
    """The run's env steps and updates so far, replaced atomically at every poll (not only at a stop):
    a run killed outright (SIGKILL, power loss) resumes counting from its last poll, not from its last
    stop, so its env-step budget still holds (within one poll's steps). `saved`: written by a stop,
    after the learner's checkpoint and the replay's snapshot of this very count.

    `learner_runtimes`: [env steps from, the learner's device/precision/layout] for each stretch on
    another runtime than the one before (`since`: this sitting's first env step): a run resumed on a
    machine without AMX goes on in fp32, and its results say so."""
    runtimes = _runtimes(path)
    if (rt := stats.get("learner_runtime")) and (not runtimes or runtimes[-1][1] != rt):
        runtimes.append([since, rt])
    atomic_write_bytes(path, json.dumps({"env_steps": stats["env_steps"], "updates": stats["updates"],
                                         "saved": saved, "learner_runtimes": runtimes}).encode())


def _runtimes(path: Path) -> list[list]:
    """The runtime history progress.json holds; [] when there is none (a run older than it, or no file)."""
    try:
        found = json.loads(path.read_text()).get("learner_runtimes")
    except (OSError, ValueError, AttributeError):
        return []
    ok = isinstance(found, list) and all(isinstance(e, list) and len(e) == 2 and isinstance(e[0], int)
                                         and isinstance(e[1], str) for e in found)
    return found if ok else []


def _done(cfg: Config, steps: int, t0: float) -> bool:
    t = cfg.train
    return (t.total_env_steps and steps >= t.total_env_steps) or (t.max_minutes and time.monotonic() - t0
                                                                  >= 60 * t.max_minutes)


def _unless_stopped(ref: ray.ObjectRef, stop: Stop) -> dict | None:
    """The evaluation's row, or None when another Ctrl-C comes first (or came already)."""
    if stop.count >= 2:
        return None
    seen = stop.count
    while not ray.wait([ref], timeout=0.5)[0]:
        if stop.count > seen:
            return None
    return ray.get(ref)


def final_evaluation(run: Run, stats: dict, stop: Stop, pending: ray.ObjectRef | None = None) -> dict | None:
    """The periodic evaluation still running when the run stopped, then `actor.final_eval_episodes`
    episodes of the final policy (the learner's last weights; with actor.critic_choice, its last checkpoint,
    the critic choosing) on the `standard` suite, written to `final_eval.json`; None when a second Ctrl-C
    skips them."""
    from services.learner.checkpoint import list_checkpoints

    if pending is not None and (row := _unless_stopped(pending, stop)) is not None:
        run.evals.append(row)
    episodes = run.cfg.actor.final_eval_episodes
    if stop.count < 2:
        tqdm.write(f"final evaluation: {episodes} episodes of update {stats['updates']} (Ctrl-C skips it)")
        # the critic is in the checkpoint, not in the broadcast weights: the halt's, at update stats["updates"]
        ckpt = str(list_checkpoints(run.paths.checkpoints)[0]) if run.cfg.actor.critic_choice else None
        ref = run.evaluate(stats["env_steps"], stats["updates"], min_version=stats["updates"], suite="standard",
                           episodes=episodes, episodes_csv=str(run.paths.final_episodes), checkpoint=ckpt)
        if (row := _unless_stopped(ref, stop)) is not None:
            row = {**row, "episodes": episodes, "learner_runtime": stats.get("learner_runtime"),
                   "depth_model": run.depth_model}  # what the evaluated episodes saw: bf16 depth differs from fp32
            run.paths.final_eval.write_text(json.dumps(row, indent=1))
            run.evals.append(row)
            return row
    tqdm.write("final evaluation skipped (second Ctrl-C or SIGTERM); the checkpoint and the snapshot are saved")
    return None


def finish(run: Run, t0: float, stop: Stop | None = None, pending: ray.ObjectRef | None = None) -> dict:
    """Halt collection and learning, save (learner checkpoint, replay snapshot, progress), then the final
    evaluation, which a second Ctrl-C skips."""
    stop = stop or Stop()
    routers = run.router.stats()  # while every service is connected
    run.halt()
    depth = ray.get([s.stats.remote() for s in run.depths])  # after the actors' last requests
    stats = run.poll()
    run.save_replay()
    save_progress(run.paths.progress, stats, saved=True, since=run.steps_before)
    final = final_evaluation(run, stats, stop, pending)
    run.close()
    return {"run_dir": str(run.paths.root), "env_steps": stats["env_steps"], "updates": stats["updates"],
            "replay_gaps": stats["gaps"], "replay_duplicates": stats["replay"]["duplicates"],
            "evaluations": len(run.evals), "train_timeouts": stats["timeouts"],
            "rows_sent": sum(a["rows_sent"] for a in stats["actors"]),
            "rows_stored": stats["replay"]["agent_rows_total"],
            "seqs": {a["actor"]: [a["next_seq"] - 1, a["acked"]] for a in stats["actors"]},
            "actor_nodes": [a["node"] for a in stats["actors"]],
            "driver_node": ray.get_runtime_context().get_node_id(), "driver_pid": os.getpid(),
            "routers": routers, "actor_routers": [a["router"] for a in stats["actors"]],
            "depth_frames": [d["frames"] for d in depth],  # each depth server's (depth.servers)
            "last_eval": run.evals[-1] if run.evals else None, "final_eval_skipped": final is None,
            "wall_s": round(time.monotonic() - t0, 1)}


def train(cfg: Config) -> dict:
    """Run until `train.total_env_steps` / `train.max_minutes` or Ctrl-C / SIGTERM; returns a summary."""
    from services.plots import plot_run

    progress = run_paths(cfg).progress
    before = json.loads(progress.read_text())["env_steps"] if progress.exists() else 0
    t0 = time.monotonic()
    stop = Stop()
    with running(cfg, before, stop) as run:
        pending = _drive(run, cfg, t0, before, stop)
        summary = finish(run, t0, stop, pending)
    plot_run(run_dir(cfg))
    return summary
