"""The learner's Prefetcher: batches through, not-ready retried, failures counted and named."""

import threading

import numpy as np
import pytest

from services.replay.client import Prefetcher, ReplayNotReady


class ScriptedClient:
    """sample() answers from a script: an exception to raise, or a batch to return; then batches."""

    def __init__(self, script):
        self.script, self.lock = list(script), threading.Lock()

    def sample(self, batch_size, learner, drawn):
        with self.lock:
            step = self.script.pop(0) if self.script else "batch"
        if isinstance(step, BaseException):
            raise step
        return {"reward": np.zeros(batch_size, np.float32)}


def test_batches_come_through_after_not_ready_retries():
    p = Prefetcher(ScriptedClient([ReplayNotReady("min size")] * 3), batch_size=4, depth=2, retry_s=0.001)
    try:
        assert p.get(5.0)["reward"].shape == (4,)
        assert p.not_ready == 3 and p.errors == 0
    finally:
        p.close()


def test_failures_are_counted_and_the_last_one_named():
    p = Prefetcher(ScriptedClient([TimeoutError("query 1 timed out")] * 10**6), batch_size=4, depth=2,
                   retry_s=0.001)
    try:
        with pytest.raises(TimeoutError, match=r"no batch within 0.2s \(\d+ errors, the last: query 1 timed out\)"):
            p.get(0.2)
        assert p.errors > 1 and isinstance(p.last_error, TimeoutError)
    finally:
        p.close()


class RecordingClient:
    def __init__(self):
        self.asked, self.lock = [], threading.Lock()

    def sample(self, batch_size, learner, drawn):
        with self.lock:
            self.asked.append((learner, drawn))
        return {"reward": np.zeros(batch_size, np.float32)}


def test_queries_name_the_incarnation_and_count_the_samples_drawn_from_the_restored_state():
    client = RecordingClient()
    p = Prefetcher(client, batch_size=4, depth=1, drawn=40)
    try:
        for _ in range(3):
            p.get(5.0)
    finally:
        p.close()
    learners, drawn = zip(*client.asked)
    assert len(set(learners)) == 1 and drawn[:4] == (40, 44, 48, 52)
    again = Prefetcher(client, batch_size=4, depth=1)
    try:
        again.get(5.0)
    finally:
        again.close()
    assert client.asked[-1][0] != learners[0]  # a new incarnation, which the rate limiter takes on


def test_prepare_runs_in_the_worker_thread_and_a_failing_one_is_named():
    threads = []

    def prepare(batch):
        threads.append(threading.current_thread().name)
        return ("prepared", batch["reward"].shape)

    p = Prefetcher(ScriptedClient([]), batch_size=4, depth=1, prepare=prepare)
    try:
        assert p.get(5.0) == ("prepared", (4,)) and threads[0] == "prefetch-0"
    finally:
        p.close()

    def broken(batch):
        raise RuntimeError("no pinned memory")

    p = Prefetcher(ScriptedClient([]), batch_size=4, depth=1, retry_s=0.001, prepare=broken)
    try:
        with pytest.raises(TimeoutError, match=r"the last: no pinned memory"):
            p.get(0.2)
    finally:
        p.close()
