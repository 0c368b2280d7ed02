"""The learner's outputs on CPU for a fixed seed: what tests/services/learner/test_device_feed.py pins.

    PYTHONPATH=<a checkout> python -m tests.services.learner.pinned_outputs

test_device_feed.py runs it so on main's code at BEFORE_FEED (before the GPU feeding: pinned buffers, the
one-sync update, lazy diagnostics; this file copied into that checkout) and on this tree, on the same machine
and with one torch thread each: CPU reductions sum in another order with another thread count, and a
machine with AMX or without may pick other kernels, so only a same-machine run is the same to the bit.
Two paths: bare `sac.update` on seeded batches, a refused one among them, and the learner service on an
in-process replay with an expert region (behaviour cloning on), its learner.csv rows and the priorities
it sent.
"""

from __future__ import annotations

import csv
import hashlib
import json
import sys
import tempfile
from pathlib import Path

from services.learner import sac
from services.learner.service import BatchSource, learner_from
from services.replay.client import LocalReplayClient
from tests.services.learner.helpers import make_batch, make_state, snapshot
from tests.services.learner.test_diagnostics import _server_with_experts
from tests.services.learner.test_service import config

BEFORE_FEED = "886be9a"  # main's commit before the GPU feeding
UPDATES = 6
REFUSED_AT = 3  # the bare path's batch with a NaN reward


def digest(state: sac.LearnerState) -> str:
    """sha256 of every number an update may change (helpers.snapshot), in key order."""
    h = hashlib.sha256()
    for k, v in sorted(snapshot(state).items()):
        h.update(k.encode())
        h.update(v.contiguous().numpy().tobytes())
    return h.hexdigest()


def _row(m) -> dict[str, float]:
    return {k: float(m[k]) for k in sorted(m.keys())}


def bare_updates() -> dict:
    state, steps = make_state(seed=3, policy_ema_decay=0.99, max_grad_norm=1.0), []
    for i in range(UPDATES):
        b = make_batch(i)
        if i == REFUSED_AT:
            b["reward"] = b["reward"].clone()
            b["reward"][2] = float("nan")
        state, m, prio = sac.update(state, b)
        steps.append({"metrics": _row(m), "priorities": None if prio is None else prio.tolist()})
    return {"steps": steps, "digest": digest(state)}


class _Recorder(BatchSource):
    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.sent: list[list[float]] = []

    def update_priorities(self, keys, priorities) -> None:
        self.sent.append([*map(float, keys), *map(float, priorities)])
        super().update_priorities(keys, priorities)


def service_updates(tmp: Path) -> dict:
    cfg = config(tmp, "learner.log_every=2", "learner.bc_weight=1.0", f"learner.max_updates={UPDATES}",
                 "learner.tensorboard=false", "learner.checkpoint_every=0")
    source = _Recorder(LocalReplayClient(_server_with_experts(cfg)), cfg.learner.batch_size, depth=1)
    learner = learner_from(cfg, source, lambda st: st.step)
    outs = []
    try:
        while learner.state.step < UPDATES:
            outs.append(_row(learner.step()))
        if learner.interval.updates or learner.interval.refused:
            learner.log_interval()
    finally:
        source.close()
        learner.diagnostics.close()
    with open(tmp / "t" / "learner.csv", newline="") as f:
        rows = [{k: v for k, v in r.items() if k not in ("wall_s", "updates_per_s")} for r in csv.DictReader(f)]
    return {"steps": outs, "rows": rows, "priorities": source.sent, "digest": digest(learner.state)}


def outputs() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        return {"bare": bare_updates(), "service": service_updates(Path(tmp))}


if __name__ == "__main__":
    import torch

    torch.set_num_threads(1)  # the order CPU reductions sum in depends on it
    json.dump(outputs(), sys.stdout, indent=1, sort_keys=True)
    sys.stdout.write("\n")
