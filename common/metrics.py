"""Metric names (defined once, here) and the `/metrics` endpoint helper.

Names follow Prometheus conventions: `sesa_` prefix, base units (`_seconds`, `_bytes`),
`_total` for counters. Every metric carries `run`, `service` and `instance` labels so one
Prometheus (and one dashboard, with its run picker) tells the processes, and the runs sharing
a Prometheus or a Ray cluster, apart.
"""

from __future__ import annotations

import itertools
import json
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import prometheus_client as pc

from common.config import MetricsConfig
from common.durable import atomic_write_bytes

BASE_LABELS = ("run", "service", "instance")
LATENCY_BUCKETS = (1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 0.5, 1.0, 2.5)


@dataclass(frozen=True)
class MetricDef:
    name: str
    kind: str  # "counter" | "gauge" | "histogram"
    help: str
    labels: tuple[str, ...] = ()
    buckets: tuple[float, ...] | None = None

    def __post_init__(self):
        if not self.name.startswith("sesa_"):
            raise ValueError(f"metric {self.name!r} must start with sesa_")
        if (self.kind == "counter") != self.name.endswith("_total"):
            raise ValueError(f"metric {self.name!r}: counters, and only counters, end in _total")


# The simulator / rollout side.
PROCESS_START = MetricDef("sesa_process_start_time_seconds", "gauge",
                          "when this process's metrics began (Unix time): a new value for the same run, service "
                          "and instance is a restart, however soon its counters pass their old values")
ENV_STEPS = MetricDef("sesa_env_steps_total", "counter", "environment steps taken")
EPISODES = MetricDef("sesa_episodes_total", "counter", "episodes finished, by outcome", ("outcome",))
ENV_STEP_SECONDS = MetricDef("sesa_env_step_seconds", "histogram", "wall time of one env step",
                             buckets=LATENCY_BUCKETS)
ACTOR_RETURN = MetricDef("sesa_actor_episode_return", "gauge", "return of the actor's last finished episode")
ACTOR_DEPTH_SECONDS = MetricDef("sesa_actor_depth_roundtrip_seconds", "histogram",
                                "time to turn one step's RGB frames into depth maps", buckets=LATENCY_BUCKETS)
ACTOR_WEIGHT_VERSION = MetricDef("sesa_actor_weight_version", "gauge", "version of the weights the actor acts with")
ACTOR_WEIGHT_AGE = MetricDef("sesa_actor_weight_age_seconds", "gauge",
                             "policy lag: seconds since the weights the actor acts with arrived")
ACTOR_RESENT = MetricDef("sesa_actor_resent_chunks_total", "counter",
                         "chunks sent again because the replay server had not stored them (restart, loss)")
ACTOR_SHIELD_OVERRIDES = MetricDef("sesa_actor_shield_overrides_total", "counter",
                                   "exploration actions the safety layer replaced (actor.shield)")
ACTOR_ACK_WAIT = MetricDef("sesa_actor_ack_wait_seconds", "histogram",
                           "time an actor waited for acknowledgements (replay backpressure)", buckets=LATENCY_BUCKETS)
# The evaluator.
EVAL_VALUE = MetricDef("sesa_eval_value", "gauge",
                       "last evaluation, by value (return, success_ratio, collision_ratio, path_length_meters, spl)",
                       ("value",))
# The wire (every endpoint).
WIRE_REJECTS = MetricDef("sesa_wire_rejects_total", "counter", "messages rejected, by endpoint and reason",
                         ("endpoint", "reason"))
WIRE_BYTES = MetricDef("sesa_wire_received_bytes_total", "counter", "payload bytes received, by endpoint",
                       ("endpoint",))

# The replay server.
REPLAY_ITEMS = MetricDef("sesa_replay_items", "gauge", "sampleable items, by region (expert, agent)", ("region",))
REPLAY_ROWS = MetricDef("sesa_replay_inserted_rows_total", "counter", "agent rows inserted")
REPLAY_SAMPLED = MetricDef("sesa_replay_sampled_items_total", "counter", "items handed out in batches")
REPLAY_GAPS = MetricDef("sesa_replay_sequence_gaps_total", "counter", "chunks missing between a sender's sequence numbers")
REPLAY_DUPLICATES = MetricDef("sesa_replay_duplicates_total", "counter", "chunks received twice and dropped")
REPLAY_OUT_OF_ORDER = MetricDef("sesa_replay_out_of_order_total", "counter",
                                "chunks that arrived ahead of a missing one; not stored, their sender resends")
REPLAY_PRIORITY_UPDATES = MetricDef("sesa_replay_priority_updates_total", "counter",
                                    "priority updates, by outcome (applied, stale)", ("outcome",))
REPLAY_QUEUE = MetricDef("sesa_replay_insert_queue_depth", "gauge", "insert chunks waiting to be stored")
REPLAY_INSERT_WAIT = MetricDef("sesa_replay_insert_wait_seconds", "histogram",
                               "time an insert waited for the rate limiter", buckets=LATENCY_BUCKETS)
REPLAY_SAMPLE_SECONDS = MetricDef("sesa_replay_sample_seconds", "histogram",
                                  "time to answer a sample query (wait + draw + encode)", buckets=LATENCY_BUCKETS)
REPLAY_SHARD_UP = MetricDef("sesa_replay_shard_up", "gauge", "1 while the learner's sampler draws from replay "
                            "shard <shard> (replay.shards > 1), 0 while it is down", ("shard",))
REPLAY_SNAPSHOT_SECONDS = MetricDef("sesa_replay_snapshot_seconds", "histogram", "time to write a snapshot",
                                    buckets=(0.01, 0.1, 0.5, 1, 2.5, 5, 10, 30, 60, 120))

# The learner.
LEARNER_UPDATES = MetricDef("sesa_learner_updates_total", "counter", "SAC updates applied")
LEARNER_SKIPPED = MetricDef("sesa_learner_skipped_updates_total", "counter",
                            "updates refused because a loss or gradient was not finite")
LEARNER_BATCH_WAIT = MetricDef("sesa_learner_batch_wait_seconds", "histogram",
                               "time the update loop waited for a batch", buckets=LATENCY_BUCKETS)
# The learning diagnostics: set once per logging interval (learner.log_every updates) to the interval's
# mean over its applied updates (max: the largest), the numbers of that interval's row of learner.csv.
LEARNER_LOSS = MetricDef("sesa_learner_loss", "gauge", "loss, by loss (critic, actor, alpha, bc, barrier)", ("loss",))
LEARNER_ALPHA = MetricDef("sesa_learner_alpha", "gauge", "entropy temperature alpha")
LEARNER_ENTROPY = MetricDef("sesa_learner_policy_entropy", "gauge", "policy entropy estimate -E[log pi] of the batches")
LEARNER_Q = MetricDef("sesa_learner_q_value", "gauge",
                      "Q1(s, a) on the batches and the soft target y, by stat (mean, max, target_mean)", ("stat",))
LEARNER_TD_ERROR = MetricDef("sesa_learner_td_error_abs", "gauge",
                             "|TD error| per item (its new priority), by stat (mean, p50, p90, p99 of each batch)",
                             ("stat",))
LEARNER_GRAD_NORM = MetricDef("sesa_learner_grad_norm", "gauge",
                              "global gradient norm before clipping, by network (critic, actor, alpha)", ("network",))
LEARNER_BC_SHARE = MetricDef("sesa_learner_batch_bc_share", "gauge",
                             "share of batch items the behaviour-cloning term cloned (expert and, with the "
                             "Q-filter, rated above the policy)")
LEARNER_BARRIER_SHARE = MetricDef("sesa_learner_batch_barrier_share", "gauge",
                                  "share of batch items whose mean action's arc the barrier term held inside its "
                                  "margin (learner.barrier_weight > 0)")
LEARNER_EXPERT_RATIO = MetricDef("sesa_learner_batch_expert_ratio", "gauge", "share of expert items in the batches")
LEARNER_WEIGHT_VERSION = MetricDef("sesa_learner_weight_version", "gauge", "version of the last weights broadcast")
LEARNER_STAGE_SECONDS = MetricDef("sesa_learner_stage_seconds_total", "counter",
                                  "wall time in each update stage (forward, backward, step)", ("stage",))

# The depth server.
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512)
DEPTH_FRAMES = MetricDef("sesa_depth_frames_total", "counter", "frames answered with a depth map (rate = frames/s)")
DEPTH_REQUESTS = MetricDef("sesa_depth_requests_total", "counter",
                           "depth requests answered, by outcome (ok, busy, error, internal)", ("outcome",))
DEPTH_BATCH_FRAMES = MetricDef("sesa_depth_batch_frames", "histogram", "frames in one forward pass",
                               buckets=BATCH_BUCKETS)
DEPTH_QUEUE_WAIT = MetricDef("sesa_depth_queue_wait_seconds", "histogram",
                             "time a request's frames waited in the queue before their forward pass",
                             buckets=LATENCY_BUCKETS)
DEPTH_FORWARD_SECONDS = MetricDef("sesa_depth_forward_seconds", "histogram", "wall time of one forward pass",
                                  buckets=LATENCY_BUCKETS)
DEPTH_REQUEST_SECONDS = MetricDef("sesa_depth_request_seconds", "histogram",
                                  "end-to-end server time of a request: arrival to reply", buckets=LATENCY_BUCKETS)
DEPTH_QUEUE = MetricDef("sesa_depth_queue_frames", "gauge", "frames waiting for a forward pass")

# `sesa robot` (services/robot/runtime.py)
ROBOT_DECISIONS = MetricDef("sesa_robot_decisions_total", "counter",
                            "Twists decided by the policy (rate = decisions/s)")
ROBOT_LATENCY = MetricDef("sesa_robot_latency_seconds", "histogram",
                          "camera message in -> its Twist published", buckets=LATENCY_BUCKETS)
ROBOT_CAMERA_AGE = MetricDef("sesa_robot_camera_age_seconds", "gauge", "age of the newest camera frame (-1: none yet)")
ROBOT_STOPS = MetricDef("sesa_robot_stops_total", "counter", "times the robot was stopped, by cause "
                        "(camera, odometry: nothing fresh within robot.stale_s; goal_reached)", ("cause",))
ROBOT_DROPPED = MetricDef("sesa_robot_dropped_messages_total", "counter",
                          "messages that could not be read, by topic and reason (cdr, encoding, size)",
                          ("topic", "reason"))

ALL = (PROCESS_START, ENV_STEPS, EPISODES, ENV_STEP_SECONDS, ACTOR_RETURN, ACTOR_DEPTH_SECONDS, ACTOR_WEIGHT_VERSION,
       ACTOR_WEIGHT_AGE, ACTOR_RESENT, ACTOR_SHIELD_OVERRIDES, ACTOR_ACK_WAIT, EVAL_VALUE, WIRE_REJECTS, WIRE_BYTES,
       REPLAY_ITEMS, REPLAY_ROWS, REPLAY_SAMPLED, REPLAY_GAPS, REPLAY_DUPLICATES, REPLAY_OUT_OF_ORDER,
       REPLAY_PRIORITY_UPDATES, REPLAY_QUEUE, REPLAY_INSERT_WAIT, REPLAY_SAMPLE_SECONDS, REPLAY_SNAPSHOT_SECONDS,
       REPLAY_SHARD_UP,
       LEARNER_UPDATES, LEARNER_SKIPPED, LEARNER_BATCH_WAIT, LEARNER_LOSS, LEARNER_ALPHA, LEARNER_ENTROPY,
       LEARNER_Q, LEARNER_TD_ERROR, LEARNER_GRAD_NORM, LEARNER_EXPERT_RATIO, LEARNER_BC_SHARE, LEARNER_BARRIER_SHARE,
       LEARNER_WEIGHT_VERSION, LEARNER_STAGE_SECONDS,
       DEPTH_FRAMES, DEPTH_REQUESTS, DEPTH_BATCH_FRAMES, DEPTH_QUEUE_WAIT, DEPTH_FORWARD_SECONDS,
       DEPTH_REQUEST_SECONDS, DEPTH_QUEUE,
       ROBOT_DECISIONS, ROBOT_LATENCY, ROBOT_CAMERA_AGE, ROBOT_STOPS, ROBOT_DROPPED)


class Metrics:
    """The metrics of one process, in their own registry (no global state for tests to reset)."""

    def __init__(self, service: str, instance: str, *, run: str, defs: tuple[MetricDef, ...] = ALL):
        self.registry = pc.CollectorRegistry()
        self.base = {"run": run, "service": service, "instance": instance}
        self._m: dict[str, object] = {}
        for d in defs:
            labels = BASE_LABELS + d.labels
            if d.kind == "counter":
                m = pc.Counter(d.name.removesuffix("_total"), d.help, labels, registry=self.registry)
                if not d.labels:  # exposed at 0 from the start: "no gaps" is a 0 on the dashboard, not "no data"
                    m.labels(**self.base)
            elif d.kind == "gauge":
                m = pc.Gauge(d.name, d.help, labels, registry=self.registry)
            elif d.kind == "histogram":
                m = pc.Histogram(d.name, d.help, labels, registry=self.registry,
                                 buckets=d.buckets or pc.Histogram.DEFAULT_BUCKETS)
            else:
                raise ValueError(f"metric {d.name!r}: unknown kind {d.kind!r}")
            self._m[d.name] = m
        if PROCESS_START in defs:
            self(PROCESS_START).set(time.time())

    def __call__(self, d: MetricDef, **labels: str):
        """The child of metric `d` with this process's base labels plus `labels`."""
        return self._m[d.name].labels(**self.base, **labels)

    def zeros(self, d: MetricDef, **labels) -> None:
        """Expose `d` at 0 for every combination of `labels` (name -> values): the first event is then an
        increase, which increase() and rate() see, not the birth of a series, which they do not."""
        for combo in itertools.product(*labels.values()):
            self(d, **dict(zip(labels, combo)))

    def expose(self) -> bytes:
        return pc.generate_latest(self.registry)

    def serve(self, cfg: MetricsConfig) -> "MetricsServer":
        return MetricsServer(self, cfg)


class MetricsServer:
    """Serves one registry's /metrics on cfg.host:cfg.port (127.0.0.1 unless configured).

    With `cfg.sd_dir` it also writes a Prometheus file_sd target file there, named by run,
    service and instance: Prometheus (deploy/prometheus/ray.yml) finds the process on its own,
    a restarted process overwrites its file with its new port, a clean stop removes it, and two
    runs sharing the folder (runs/prometheus) keep their own files.
    """

    def __init__(self, metrics: Metrics, cfg: MetricsConfig):
        self._server, self._thread = pc.start_http_server(cfg.port, addr=cfg.host, registry=metrics.registry)
        self.host, self.port = self._server.server_address[:2]
        self.sd_file: Path | None = None
        if cfg.sd_dir:
            self.sd_file = Path(cfg.sd_dir) / target_file_name(**metrics.base)
            target = [{"targets": [f"{advertised_host(self.host)}:{self.port}"], "labels": metrics.base}]
            atomic_write_bytes(self.sd_file, json.dumps(target).encode())  # Prometheus never reads half a file

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/metrics"

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        if self.sd_file is not None:
            self.sd_file.unlink(missing_ok=True)


def target_file_name(run: str, service: str, instance: str) -> str:
    """The file_sd file of one process: `<run>--<service>--<instance>.json` (`--`: run names may hold `-`)."""
    return f"{run}--{service}--{instance}.json"


def advertised_host(host: str) -> str:
    """The address Prometheus scrapes: the bound one, or this host's name for a wildcard bind."""
    return socket.getfqdn() if host in ("", "0.0.0.0", "::") else host
