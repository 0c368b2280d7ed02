"""The learning diagnostics: what `sac.update` returns, checked against values computed directly, and
what the learner service writes per logging interval (learner.csv, TensorBoard, the Prometheus gauges)."""

import csv
import logging
import math
import struct
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from common import metrics as M
from common.spec import make_spec
from services.learner import sac
from services.learner.service import (DIAGNOSTICS, LOG_FIELDS, BatchSource, IntervalStats, Learner, _upgrade_header,
                                     learner_from)
from services.bench.replay import _chunks
from services.replay.client import LocalReplayClient
from services.replay.server import ReplayServer, server_from
from services.replay.table import Table
from tests.services.learner.helpers import make_batch, make_state
from tests.services.learner.test_service import config, filled_server

EXPERT_ROWS = 61  # one expert episode of 60 steps


# ---- the update's diagnostics ---------------------------------------------------------------

def _generator_copy(g: torch.Generator) -> torch.Generator:
    return torch.Generator().set_state(g.get_state())


def test_update_diagnostics_equal_the_values_computed_directly():
    probe, state = make_state(seed=2), make_state(seed=2)  # the same weights and the same policy noise
    b = make_batch(0)
    gamma, alpha = probe.cfg.gamma, probe.alpha
    with torch.no_grad():
        q1, _ = probe.nets.critic(b["stack"], b["pos"], b["action"])
        next_a, next_logp = probe.nets.policy.sample(b["next_stack"], b["next_pos"], _generator_copy(probe.generator))
        t1, t2 = probe.nets.critic_target(b["next_stack"], b["next_pos"], next_a)
        y = b["reward"] + gamma * (1 - b["done"]) * (torch.min(t1, t2) - alpha * next_logp)
    out = sac.compute_losses(probe, b)  # draws the same noise as the update will
    nets = probe.nets
    norms = {name: torch.nn.utils.get_total_norm(torch.autograd.grad(loss, params, retain_graph=True)).item()
             for name, loss, params in (("critic", out.critic, nets.critic_parameters()),
                                        ("actor", out.actor, nets.actor_parameters()),
                                        ("alpha", out.alpha, [probe.log_alpha]))}

    state, m, prio = sac.update(state, b)
    assert m["q_mean"] == pytest.approx(q1.mean().item(), rel=1e-5)
    assert m["q_max"] == pytest.approx(q1.max().item(), rel=1e-5)
    assert m["target_q_mean"] == pytest.approx(y.mean().item(), rel=1e-5, abs=1e-6)
    assert m["entropy"] == pytest.approx(-out.logp.mean().item(), rel=1e-5)
    assert m["alpha"] == pytest.approx(state.alpha, rel=1e-6)  # after the temperature step
    for name, norm in norms.items():
        assert m[f"grad_norm_{name}"] == pytest.approx(norm, rel=1e-5), name
    # d L_alpha / d log_alpha = H - H_target: the temperature's gradient is the entropy gap
    assert m["grad_norm_alpha"] == pytest.approx(abs(m["entropy"] - probe.target_entropy), rel=1e-5)
    # the TD statistics are those of the priorities the update hands back
    assert m["td_abs_mean"] == pytest.approx(prio.mean(), rel=1e-5)
    for key, q in sac.TD_QUANTILES.items():
        assert m[f"td_abs_{key}"] == pytest.approx(np.quantile(prio, q), rel=1e-5), key
    assert set(sac.METRIC_NAMES) <= m.keys() and all(math.isfinite(m[k]) for k in sac.METRIC_NAMES)


def test_td_quantiles_of_a_known_vector():
    td = torch.arange(1.0, 101.0)  # 1..100: linear interpolation gives 50.5, 90.1, 99.01
    assert sac.td_quantiles(td).tolist() == pytest.approx([50.5, 90.1, 99.01], rel=1e-6)
    r = torch.from_numpy(np.random.default_rng(0).exponential(size=37).astype(np.float32))
    np.testing.assert_allclose(sac.td_quantiles(r).numpy(), np.quantile(r.numpy(), list(sac.TD_QUANTILES.values())),
                               rtol=1e-6)


def test_gradient_norms_are_measured_before_clipping():
    free, clipped = make_state(seed=1), make_state(seed=1, max_grad_norm=1e-3)
    _, mf, _ = sac.update(free, make_batch(0))
    _, mc, _ = sac.update(clipped, make_batch(0))
    for name in sac.GRAD_NETWORKS:
        assert mc[f"grad_norm_{name}"] > 1e-3
        assert mc[f"grad_norm_{name}"] == pytest.approx(mf[f"grad_norm_{name}"], rel=1e-6)


def test_fixed_alpha_has_no_temperature_gradient_and_a_refused_update_keeps_every_key():
    state = make_state(autotune_alpha=False)
    state, m, _ = sac.update(state, make_batch(0))
    assert math.isnan(m["grad_norm_alpha"]) and math.isfinite(m["grad_norm_critic"])
    bad = make_batch(1)
    bad["reward"] = bad["reward"].clone()
    bad["reward"][0] = float("nan")
    _, refused, prio = sac.update(state, bad)
    assert prio is None and refused["refused"] == 1 and refused.keys() == m.keys()


def test_interval_stats_average_the_applied_updates_and_take_the_largest_q():
    iv = IntervalStats()
    base = dict.fromkeys(sac.METRIC_NAMES, 0.0)
    iv.add({**base, "loss_critic": 1.0, "q_max": 5.0, "refused": 0.0}, expert=3, items=16)
    iv.add({**base, "loss_critic": 3.0, "q_max": 2.0, "refused": 0.0}, expert=1, items=16)
    iv.add({**base, "loss_critic": float("nan"), "q_max": 99.0, "refused": 1.0}, expert=0, items=16)
    iv.add({**base, "refused": 0.0}, expert=None, items=16)  # the expert region not known for this batch
    row = iv.row(step=4, wall_s=1.0)
    assert row["updates"] == 3 and row["refused"] == 1
    assert row["loss_critic"] == pytest.approx(4.0 / 3) and row["q_max"] == 5.0
    assert row["expert_ratio"] == pytest.approx(4 / 48)
    empty = IntervalStats().row(step=0, wall_s=0.0)
    assert math.isnan(empty["loss_critic"]) and math.isnan(empty["expert_ratio"])


def test_every_diagnostic_has_a_column_a_tag_and_a_defined_gauge():
    assert set(sac.METRIC_NAMES) <= set(DIAGNOSTICS) and set(DIAGNOSTICS) <= set(LOG_FIELDS)
    tags = [tag for tag, _, _ in DIAGNOSTICS.values()]
    assert len(set(tags)) == len(tags)
    for name, (_, gauge, labels) in DIAGNOSTICS.items():
        if gauge is not None:
            assert gauge in M.ALL and gauge.kind == "gauge" and set(labels) == set(gauge.labels), name


# ---- the service's logs -------------------------------------------------------------------------

def _expert_episode(length: int, size: int) -> dict:
    r = np.random.default_rng(7)
    return {"depth_mm": r.integers(100, 5000, (length + 1, size, size), dtype=np.uint16),
            "pos": r.normal(size=(length + 1, 4)).astype(np.float32),
            "action": r.uniform(-1, 1, (length, 2)).astype(np.float32),
            "reward": r.normal(size=length).astype(np.float32),
            "terminated": np.r_[np.zeros(length - 1, bool), True], "truncated": np.zeros(length, bool)}


def _server_with_experts(cfg) -> ReplayServer:
    """One expert episode (keys [0, EXPERT_ROWS)) and 400 agent rows, as the other tests' server has."""
    table = Table(make_spec(cfg.sim), cfg.replay, expert_rows=EXPERT_ROWS)
    table.load_expert([_expert_episode(EXPERT_ROWS - 1, cfg.sim.image_size)])
    server = server_from(cfg, table)
    for i, chunk in enumerate(_chunks(np.random.default_rng(0), 4, 100, cfg)):
        chunk["reward"] = np.random.default_rng(i).normal(size=100).astype(np.float32)
        table.insert(("a", 0), chunk)
        server.limiter.inserted(100)
    return server


class _KeyRecorder(BatchSource):
    """A BatchSource that remembers the keys of every batch it hands out."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.keys: list[np.ndarray] = []

    def next_batch(self, timeout_s: float):
        staged = super().next_batch(timeout_s)
        self.keys.append(np.array(staged.key))
        return staged


def _masked_crc32c(data: bytes) -> int:
    """TFRecord's checksum, written out here so the reader does not trust the writer's own."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 & -(crc & 1))
    crc ^= 0xFFFFFFFF
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def read_events(logdir: Path) -> list:
    """Every Event in the event files under `logdir`, each record's length and body checksums checked."""
    from tensorboardX.proto.event_pb2 import Event

    events = []
    for path in sorted(logdir.glob("events.out.tfevents.*")):
        data, i = path.read_bytes(), 0
        while i < len(data):
            head = data[i:i + 8]
            (n,), (head_crc,) = struct.unpack("<Q", head), struct.unpack("<I", data[i + 8:i + 12])
            body = data[i + 12:i + 12 + n]
            (body_crc,) = struct.unpack("<I", data[i + 12 + n:i + 16 + n])
            assert head_crc == _masked_crc32c(head) and body_crc == _masked_crc32c(body), path
            events.append(Event.FromString(body))
            i += 16 + n
    return events


def _run(cfg, updates: int) -> tuple[Learner, _KeyRecorder, list[dict]]:
    source = _KeyRecorder(LocalReplayClient(_server_with_experts(cfg)), cfg.learner.batch_size, depth=1)
    learner = learner_from(cfg, source, lambda st: st.step)
    outs = [learner.step() for _ in range(updates)]
    return learner, source, outs


def test_each_interval_goes_to_the_csv_tensorboard_and_the_gauges(tmp_path):
    cfg = config(tmp_path, "learner.log_every=2")
    learner, source, outs = _run(cfg, 4)
    try:
        with open(tmp_path / "t" / "learner.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        assert tuple(rows[0]) == LOG_FIELDS and [int(r["step"]) for r in rows] == [2, 4]
        for row, interval, keys in zip(rows, (outs[:2], outs[2:]), (source.keys[:2], source.keys[2:])):
            assert int(row["updates"]) == 2 and int(row["refused"]) == 0
            for k in sac.METRIC_NAMES:
                want = max(o[k] for o in interval) if k == "q_max" else np.mean([o[k] for o in interval])
                assert float(row[k]) == pytest.approx(want, rel=1e-6, abs=1e-9), k
            expert = sum(int((k < EXPERT_ROWS).sum()) for k in keys) / sum(len(k) for k in keys)
            assert float(row["expert_ratio"]) == pytest.approx(expert, rel=1e-6)
        assert any((k < EXPERT_ROWS).any() for k in source.keys) and any((k >= EXPERT_ROWS).any() for k in source.keys)

        events = read_events(tmp_path / "t" / "tb" / "learner")
        scalars: dict[tuple[str, int], float] = {}
        for e in events:
            for v in e.summary.value:
                scalars[v.tag, e.step] = v.simple_value
        assert events[0].file_version.startswith("brain.Event")
        for row in rows:
            for name, (tag, _, _) in DIAGNOSTICS.items():
                assert scalars[tag, int(row["step"])] == pytest.approx(float(row[name]), rel=1e-6), tag

        last = rows[-1]
        for name, (_, gauge, labels) in DIAGNOSTICS.items():
            if gauge is not None:
                got = learner.metrics.registry.get_sample_value(
                    gauge.name, {"run": "t", "service": "learner", "instance": "t", **labels})
                assert got == pytest.approx(float(last[name]), rel=1e-6), name
    finally:
        learner.source.close()
        learner.diagnostics.close()


def test_a_resumed_learner_appends_rows_and_logs_its_last_partial_interval(tmp_path):
    cfg = config(tmp_path, "learner.log_every=3", "learner.max_updates=4", "learner.tensorboard=false")
    source = BatchSource(LocalReplayClient(filled_server(cfg)), cfg.learner.batch_size, depth=1)
    learner_from(cfg, source, lambda st: st.step).run(threading.Event())
    cfg2 = config(tmp_path, "learner.log_every=3", "learner.max_updates=6", "learner.tensorboard=false")
    learner_from(cfg2, source, lambda st: st.step).run(threading.Event())
    source.close()
    with open(tmp_path / "t" / "learner.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    # 3, then 4 at the stop (1 update), then 6 after the resume from step 4; one header
    assert [(int(r["step"]), int(r["updates"])) for r in rows] == [(3, 3), (4, 1), (6, 2)]
    assert float(rows[0]["expert_ratio"]) == 0.0  # no expert region in this replay
    assert not (tmp_path / "t" / "tb").exists()


def test_a_resumed_learner_brings_an_older_csv_up_to_its_columns(tmp_path):
    """A learner.csv from a version without some diagnostic (here the barrier's two): resumed, the file gets
    this version's header once, its old rows kept with those cells empty, the new rows under the right names."""
    old_fields = [f for f in LOG_FIELDS if "barrier" not in f] + ["retired_column"]
    (tmp_path / "t").mkdir()
    with open(tmp_path / "t" / "learner.csv", "w", newline="") as f:
        w = csv.DictWriter(f, old_fields)
        w.writeheader()
        w.writerow({**dict.fromkeys(old_fields, "0.5"), "step": "3", "retired_column": "7"})
    cfg = config(tmp_path, "learner.log_every=2", "learner.max_updates=2", "learner.tensorboard=false")
    source = BatchSource(LocalReplayClient(filled_server(cfg)), cfg.learner.batch_size, depth=1)
    learner_from(cfg, source, lambda st: st.step).run(threading.Event())
    source.close()
    with open(tmp_path / "t" / "learner.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert reader.fieldnames == [*LOG_FIELDS, "retired_column"]
    assert [r["step"] for r in rows] == ["3", "2"]
    assert rows[0]["loss_barrier"] == "" and rows[0]["loss_critic"] == "0.5" and rows[0]["retired_column"] == "7"
    assert float(rows[1]["loss_barrier"]) == 0.0 and float(rows[1]["loss_critic"]) > 0 and not rows[1]["retired_column"]
    upgraded = (tmp_path / "t" / "learner.csv").read_bytes()
    _upgrade_header(tmp_path / "t" / "learner.csv")  # the next resume: already this version's, left as it is
    assert (tmp_path / "t" / "learner.csv").read_bytes() == upgraded


def test_an_unwritable_run_directory_costs_a_warning_not_the_learner(tmp_path, caplog):
    (tmp_path / "blocker").write_text("a file where the run directory would be")
    cfg = config(tmp_path / "blocker", "learner.log_every=1", "learner.max_updates=3",
                 f"learner.checkpoint_dir={tmp_path / 'ckpt'}")
    source = BatchSource(LocalReplayClient(filled_server(cfg)), cfg.learner.batch_size, depth=1)
    with caplog.at_level(logging.WARNING, logger="sesa.learner"):
        learner = learner_from(cfg, source, lambda st: st.step)
        learner.run(threading.Event())
    source.close()
    assert learner.state.step == 3
    warned = [r.getMessage() for r in caplog.records if "learner diagnostics" in r.getMessage()]
    assert len(warned) == 2 and any("learner.csv" in w for w in warned) and any("tb" in w for w in warned)
    got = learner.metrics.registry.get_sample_value(M.LEARNER_Q.name, {"run": "t", "service": "learner",
                                                                       "instance": "t", "stat": "mean"})
    assert got is not None and math.isfinite(got)  # Prometheus still has the diagnostics


def test_a_replay_that_does_not_report_its_expert_region_leaves_the_ratio_empty(tmp_path, caplog):
    class Silent(BatchSource):
        asked = 0

        def expert_rows(self) -> int:
            Silent.asked += 1
            raise TimeoutError("no reply")

    cfg = config(tmp_path, "learner.log_every=2", "learner.tensorboard=false")
    source = Silent(LocalReplayClient(filled_server(cfg)), cfg.learner.batch_size, depth=1)
    with caplog.at_level(logging.WARNING, logger="sesa.learner"):
        learner = learner_from(cfg, source, lambda st: st.step)
        for _ in range(4):
            learner.step()
    source.close()
    learner.diagnostics.close()
    assert Silent.asked == 2  # once per interval, not once per batch
    assert sum("expert region" in r.getMessage() for r in caplog.records) == 1
    with open(tmp_path / "t" / "learner.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["expert_ratio"] for r in rows] == ["nan", "nan"] and float(rows[-1]["loss_critic"]) > 0
    assert learner.metrics.registry.get_sample_value(
        M.LEARNER_EXPERT_RATIO.name, {"run": "t", "service": "learner", "instance": "t"}) is None


def test_the_learner_service_clones_only_what_the_replay_holds_as_expert_items(tmp_path):
    """bc_weight > 0 through the service: the replay's expert region (asked over its stats) marks
    the batch, and the share cloned never exceeds the share of expert items in the batches."""
    cfg = config(tmp_path, "learner.log_every=2", "learner.bc_weight=1.0", "learner.bc_q_filter=false")
    learner, source, outs = _run(cfg, 4)
    try:
        for out, keys in zip(outs, source.keys):
            assert out["bc_share"] == pytest.approx(float((keys < EXPERT_ROWS).mean()))
        assert any(o["bc_share"] > 0 and o["loss_bc"] > 0 for o in outs)
    finally:
        learner.source.close()
        learner.diagnostics.close()
