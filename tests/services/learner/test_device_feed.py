"""The learner fed for a GPU, checked on a CPU: the host-device syncs an update makes (counted by patching every
call that would wait for the device), the CUDA stage timer and batch staging with stand-ins for CUDA's streams
and events, fused Adam's flags through a checkpoint, and the outputs against main's code (a stored fixture)."""

import contextlib
import csv
import json
import math
import os
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from services.learner import feed, sac
from services.learner.checkpoint import _on_this_device
from services.learner.service import DIAGNOSTICS, learner_from
from services.replay.client import LocalReplayClient
from tests.services.learner import pinned_outputs
from tests.services.learner.helpers import make_batch, make_state
from tests.services.learner.test_diagnostics import _KeyRecorder, _server_with_experts
from tests.services.learner.test_service import config

ROOT = Path(__file__).resolve().parents[3]

# every call that makes the host wait for the device (a CUDA tensor's read-back, an explicit synchronize)
TENSOR_SYNCS = ("item", "cpu", "tolist", "numpy", "__float__", "__bool__", "__int__")


def adam_steps(state: sac.LearnerState) -> set[int]:
    """Adam's step counters: torch's foreach Adam keeps them on the host even on CUDA (their .item() waits for
    nothing), fused Adam on the device, reading none back; so they are not counted."""
    opts = [o for o in (state.critic_opt, state.actor_opt, state.alpha_opt) if o is not None]
    return {id(st["step"]) for o in opts for st in o.state.values()}


@contextlib.contextmanager
def counted_syncs(host_side: set[int] = frozenset()):
    """Counts, on this thread only (the prefetch thread makes host copies of its own), each call of
    TENSOR_SYNCS, `Tensor.to` onto the CPU and `torch.cuda.synchronize`, but for tensors in `host_side` (ids)."""
    calls: list[str] = []
    me = threading.get_ident()
    saved = {name: getattr(torch.Tensor, name) for name in (*TENSOR_SYNCS, "to")}

    def counting(name, fn):
        def wrapper(*a, **kw):
            if threading.get_ident() == me and id(a[0]) not in host_side and (name != "to" or _to_cpu(a[1:], kw)):
                calls.append(name)
            return fn(*a, **kw)
        return wrapper

    try:
        for name, fn in saved.items():
            setattr(torch.Tensor, name, counting(name, fn))
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(torch.cuda, "synchronize", lambda *a, **kw: calls.append("cuda.synchronize"))
            yield calls
    finally:
        for name, fn in saved.items():
            setattr(torch.Tensor, name, fn)


def _to_cpu(args, kw) -> bool:
    target = kw.get("device", args[0] if args else None)
    return isinstance(target, (str, torch.device)) and torch.device(target).type == "cpu"


def _learner(tmp_path, *extra):
    cfg = config(tmp_path, "learner.log_every=4", "learner.bc_weight=1.0", "learner.publish_every=1000",
                 "learner.checkpoint_every=0", "learner.tensorboard=false", *extra)
    source = _KeyRecorder(LocalReplayClient(_server_with_experts(cfg)), cfg.learner.batch_size, depth=1)
    return learner_from(cfg, source, lambda st: st.step)


def test_an_update_on_a_step_that_does_not_log_syncs_once_and_a_logging_step_has_every_statistic(tmp_path):
    learner = _learner(tmp_path)
    try:
        learner.step()  # the first batch: the expert region's size is asked for, once
        for _ in range(2):  # steps 2 and 3 log nothing
            with counted_syncs(adam_steps(learner.state)) as calls:
                out = learner.step()
            assert len(calls) <= 1, calls
            assert out["refused"] == 0 and out._read is None  # the diagnostics were not read back
        with counted_syncs() as calls:
            out["loss_critic"]  # noqa: B018  (reading them is a sync, and the count sees it)
        assert calls == ["tolist"]
        with counted_syncs() as calls:
            learner.step()  # step 4 logs: its row reads the interval back
        assert len(calls) > 1
        with open(tmp_path / "t" / "learner.csv", newline="") as f:
            (row,) = csv.DictReader(f)
        assert row["step"] == "4" and row["updates"] == "4"
        for name in DIAGNOSTICS:
            assert math.isfinite(float(row[name])), name
    finally:
        learner.source.close()
        learner.diagnostics.close()


def test_a_bare_update_syncs_once_also_when_it_refuses():
    state = make_state(seed=1)
    bad = make_batch(1)
    bad["reward"] = bad["reward"].clone()
    bad["reward"][0] = float("nan")
    sac.update(state, make_batch(2))  # Adam's state exists from the first step on
    for batch, refused in ((make_batch(0), 0), (bad, 1)):
        with counted_syncs(adam_steps(state)) as calls:
            state, m, _ = sac.update(state, batch)
        assert calls == ["tolist"] and m["refused"] == refused


def test_the_outputs_on_cpu_are_mains(tmp_path):
    """Losses, metrics, priorities, learner.csv rows and every weight and optimizer moment after the updates of
    tests/services/learner/pinned_outputs.py, to the bit, as main's code before the GPU feeding computes them on
    this machine (git worktree at pinned_outputs.BEFORE_FEED, the script copied in; one torch thread each)."""
    import shutil
    import subprocess
    import sys

    def run(tree: Path) -> str:
        return subprocess.run([sys.executable, "-m", "tests.services.learner.pinned_outputs"], cwd=tree, check=True,
                              env={**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"},
                              capture_output=True, text=True, timeout=600).stdout

    before = tmp_path / "before"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(before), pinned_outputs.BEFORE_FEED],
                   check=True, capture_output=True)
    try:
        shutil.copy(Path(pinned_outputs.__file__), before / "tests" / "services" / "learner" / "pinned_outputs.py")
        want = run(before)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(before)], check=True)
    assert json.loads(want)["bare"] and run(ROOT) == want


# ---- the CUDA paths, with stand-ins for CUDA's events and streams --------------------------------------------

class FakeEvent:
    """A CUDA event's interface: `record()` marks a time, `synchronize()` is the host waiting (counted)."""
    synced = 0

    def __init__(self, enable_timing=False):
        self.t = None

    def record(self, stream=None):
        self.t = FakeEvent.clock

    def synchronize(self):
        FakeEvent.synced += 1

    def elapsed_time(self, end) -> float:
        return (end.t - self.t) * 1e3


def test_the_cuda_stage_timer_syncs_only_when_read(monkeypatch):
    monkeypatch.setattr(sac.StageTimer, "_event", staticmethod(FakeEvent))
    FakeEvent.synced, FakeEvent.clock = 0, 0.0
    timer = sac.StageTimer(device=torch.device("cuda"))
    for _ in range(5):
        for stage, seconds in (("forward", 1.0), ("backward", 2.0)):
            with timer(stage):
                FakeEvent.clock += seconds
    assert FakeEvent.synced == 0 and len(timer.pending) == 10 and not timer.seconds
    assert timer.read() == {"forward": 5.0, "backward": 10.0} and FakeEvent.synced == 1
    assert timer.read() == {} and FakeEvent.synced == 1  # nothing pending: no sync
    monkeypatch.setattr(sac, "MAX_PENDING_STAGES", 4)
    for _ in range(4):
        with timer("step"):
            FakeEvent.clock += 0.5
    assert FakeEvent.synced == 2 and not timer.pending  # a bound on what is held: read early, once
    assert timer.read() == {"step": 2.0}


def test_a_cpu_stage_timer_keeps_wall_seconds_and_nothing_pending():
    timer = sac.StageTimer(device=torch.device("cpu"))
    with timer("forward"):
        pass
    assert not timer.pending and set(timer.read()) == {"forward"}


class FakeStream:
    """The side stream and the learner's stream: what was waited on and which tensors were marked as used."""

    def __init__(self, log):
        self.log = log

    def record_event(self):
        self.log.append("record_event")
        return FakeEvent()

    def wait_event(self, event):
        self.log.append("wait_event")


def test_staging_pins_copies_on_the_side_stream_and_the_update_stream_waits_for_it(monkeypatch):
    log: list[str] = []
    side, main = FakeStream(log), FakeStream(log)
    pinned = []
    plain = feed.host_tensor

    @contextlib.contextmanager
    def on_stream(stream):
        log.append("side stream" if stream is side else "other stream")
        yield

    monkeypatch.setattr(feed, "host_tensor", lambda a, pin: pinned.append(pin) or plain(a, pin=False))
    monkeypatch.setattr(torch.cuda, "stream", on_stream)
    monkeypatch.setattr(torch.cuda, "current_stream", lambda device=None: main)
    monkeypatch.setattr(torch.Tensor, "record_stream", lambda t, s: log.append("record_stream"), raising=False)
    feeder = feed.Feeder("cpu")
    feeder.cuda, feeder.stream = True, side  # what Feeder("cuda") holds

    fields = wire_fields()
    staged = feeder.stage(fields)
    assert all(pinned) and len(pinned) == len(feed._COPIED) == 8 and staged.event is not None
    assert log == ["side stream", "record_event"]
    batch = feeder.take(staged, expert_rows=4)
    assert log[2] == "wait_event" and log[3:] == ["record_stream"] * 8
    want = sac.batch_from_wire(fields, "cpu", expert_rows=4)
    assert batch.keys() == want.keys()
    for k in want:
        torch.testing.assert_close(batch[k], want[k], rtol=0, atol=0, msg=k)


def test_staging_on_cpu_gives_what_batch_from_wire_gives():
    fields = wire_fields()
    feeder = feed.Feeder("cpu")
    staged = feeder.stage(fields)
    assert staged.event is None
    for rows in (None, 3):
        got, want = feeder.take(staged, rows), sac.batch_from_wire(fields, "cpu", rows)
        assert got.keys() == want.keys() and ("expert" in got) == (rows is not None)
        for k in want:
            torch.testing.assert_close(got[k], want[k], rtol=0, atol=0, msg=k)


def wire_fields() -> dict:
    """A decoded wire batch of 8 items (read-only arrays, as the wire's views are)."""
    r = np.random.default_rng(4)
    fields = {"key": np.arange(8, dtype=np.int64), "weight": np.ones(8, np.float32),
              "frames": r.integers(50, 5000, (8, 5, 6, 6), dtype=np.uint16),
              "pos": r.normal(size=(8, 4)).astype(np.float32), "action": r.uniform(-1, 1, (8, 2)).astype(np.float32),
              "reward": r.normal(size=8).astype(np.float32), "done": r.uniform(size=8) < 0.3,
              "next_pos": r.normal(size=(8, 4)).astype(np.float32)}
    for a in fields.values():
        a.flags.writeable = False
    return fields


# ---- fused Adam --------------------------------------------------------------------------------------------

def test_adam_is_fused_on_cuda_and_foreach_on_cpu_and_a_checkpoint_takes_the_device_it_resumes_on():
    assert sac.adam_options(torch.device("cuda")) == {"fused": True, "foreach": None}
    assert sac.adam_options("cpu") == {"fused": None, "foreach": True}
    state = make_state()
    group = state.critic_opt.param_groups[0]
    assert group["foreach"] is True and not group["fused"]
    sac.update(state, make_batch(0))
    saved = state.critic_opt.state_dict()
    on_gpu = _on_this_device(saved, sac.adam_options(torch.device("cuda")))
    assert all(g["fused"] is True and g["foreach"] is None for g in on_gpu["param_groups"])
    assert saved["param_groups"][0]["foreach"] is True  # the saved dict is left as it was
    back = make_state().critic_opt
    back.load_state_dict(_on_this_device(on_gpu, sac.adam_options("cpu")))  # a GPU checkpoint resumed on a CPU
    assert back.param_groups[0]["foreach"] is True and not back.param_groups[0]["fused"]
