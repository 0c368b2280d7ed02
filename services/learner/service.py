"""The learner service: pull batches, update, send priorities, broadcast weights, checkpoint.

    python -m services.learner [--preset NAME] [section.key=value ...]

The loop reads a `BatchSource` (the Zenoh replay client with prefetching in production, an
in-process table in tests), so the update never waits when a batch is ready. Weights go out
on `learner/weights` as a wire `weights` message whose `version` is the update step (monotonic
across restarts, since the step is checkpointed), and with `learner.policy_ema_decay` the policy
average's on `learner/weights/average`, which the evaluator drives. Checkpoints are written every
`learner.checkpoint_every` updates and on SIGTERM; on start the newest good one is restored.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import threading
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
import zenoh

from common import metrics as M
from common.build import Built, RunPaths, build
from common.config import Config, LearnerConfig
from common.health import declare_stats
from common.spec import Spec
from common.transport import Keys, close_session, latest_value_publisher, open_session, reliable_publisher, weights_key
from common.wire import Schemas, WireError, encode, seal
from services.learner.checkpoint import restore_latest, save_checkpoint
from services.learner.feed import Feeder, Staged
from services.learner.sac import (GRAD_NETWORKS, METRIC_NAMES, TD_QUANTILES, LearnerState, StageTimer, UpdateMetrics,
                                  export_policy, make_learner_state, update)
from services.replay.client import Prefetcher, ReplayClient, ReplayNotReady
from services.replay.shards import ShardedReplayClient

log = logging.getLogger("sesa.learner")
STOP_POLL_S = 0.2  # how often a learner waiting for a batch looks at its stop event


class BatchSource:
    """Batches from a replay client (Zenoh or in-process), `depth` sample queries kept in flight once
    `start` says how many batches the learner's restored state has consumed, each staged for the learner's
    device in the prefetch thread (services/learner/feed.py)."""

    def __init__(self, client, batch_size: int, depth: int):
        self.client, self.batch_size, self.depth = client, batch_size, depth
        self.prefetch: Prefetcher | None = None

    def start(self, consumed_batches: int, feeder: Feeder) -> None:
        # The samples behind the restored state, for the replay's rate limiter (services/replay/client.Prefetcher).
        self.prefetch = Prefetcher(self.client, self.batch_size, depth=self.depth,
                                   drawn=consumed_batches * self.batch_size, prepare=feeder.stage)

    def next_batch(self, timeout_s: float) -> Staged:
        if self.prefetch is None:
            raise RuntimeError("BatchSource.start() first: the learner says what its restored state consumed")
        return self.prefetch.get(timeout_s)

    def update_priorities(self, keys: np.ndarray, priorities: np.ndarray) -> None:
        self.client.update_priorities(keys, priorities)

    def expert_rows(self) -> int:
        """E, the size of the replay's expert region: keys [0, E) are expert rows (services/replay/table.py)."""
        return int(self.client.stats()["expert_rows"])

    def close(self) -> None:
        if self.prefetch is not None:
            self.prefetch.close()


class WeightPublisher:
    """The weight broadcast: latest-value messages, which a receiver that stopped reading misses rather than
    holding up the router (common/transport.latest_value_publisher); the run's final weights, which its last
    evaluation waits for, go once more as a blocking message (`publish_final`). With `average`
    (learner.policy_ema_decay), the policy average goes beside them on `weights_average`, same version."""

    def __init__(self, session: zenoh.Session, schemas: Schemas, keys: Keys, variant: str, sign_key: bytes | None,
                 average: bool = False):
        self.schema, self.variant, self.key = schemas["weights"], variant, sign_key
        topics = [(keys.weights, False)] + ([(keys.weights_average, True)] if average else [])
        self.pubs = [(latest_value_publisher(session, k), reliable_publisher(session, k), avg) for k, avg in topics]

    def _message(self, state: LearnerState, average: bool) -> bytes:
        raw = encode(self.schema, {"version": state.step, "variant": self.variant,
                                   "params": export_policy(state, average)})
        return raw if self.key is None else seal(raw, self.key)  # signed: actors drop what does not verify

    def publish(self, state: LearnerState) -> int:
        for pub, _, average in self.pubs:
            pub.put(self._message(state, average))
        return state.step

    def publish_final(self, state: LearnerState) -> None:
        """The last weights again, not to be dropped (a listener ignores a version it already has)."""
        for _, final, average in self.pubs:
            final.put(self._message(state, average))


# ---- diagnostics: one row per logging interval (docs/LEARNER.md) ---------------------------

# column -> (TensorBoard tag, Prometheus gauge or None, its labels): the one map of the three sinks
DIAGNOSTICS: dict[str, tuple[str, M.MetricDef | None, dict[str, str]]] = {
    **{f"loss_{n}": (f"loss/{n}", M.LEARNER_LOSS, {"loss": n}) for n in ("critic", "actor", "alpha", "bc", "barrier")},
    "bc_share": ("batch/bc_share", M.LEARNER_BC_SHARE, {}),
    "barrier_share": ("batch/barrier_share", M.LEARNER_BARRIER_SHARE, {}),
    "alpha": ("policy/alpha", M.LEARNER_ALPHA, {}),
    "entropy": ("policy/entropy", M.LEARNER_ENTROPY, {}),
    "q_mean": ("q/mean", M.LEARNER_Q, {"stat": "mean"}),
    "q_max": ("q/max", M.LEARNER_Q, {"stat": "max"}),
    "target_q_mean": ("q/target_mean", M.LEARNER_Q, {"stat": "target_mean"}),
    **{f"td_abs_{s}": (f"td_abs/{s}", M.LEARNER_TD_ERROR, {"stat": s}) for s in ("mean", *TD_QUANTILES)},
    **{f"grad_norm_{n}": (f"grad_norm/{n}", M.LEARNER_GRAD_NORM, {"network": n}) for n in GRAD_NETWORKS},
    "expert_ratio": ("batch/expert_ratio", M.LEARNER_EXPERT_RATIO, {}),
    "updates_per_s": ("learner/updates_per_s", None, {}),  # Prometheus has it: rate(sesa_learner_updates_total)
}
LOG_FIELDS = ("step", "wall_s", "updates", "refused", *DIAGNOSTICS)


_MAX_COLUMNS = [i for i, k in enumerate(METRIC_NAMES) if k.endswith("_max")]  # they keep the largest value


class IntervalStats:
    """One logging interval's update metrics, summed; `row()` is their mean over the applied updates
    (a refused update's numbers are not a step that happened), `*_max` columns the largest.

    The sums stay on the update's device, in float64 (the float sums of the values read back, to the bit), so
    an interval costs one read, in `row()`."""

    def __init__(self):
        self.t0 = time.monotonic()
        self.acc: torch.Tensor | None = None  # per METRIC_NAMES: the sum, or for *_max the largest
        self.updates = self.refused = self.items = self.expert = 0

    def add(self, metrics: Mapping, expert: int | None, items: int) -> None:
        if expert is not None:  # None: the replay's expert region size is not known (yet)
            self.expert, self.items = self.expert + expert, self.items + items
        if metrics["refused"]:
            self.refused += 1
            return
        self.updates += 1
        values = (metrics.vector.double() if isinstance(metrics, UpdateMetrics)
                  else torch.tensor([metrics[k] for k in METRIC_NAMES], dtype=torch.float64))
        if self.acc is None:
            self.acc = values.clone()
            return
        summed = self.acc + values
        for i in _MAX_COLUMNS:  # integer indexing: views, no index tensor to copy to the device
            summed[i] = torch.fmax(self.acc[i], values[i])
        self.acc = summed

    def row(self, step: int, wall_s: float) -> dict[str, float]:
        n, dt = self.updates, time.monotonic() - self.t0
        acc = dict(zip(METRIC_NAMES, self.acc.tolist())) if self.acc is not None else dict.fromkeys(METRIC_NAMES)
        means = {k: (v if k.endswith("_max") else v / n) if n else math.nan for k, v in acc.items()}
        return {"step": step, "wall_s": round(wall_s, 3), "updates": n, "refused": self.refused, **means,
                "expert_ratio": self.expert / self.items if self.items else math.nan,
                "updates_per_s": n / dt if dt > 0 else math.nan}


class EventFile:
    """A TensorBoard event file, written in the caller's thread (tensorboardX's EventsWriter).

    Not tensorboardX's SummaryWriter: it hands events to a writer thread through a bounded queue,
    so once that thread died on a write error (a full disk) the learner would block on the queue;
    here a failed write raises where the learner catches it. One event holds a row's scalars.
    """

    def __init__(self, logdir: Path, step: int):
        from tensorboardX.event_file_writer import EventsWriter  # only a learner that writes needs it
        from tensorboardX.proto.event_pb2 import Event, SessionLog
        from tensorboardX.proto.summary_pb2 import Summary

        self._Event, self._Summary = Event, Summary
        logdir.mkdir(parents=True, exist_ok=True)
        # suffix: a learner restarted within the same second on the same host gets a file of its own
        self._w = EventsWriter(str(logdir / "events"), f".{os.getpid()}.{time.time_ns() % 10**9}")
        # A START just past the resumed step: TensorBoard drops the earlier files' points from it on,
        # the updates the restored checkpoint undid (logged again as training repeats them)
        start = SessionLog(status=SessionLog.START)
        self._w.write_event(Event(wall_time=time.time(), step=step + 1, session_log=start))
        self._w.flush()

    def write(self, step: int, scalars: dict[str, float]) -> None:
        values = [self._Summary.Value(tag=tag, simple_value=v) for tag, v in scalars.items()]
        self._w.write_event(self._Event(wall_time=time.time(), step=step, summary=self._Summary(value=values)))
        self._w.flush()

    def close(self) -> None:
        self._w.close()


class ExpertCounter:
    """The expert items of a batch, by key: ids [0, E) are the replay's expert region. E comes from
    the replay's stats, asked at most once per logging interval until it answers; it never changes
    in a run (a snapshot of another layout is refused)."""

    def __init__(self, source: BatchSource):
        self.source, self.rows, self.asked_in, self.warned = source, None, None, False

    def __call__(self, keys: np.ndarray, interval: int) -> int | None:
        if self.rows is None and self.asked_in != interval:
            self.asked_in = interval
            try:
                self.rows = self.source.expert_rows()
            except (TimeoutError, WireError, KeyError) as e:
                if not self.warned:
                    log.warning("learner diagnostics: no expert region size from the replay (%r); "
                                "expert_ratio stays empty until it answers", e)
                    self.warned = True
        return None if self.rows is None else int(np.count_nonzero(np.asarray(keys) < self.rows))


def _upgrade_header(path: Path) -> None:
    """A learner.csv a resumed run appends to, written by a version with other columns (a diagnostic added
    since): rewritten once under LOG_FIELDS, its old rows' missing cells empty, so new rows do not land under
    another column's name. A column LOG_FIELDS no longer has is kept, last."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows, header = list(reader), reader.fieldnames or []
    if tuple(header[:len(LOG_FIELDS)]) == LOG_FIELDS:  # up to date, or upgraded already (retired columns last)
        return
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, [*LOG_FIELDS, *(h for h in header if h not in LOG_FIELDS)], restval="")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)  # whole or not at all: a crash here leaves the old file
    log.info("%s: columns brought up to this version's (%d rows kept)", path, len(rows))


class DiagnosticsLog:
    """Interval rows to the run's learner.csv, TensorBoard event files and the Prometheus gauges.

    Neither file sink may stop the learner: one that cannot be written (a read-only run directory,
    a container without the runs volume, a full disk) is dropped with one warning, and the rest go on.
    """

    def __init__(self, paths: RunPaths, metrics: M.Metrics, tensorboard: bool, step: int):
        self.metrics, self.csv_path, self.tb_dir = metrics, paths.learner_csv, paths.tensorboard
        self._csv = self._tb = None
        try:
            self.csv_path.parent.mkdir(parents=True, exist_ok=True)
            new = not self.csv_path.exists() or self.csv_path.stat().st_size == 0
            if not new:
                _upgrade_header(self.csv_path)
            self._csv_file = open(self.csv_path, "a", newline="")  # appended across restarts, like the actors'
            self._csv = csv.DictWriter(self._csv_file, LOG_FIELDS)
            if new:
                self._csv.writeheader()
                self._csv_file.flush()
        except OSError as e:
            self._drop("csv", e)
        if tensorboard:
            try:
                self._tb = EventFile(self.tb_dir, step)
            except (OSError, ImportError) as e:
                self._drop("tensorboard", e)

    def _drop(self, sink: str, e: BaseException) -> None:
        """Warn once and stop writing to `sink`: the diagnostics must never cost the learner its run."""
        where = self.csv_path if sink == "csv" else self.tb_dir
        log.warning("learner diagnostics: cannot write %s (%s); the learner goes on without it", where, e)
        if sink == "csv":
            self._csv = None
        else:
            self._tb = None

    def write(self, row: dict[str, float]) -> None:
        for name, (_, gauge, labels) in DIAGNOSTICS.items():
            if gauge is not None and math.isfinite(row[name]):  # NaN: no such value (fixed alpha, no batches)
                self.metrics(gauge, **labels).set(row[name])
        if self._csv is not None:
            try:
                self._csv.writerow({k: f"{v:.7g}" if isinstance(v, float) else v for k, v in row.items()})
                self._csv_file.flush()
            except OSError as e:
                self._drop("csv", e)
        if self._tb is not None:
            try:
                self._tb.write(int(row["step"]), {tag: row[name] for name, (tag, _, _) in DIAGNOSTICS.items()
                                                  if math.isfinite(row[name])})
            except OSError as e:
                self._drop("tensorboard", e)

    def close(self) -> None:
        if self._csv is not None:
            self._csv_file.close()
            self._csv = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None


class Learner:
    """The loop, transport-free: a `BatchSource` in, a `publish(state)` callable out."""

    def __init__(self, lc: LearnerConfig, spec: Spec, paths: RunPaths, source: BatchSource, publish,
                 metrics: M.Metrics, seed: int):
        self.lc, self.source, self.publish, self.metrics = lc, source, publish, metrics
        self.checkpoints = paths.checkpoints
        if lc.threads:
            torch.set_num_threads(lc.threads)
        self.state = make_learner_state(spec, lc, seed=seed)
        self.timer = StageTimer(self.state.runtime.device)
        self.feeder = Feeder(self.state.runtime.device)
        path, _ = restore_latest(self.checkpoints, self.state)
        self.resumed_from = path
        if path:
            log.info("resumed from %s at update %d", path, self.state.step)
        source.start(self.state.step + self.state.skipped, self.feeder)  # a refused update consumed its batch too
        self.version = -1
        self.t_start, self.interval, self.logged = time.monotonic(), IntervalStats(), self.state.step
        self.expert_items = ExpertCounter(source)
        self.diagnostics = DiagnosticsLog(paths, self.metrics, lc.tensorboard, self.state.step)

    def checkpoint(self) -> Path:
        path = save_checkpoint(self.checkpoints, self.state)
        log.info("checkpoint %s", path)
        return path

    def step(self, timeout_s: float = 5.0, stop: threading.Event | None = None) -> dict | None:
        """One update from the next batch; None when no batch came within `timeout_s` or `stop` was set
        meanwhile (a stopped run's actors send nothing more: waiting out the timeout would only delay it)."""
        t0 = time.perf_counter()
        deadline = t0 + timeout_s
        while True:
            try:
                staged = self.source.next_batch(min(STOP_POLL_S, max(0.0, deadline - time.perf_counter())))
                break
            except TimeoutError as e:
                if stop is not None and stop.is_set():
                    return None
                if time.perf_counter() >= deadline:
                    log.warning("no batch: %s", e)
                    return None
        self.metrics(M.LEARNER_BATCH_WAIT).observe(time.perf_counter() - t0)
        expert = self.expert_items(staged.key, self.logged)
        batch = self.feeder.take(staged, self.expert_items.rows)
        self.state, out, priorities = update(self.state, batch, self.timer)
        if not self.timer.pending:  # on CPU every update; a CUDA timer's events wait for a logging step
            self._count_stage_seconds()
        if priorities is None:
            self.metrics(M.LEARNER_SKIPPED).inc()
        else:
            self.source.update_priorities(staged.key, priorities)
            self.metrics(M.LEARNER_UPDATES).inc()
        self.interval.add(out, expert, len(staged.key))
        cfg = self.lc
        if self.state.step % cfg.log_every == 0 and self.state.step != self.logged:
            self.log_interval()
        if self.state.step % cfg.publish_every == 0 and self.state.step != self.version:
            self.version = self.publish(self.state)
            self.metrics(M.LEARNER_WEIGHT_VERSION).set(self.version)
        if cfg.checkpoint_every and self.state.step % cfg.checkpoint_every == 0 and priorities is not None:
            self.checkpoint()
        return out

    def _count_stage_seconds(self) -> None:
        for stage, seconds in self.timer.read().items():
            self.metrics(M.LEARNER_STAGE_SECONDS, stage=stage).inc(seconds)

    def log_interval(self) -> dict[str, float]:
        """The interval's row to learner.csv, TensorBoard and the gauges; a new interval begins."""
        self._count_stage_seconds()
        row = self.interval.row(self.state.step, time.monotonic() - self.t_start)
        self.diagnostics.write(row)
        self.interval, self.logged = IntervalStats(), self.state.step
        return row

    def run(self, stop: threading.Event) -> None:
        """Until `stop` or `learner.max_updates`; always leaves a checkpoint behind."""
        limit = self.lc.max_updates
        try:
            while not stop.is_set() and (limit == 0 or self.state.step < limit):
                self.step(stop=stop)
            if self.state.step != self.version:  # the final policy, for the run's last evaluation
                self.version = self.publish(self.state)
        finally:
            try:
                self.checkpoint()
            finally:
                if self.interval.updates or self.interval.refused:  # the last, partial interval
                    self.log_interval()
                self.diagnostics.close()


def learner_from(cfg: Config, source: BatchSource, publish, built: Built | None = None,
                 metrics: M.Metrics | None = None) -> Learner:
    """The learner of `cfg` on `source`, resumed from the run's last good checkpoint if there is one."""
    built = built or build(cfg)
    return Learner(cfg.learner, built.spec, built.paths, source, publish, metrics or built.metrics("learner"),
                   cfg.run.seed)


class OneServer:
    """The one replay server's client, with `sesa_replay_shard_up{shard="0"}` set by whether it answers, as the
    sharded client sets each shard's: the dashboard's panel reads one metric at any replay.shards."""

    def __init__(self, client: ReplayClient, metrics: M.Metrics):
        self.client, self.up = client, metrics(M.REPLAY_SHARD_UP, shard="0")

    def sample(self, *args, **kwargs):
        try:
            batch = self.client.sample(*args, **kwargs)
        except ReplayNotReady:  # it answered: up, not yet ready
            self.up.set(1)
            raise
        except TimeoutError:
            self.up.set(0)
            raise
        self.up.set(1)
        return batch

    def __getattr__(self, name: str):  # update_priorities, stats, ...: the client's own
        return getattr(self.client, name)


def replay_client(cfg: Config, session: zenoh.Session, built: Built, metrics: M.Metrics):
    """The replay server's client, or with replay.shards > 1 the shards' drawn as one table."""
    K = cfg.replay.shards
    if K == 1:
        return OneServer(ReplayClient(session, built.keys, built.spec), metrics)
    keys = Keys(cfg.run.name)
    return ShardedReplayClient([ReplayClient(session, keys.for_shard(i, K), built.spec) for i in range(K)],
                               cfg.replay, metrics, cfg.run.seed)


class LearnerService:
    """The whole service: Zenoh session, replay client with prefetching, learner, /metrics."""

    def __init__(self, cfg: Config):
        built = build(cfg)
        self.metrics = built.metrics("learner")
        self.http = self.metrics.serve(cfg.metrics)
        log.info("metrics at %s", self.http.url)
        self.session = open_session(cfg.transport)
        client = replay_client(cfg, self.session, built, self.metrics)
        self.source = BatchSource(client, cfg.learner.batch_size, cfg.learner.prefetch)
        self.publisher = WeightPublisher(self.session, built.schemas, built.keys, cfg.learner.variant,
                                         weights_key(cfg.transport), average=cfg.learner.policy_ema_decay > 0)
        self.learner = learner_from(cfg, self.source, self.publisher.publish, built, self.metrics)
        self.health = declare_stats(self.session, built.keys, "learner", self.stats)
        log.info("learner %s on %s, step %d", cfg.learner.variant, self.learner.state.runtime.describe(),
                 self.learner.state.step)

    def stats(self) -> dict:
        st = self.learner.state
        return {"updates": st.step, "skipped": st.skipped, "weight_version": self.learner.version,
                "alpha": st.alpha, "runtime": st.runtime.describe()}

    def run(self, stop: threading.Event) -> None:
        try:
            self.learner.run(stop)
            self.publisher.publish_final(self.learner.state)
        finally:
            self.health.undeclare()
            self.source.close()
            if isinstance(self.source.client, ShardedReplayClient):
                self.source.client.close()
            close_session(self.session)
            self.http.close()


def serve(cfg: Config, stop: threading.Event) -> None:
    LearnerService(cfg).run(stop)
