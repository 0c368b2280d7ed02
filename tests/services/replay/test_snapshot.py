import numpy as np

from services.replay.snapshot import latest_good_snapshot, save_snapshot
from tests.services.replay.helpers import episode_rows, expert_episode, make_table


def filled_table():
    t = make_table(capacity=16, expert_rows=6)
    t.load_expert([expert_episode(5, 1000)])
    for i in range(5):
        t.insert(("a", 0), episode_rows(10 * i, 4))
    t.update_priorities(np.array([6, 7]), np.array([3.0, 0.5]))
    return t


def test_snapshot_restore_continues_identically(tmp_path):
    t = filled_table()
    save_snapshot(tmp_path, t.state_dict(), {"watermarks": {"a": 4}})
    r = latest_good_snapshot(tmp_path)
    assert r.problems == [] and r.server == {"watermarks": {"a": 4}}
    u = make_table(capacity=16, expert_rows=6)
    u.load_state_dict(r.state)
    for tbl in (t, u):  # both go on the same way
        tbl.insert(("a", 0), episode_rows(500, 3))
    a, b = t.sample(np.random.default_rng(3), 32), u.sample(np.random.default_rng(3), 32)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_corrupted_snapshot_is_refused_and_the_previous_one_used(tmp_path):
    t = filled_table()
    save_snapshot(tmp_path, t.state_dict(), {"n": 1})
    t.insert(("a", 0), episode_rows(900, 2))
    newest = save_snapshot(tmp_path, t.state_dict(), {"n": 2})
    raw = bytearray(newest.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    newest.write_bytes(bytes(raw))
    r = latest_good_snapshot(tmp_path)
    assert r.server == {"n": 1} and len(r.problems) == 1 and "checksum" in r.problems[0]


def test_truncated_snapshot_and_no_snapshot(tmp_path):
    assert latest_good_snapshot(tmp_path).state is None
    path = save_snapshot(tmp_path, filled_table().state_dict(), {})
    path.write_bytes(path.read_bytes()[:100])
    r = latest_good_snapshot(tmp_path)
    assert r.state is None and "truncated" in r.problems[0]


def test_only_the_last_two_are_kept(tmp_path):
    t = filled_table()
    for _ in range(4):
        save_snapshot(tmp_path, t.state_dict(), {})
    assert len(list(tmp_path.glob("*.npz"))) == 2 and len(list(tmp_path.glob("*.json"))) == 2
