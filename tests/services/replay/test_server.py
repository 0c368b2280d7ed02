"""The replay server over real Zenoh on 127.0.0.1."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.transport import Keys, open_session
from common.wire import STEP_FIRST, STEP_MID, decode, encode
from services.replay.client import ReplayClient, ReplayNotReady, TransitionWriter
from services.replay.server import ReplayService, ZenohReplay, build_server, server_from
from services.replay.table import Table
from tests.services.replay.helpers import SPEC, rows
from tests.configs import paper_config

ROOT = Path(__file__).resolve().parents[3]


def config(router, **replay):
    over = [f"replay.{k}={v}" for k, v in replay.items()]
    # the helpers' rows carry their value as reward: a reward range wide enough for them (common/limits.py)
    cfg = paper_config(["sim.image_size=16", "run.name=t", "replay.expert_dir=''", "learner.batch_size=16",
                             "sim.reward_goal=100000"] + over)
    cfg.transport = router
    return cfg


@pytest.fixture
def replay(zenoh_router, request):
    cfg = config(zenoh_router, **getattr(request, "param", {}))
    server = server_from(cfg, Table(SPEC, cfg.replay))
    z = ZenohReplay(server, Keys("t"), cfg.transport)
    session = open_session(zenoh_router)
    time.sleep(0.3)
    yield server, session
    session.close()
    z.close()


def chunk(start, n, first=False):
    return rows(np.arange(start, start + n), [STEP_FIRST if first and i == 0 else STEP_MID for i in range(n)])


def send_chunks(writer, seqs):
    """Chunk c of 10 rows for each c in `seqs` (chunk 0 starts the episode); True once all are acked."""
    for c in seqs:
        writer.send(0, chunk(10 * c, 10, first=c == 0))
    return writer.wait_acked(seqs[-1], 20.0)


@pytest.mark.parametrize("replay", [{"min_size": 5, "capacity": 1000}], indirect=True)
def test_insert_ack_sample_priorities_stats(replay):
    server, session = replay
    writers = [TransitionWriter(session, Keys("t"), SPEC, f"a{i}") for i in range(2)]
    client = ReplayClient(session, Keys("t"), SPEC, timeout_s=5)
    for w in writers:
        for c in range(5):
            w.send(0, chunk(10 * c, 10, first=c == 0))
    assert all(w.wait_acked(4, 5.0) for w in writers)
    b = client.sample(32, "test", 0)
    assert b["frames"].shape == (32, 5, 16, 16) and b["frames"].dtype == np.uint16
    client.update_priorities(b["key"], np.full(32, 7.0))
    deadline = time.time() + 5
    while server.table.max_priority != 7.0 and time.time() < deadline:
        time.sleep(0.05)
    assert server.table.max_priority == 7.0
    st = client.stats()
    assert st["agent_rows_total"] == 100 and st["gaps"] == 0 and st["duplicates"] == 0 and st["rejected"] == 0


def test_gaps_duplicates_and_garbage_are_counted_and_serving_goes_on(replay):
    server, session = replay
    w = TransitionWriter(session, Keys("t"), SPEC, "a0")
    w.send(0, chunk(0, 3, first=True))      # seq 0
    w.send(0, chunk(3, 3))                   # seq 1
    assert w.wait_acked(1, 5.0)
    w.next_seq = 1
    w.send(0, chunk(3, 3))                   # seq 1 again: duplicate
    pub = session.declare_publisher(Keys("t").transitions("evil"))
    for raw in (b"", b"\x00\xff" * 50, os.urandom(300)):
        pub.put(raw)
    w.send(0, chunk(6, 3))                   # seq 2 still stored after the garbage
    assert w.wait_acked(2, 5.0)
    st = ReplayClient(session, Keys("t"), SPEC).stats()
    assert (st["gaps"], st["duplicates"], st["out_of_order"], st["agent_rows_total"]) == (0, 1, 0, 9)
    assert st["rejected"] >= 2  # the empty payload may not count as a message at all


def test_chunks_are_stored_in_sequence_and_a_missing_one_is_asked_for(tmp_path):
    cfg = paper_config(["sim.image_size=16", "run.name=t", "replay.expert_dir=''", "replay.wal=false"])
    server = server_from(cfg, Table(SPEC, cfg.replay))

    def insert(seq, held, into=server):
        raw = encode(into.schemas["transitions"], {"actor": "a0", "seq": seq, "held_from": held, "env": 0,
                                                   **chunk(10 * seq, 10, first=seq == 0)})
        done = into.handle_insert(raw)
        return None if done is None else decode(into.schemas["ack"], done[1])

    assert insert(0, 0)["seq"] == 0
    ack = insert(2, 1)                       # seq 1 was lost on the way; its sender still holds it
    assert (ack["seq"], ack["resend"]) == (0, 1) and server.table.agent_total == 10
    assert insert(1, 1)["resend"] == 0 and insert(2, 1)["seq"] == 2
    assert (server.counts["out_of_order"], server.counts["gaps"], server.table.agent_total) == (1, 0, 30)
    # the server acknowledged up to 2: a sender claiming 3 and 4 are lost is not a2's (common/limits.py)
    assert insert(9, 5) is None and server.counts["rejected"] == 1
    # a server restarted from a snapshot alone may be behind what a0 was acknowledged: a gap is believed
    server.snapshot(tmp_path)
    restarted = server_from(cfg, Table(SPEC, cfg.replay))
    assert restarted.restore(tmp_path)
    assert insert(9, 5, restarted)["seq"] == 2  # 3, 4 are gone for good, 5 .. 8 are still held: wait
    assert insert(5, 5, restarted)["seq"] == 5 and restarted.counts["gaps"] == 2
    server = restarted
    ask = encode(server.schemas["watermark_request"], {"actor": "a0"})
    assert decode(server.schemas["ack"], server.handle_watermark(ask, pipeline_empty=True))["resend"] == 1
    assert decode(server.schemas["ack"], server.handle_watermark(ask, pipeline_empty=False))["resend"] == 0  # busy


def test_a_server_restarted_with_no_state_takes_the_stream_from_seq_0_and_no_forged_start(zenoh_router):
    """The server holds nothing of a0 (restarted with neither snapshot nor log), while a0's writer is at
    seq 3: a0's stream starts again at wire seq 0 with the chunks it holds; a stranger's start at seq
    10^12 or a resume at a seq the server never saw costs only its own chunk."""
    cfg = config(zenoh_router, wal=False)
    session = open_session(zenoh_router)
    first = server_from(cfg, Table(SPEC, cfg.replay))
    z = ZenohReplay(first, Keys("t"), cfg.transport)
    time.sleep(0.3)
    w = TransitionWriter(session, Keys("t"), SPEC, "a0")
    try:
        assert send_chunks(w, range(3))
        z.close()
        second = server_from(cfg, Table(SPEC, cfg.replay))
        z = ZenohReplay(second, Keys("t"), cfg.transport)
        time.sleep(0.3)
        stranger = session.declare_publisher(Keys("t").transitions("a0"))
        for seq, held in ((10**12, 10**12), (3, 3), (10**12, 0)):
            stranger.put(encode(second.schemas["transitions"], {"actor": "a0", "seq": seq, "held_from": held,
                                                                "env": 0, **chunk(0, 3, first=True)}))
        for c in (3, 4):
            w.send(0, chunk(10 * c, 10))     # held_from 3 on a server that holds nothing of a0: refused
        assert not w.wait_acked(4, 1.0)
        assert w.recover(5.0) == "restarted" and w.base == 3 and w.lost == 3
        assert w.wait_acked(4, 10.0) and not w.outbox
        w.send(0, chunk(50, 10))             # a0's seq 5 is wire seq 2 from now on
        assert w.wait_acked(5, 10.0) and w.acked == 5
        st = ReplayClient(session, Keys("t"), SPEC).stats()
        assert second.watermarks["a0"] == 2 and st["agent_rows_total"] == 30 and st["gaps"] == 0
        assert st["rejected"] == 5 and st["duplicates"] == 0  # three forged, then a0's 3 and 4 before it started again
    finally:
        z.close()
        session.close()


@pytest.mark.parametrize("replay", [{"min_size": 100, "sample_timeout_s": 0.2}], indirect=True)
def test_sample_before_min_size_says_not_ready(replay):
    _, session = replay
    with pytest.raises(ReplayNotReady, match="0/100"):
        ReplayClient(session, Keys("t"), SPEC).sample(8, "test", 0)


@pytest.mark.parametrize("replay", [{"min_size": 20, "samples_per_insert": 1, "error_buffer": 40,
                                     "insert_queue": 2}], indirect=True)
def test_slow_learner_slows_inserts_and_nothing_is_dropped(replay):
    server, session = replay
    w = TransitionWriter(session, Keys("t"), SPEC, "a0")
    sender = threading.Thread(target=lambda: [w.send(0, chunk(10 * c, 10, first=c == 0)) for c in range(40)])
    sender.start()
    time.sleep(1.5)
    stalled_at = w.acked
    assert stalled_at < 39  # the rate limiter holds inserts back while nobody samples
    client = ReplayClient(session, Keys("t"), SPEC, timeout_s=5)
    deadline = time.time() + 30
    while w.acked < 39 and time.time() < deadline:
        try:
            client.sample(16, "test", 0)
        except ReplayNotReady:
            pass
    sender.join(10)
    st = client.stats()
    assert w.acked == 39 and st["agent_rows_total"] == 400 and st["gaps"] == 0 and st["duplicates"] == 0


def test_service_snapshots_on_sigterm_and_restores(zenoh_router, tmp_path):
    ep = zenoh_router.connect[0]
    args = [sys.executable, "-m", "services.replay", "sim.image_size=16", "sim.memory_bins=0",
            "learner.barrier_weight=0", "run.name=t",
            "replay.expert_dir=''",  # the helpers' rows: the paper's P_t of 4, which the default preset extends
            f"replay.snapshot_dir={tmp_path}", "transport.mode=client", f"transport.connect=[{ep}]",
            "replay.min_size=1"]
    proc = subprocess.Popen(args, cwd=ROOT)
    session = open_session(zenoh_router)
    try:
        time.sleep(2.0)
        w = TransitionWriter(session, Keys("t"), SPEC, "a0")
        assert send_chunks(w, range(3))
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
        assert list(tmp_path.glob("snapshot-*.json"))
        proc = subprocess.Popen(args, cwd=ROOT)
        client = ReplayClient(session, Keys("t"), SPEC, timeout_s=2)
        deadline, st = time.time() + 30, None
        while st is None and time.time() < deadline:
            try:
                st = client.stats()
            except TimeoutError:
                time.sleep(0.5)
        assert st["restored_agent_rows"] == 30 and st["agent_rows_total"] == 30
        assert client.watermark("a0") == 2 and client.watermark("nobody") == -1
        w.send(0, chunk(30, 10))   # seq 3 continues the restored watermark: no gap
        assert w.wait_acked(3, 20.0)
        assert client.stats()["gaps"] == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        session.close()


def test_the_last_snapshot_is_written_though_a_zenoh_session_does_not_close_in_time(zenoh_router, tmp_path):
    # Zenoh gives a close 10 s to flush to a peer that stopped reading and then raises; the service's way out
    # must still write the snapshot a restart restores.
    cfg = config(zenoh_router, snapshot_dir=tmp_path, snapshot_every_s=0, min_size=1)
    cfg.sim.memory_bins = 0  # the helpers' rows: the paper's P_t of 4
    service = ReplayService(cfg)
    session = open_session(zenoh_router)
    stuck = service.zenoh.query_session

    class DoesNotClose:
        def __getattr__(self, name):
            return getattr(stuck, name)

        def close(self):
            raise zenoh.ZError("close operation timed out!")

    try:
        time.sleep(0.3)
        assert send_chunks(TransitionWriter(session, Keys("t"), SPEC, "a0"), range(3))
        service.zenoh.query_session = DoesNotClose()
        stop = threading.Event()
        stop.set()
        service.run(stop)
        st = build_server(cfg).stats()
        assert st["restored_agent_rows"] == 30 and st["wal_replayed_chunks"] == 0  # from the snapshot alone
    finally:
        stuck.close()
        session.close()


def test_service_killed_with_sigkill_restarts_with_every_acked_chunk(zenoh_router, tmp_path):
    ep = zenoh_router.connect[0]
    args = [sys.executable, "-m", "services.replay", "sim.image_size=16", "sim.memory_bins=0",
            "learner.barrier_weight=0", "run.name=t",
            "replay.expert_dir=''",  # the helpers' rows: the paper's P_t of 4, which the default preset extends
            f"replay.snapshot_dir={tmp_path}", "replay.snapshot_every_s=1", "transport.mode=client",
            f"transport.connect=[{ep}]", "replay.min_size=1", "replay.samples_per_insert=0"]  # no learner here
    proc = subprocess.Popen(args, cwd=ROOT)
    session = open_session(zenoh_router)
    client = ReplayClient(session, Keys("t"), SPEC, timeout_s=2)

    def stats():
        deadline = time.time() + 30
        while time.time() < deadline:
            try:
                return client.stats()
            except TimeoutError:
                time.sleep(0.5)
        raise TimeoutError("the replay service did not come up")

    try:
        stats()
        w = TransitionWriter(session, Keys("t"), SPEC, "a0")
        assert send_chunks(w, range(3))
        deadline = time.time() + 20
        while not list(tmp_path.glob("snapshot-*.json")):  # a periodic snapshot covers the first three
            assert time.time() < deadline
            time.sleep(0.2)
        for c in range(3, 6):
            w.send(0, chunk(10 * c, 10))
        assert w.wait_acked(5, 20.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        for c in range(6, 8):                # sent while the server is down: nobody receives them
            w.send(0, chunk(10 * c, 10))
        proc = subprocess.Popen(args, cwd=ROOT)
        st = stats()
        assert st["agent_rows_total"] == 60 and st["gaps"] == 0 and client.watermark("a0") == 5
        assert st["restored_agent_rows"] + 10 * st["wal_replayed_chunks"] == 60
        assert not w.wait_acked(7, 0.5) and w.recover(5.0) == "restarted"  # a new epoch: resend 6, 7
        assert w.wait_acked(7, 20.0) and w.resent == 2 and not w.outbox
        st = client.stats()
        assert st["agent_rows_total"] == 80 and st["gaps"] == 0 and st["duplicates"] == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        session.close()
