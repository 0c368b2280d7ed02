"""The write-ahead log: records survive as written, torn or corrupted tails are found and reported."""

import numpy as np

from common.wire import encode
from services.replay.server import build_server, server_from
from services.replay.table import Table
from services.replay.wal import ReplayReport, WriteAheadLog, read_segments
from tests.services.replay.helpers import SPEC
from tests.services.replay.test_server import chunk
from tests.configs import paper_config


def test_records_come_back_in_order_and_a_torn_tail_is_reported(tmp_path):
    wal = WriteAheadLog(tmp_path)
    payloads = [bytes([i]) * (100 + i) for i in range(5)]
    for p in payloads:
        wal.append(p)
    wal.close()
    report = ReplayReport()
    assert list(read_segments(tmp_path, 0, report)) == payloads and not report.bad_tails
    seg = next(tmp_path.glob("wal-*.log"))
    seg.write_bytes(seg.read_bytes()[:-30])  # the process died in the middle of the last record
    report = ReplayReport()
    assert list(read_segments(tmp_path, 0, report)) == payloads[:4] and len(report.bad_tails) == 1
    data = bytearray(seg.read_bytes())
    data[8 + 50] ^= 0xFF  # a flipped bit in the first record's payload: its crc no longer matches
    seg.write_bytes(bytes(data))
    report = ReplayReport()
    assert list(read_segments(tmp_path, 0, report)) == [] and "corrupt" in report.bad_tails[0]


def test_a_new_log_never_appends_after_an_old_tail_and_rotation_drops_covered_segments(tmp_path):
    first = WriteAheadLog(tmp_path)
    first.append(b"a")
    second = WriteAheadLog(tmp_path)  # a restarted server
    assert second.segment == first.segment + 1
    second.append(b"b")
    n = second.rotate()
    second.append(b"c")
    assert second.drop_before(n) == 2
    assert list(read_segments(tmp_path, 0, ReplayReport())) == [b"c"]


def _cfg(tmp_path):
    return paper_config(["sim.image_size=16", "run.name=t", "replay.expert_dir=''", "replay.min_size=1",
                              "sim.reward_goal=100000",  # the helpers' rows carry their value as reward
                              f"replay.snapshot_dir={tmp_path}"])


def _send(server, actor, seq, c):
    raw = encode(server.schemas["transitions"], {"actor": actor, "seq": seq, "held_from": seq, "env": 0, **c})
    assert server.handle_insert(raw) is not None


def test_a_server_that_dies_without_a_final_snapshot_restarts_with_everything_it_acked(tmp_path):
    cfg = _cfg(tmp_path)
    server = build_server(cfg)
    for seq in range(3):
        _send(server, "a0", seq, chunk(10 * seq, 10, first=seq == 0))
    server.snapshot(tmp_path)                  # covers seq 0-2; their log segment is dropped
    for seq in range(3, 6):
        _send(server, "a0", seq, chunk(10 * seq, 10))
    _send(server, "a1", 0, chunk(500, 7, first=True))
    expected = server.table.state_dict()
    del server                                 # killed: no final snapshot, the log is all there is
    again = build_server(cfg)
    st = again.stats()
    assert again.watermarks == {"a0": 5, "a1": 0} and st["restored_agent_rows"] == 30
    assert st["wal_replayed_chunks"] == 4 and st["agent_rows_total"] == 67 and st["gaps"] == 0
    for name in ("agent_depth_mm", "agent_prev", "agent_next", "agent_leaf"):
        np.testing.assert_array_equal(again.table.state_dict()[name], expected[name])
    _send(again, "a0", 5, chunk(60, 10))       # a resend of what was acked: dropped, counted
    assert again.stats()["duplicates"] == 1 and again.stats()["agent_rows_total"] == 67
    _send(again, "a0", 6, chunk(60, 10))       # the resume the snapshot and the log vouch for: stored
    for actor, seq in (("a0", 8), ("a2", 3)):  # a resume at a seq it never saw, a start past seq 0: refused
        raw = encode(again.schemas["transitions"], {"actor": actor, "seq": seq, "held_from": seq, "env": 0,
                                                    **chunk(0, 3, first=True)})
        assert again.handle_insert(raw) is None
    assert again.watermarks == {"a0": 6, "a1": 0} and again.stats()["agent_rows_total"] == 77


def test_without_a_log_an_in_process_server_keeps_working(tmp_path):
    cfg = _cfg(tmp_path)
    server = server_from(cfg, Table(SPEC, cfg.replay))
    _send(server, "a0", 0, chunk(0, 10, first=True))
    server.snapshot(tmp_path)
    assert not list(tmp_path.glob("wal-*")) and server.stats()["agent_rows_total"] == 10
