import json

import numpy as np
import pytest

from common.durable import atomic_open, atomic_write_bytes, sha256_file
from services.replay.snapshot import FORMAT_V2, latest_good_snapshot, save_snapshot
from services.replay.table import STATE_ARRAYS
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


OPEN = episode_rows(5000, 9)


def wrapped_table(sampler="prioritized", capacity=32):
    """Two interleaved streams past the ring's capacity, one episode left open, priorities
    updated (some stale), samples drawn (beta moved), and an unused tail in the expert region."""
    t = make_table(capacity=capacity, expert_rows=15, sampler=sampler)
    t.load_expert([expert_episode(5, 1000), expert_episode(5, 2000)])  # 12 of 15 expert rows
    rng = np.random.default_rng(0)
    for i in range(12):
        t.insert(("a", i % 2), episode_rows(100 * i, 4 + i % 3))
        b = t.sample(rng, 8)
        t.update_priorities(b["key"], rng.uniform(0, 5, len(b["key"])))
    t.insert(("a", 1), {k: v[:6] for k, v in OPEN.items()})  # an episode still open: no LAST yet
    t.update_priorities(np.array([t.E, t.E + 1, 3]), np.array([9.0, 9.0, 0.25]))  # the first two are stale
    assert t.agent_total > 2 * t.C and t.counters["stale_priority_updates"] >= 2 and t.counters["evicted_items"]
    return t


def assert_same_table(t, u):
    """Every array over its full length (so the unused slots too), the tree, scalars, counters, streams."""
    for name in STATE_ARRAYS + ("prev_slot", "next_slot"):
        np.testing.assert_array_equal(getattr(u, name), getattr(t, name), err_msg=name)
    np.testing.assert_array_equal(u.tree._sum, t.tree._sum)
    np.testing.assert_array_equal(u.tree._min, t.tree._min)
    assert u.tree.count == t.tree.count
    assert (u.expert_filled, u.agent_total, u.sample_calls, u.max_priority) == \
        (t.expert_filled, t.agent_total, t.sample_calls, t.max_priority)
    assert u.counters == t.counters and u.streams == t.streams


def assert_continue_alike(t, u):
    """Both draw the same batches, then take the same inserts and updates and still agree."""
    for seed in range(3):
        a, b = t.sample(np.random.default_rng(seed), 32), u.sample(np.random.default_rng(seed), 32)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for tbl in (t, u):
        tbl.insert(("a", 1), {k: v[6:] for k, v in OPEN.items()})  # linked to the restored stream's last row
        tbl.insert(("a", 0), episode_rows(7000, 5))
        tbl.update_priorities(a["key"], np.linspace(0.1, 4.0, len(a["key"])))
    assert_same_table(t, u)
    a, b = t.sample(np.random.default_rng(9), 64), u.sample(np.random.default_rng(9), 64)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("sampler", ["prioritized", "mix", "uniform"])
def test_a_wrapped_ring_restores_exactly(tmp_path, sampler):
    t = wrapped_table(sampler)
    save_snapshot(tmp_path, t.state_dict(), {})
    u = make_table(capacity=32, expert_rows=15, sampler=sampler)
    u.load_state_dict(latest_good_snapshot(tmp_path).state)
    assert_same_table(t, u)
    assert_continue_alike(t, u)


def test_a_ring_that_has_not_wrapped_restores_exactly(tmp_path):
    t = make_table(capacity=64, expert_rows=8)
    t.insert(("a", 0), episode_rows(0, 6))
    t.update_priorities(np.array([8, 9]), np.array([2.0, 0.0]))
    save_snapshot(tmp_path, t.state_dict(), {})
    state = latest_good_snapshot(tmp_path).state
    assert len(state["agent_depth_mm"]) == 7 and len(state["expert_depth_mm"]) == 0
    u = make_table(capacity=64, expert_rows=8)
    u.load_state_dict(state)
    assert_same_table(t, u)
    assert_continue_alike(t, u)


def test_a_restore_onto_a_used_table_leaves_nothing_of_it(tmp_path):
    t = make_table(capacity=32, expert_rows=15)
    t.insert(("a", 0), episode_rows(0, 5))             # 6 of 32 ring slots, no expert rows
    save_snapshot(tmp_path, t.state_dict(), {})
    u = wrapped_table()                                # every slot of the ring used, 12 expert rows
    u.load_state_dict(latest_good_snapshot(tmp_path).state)
    assert_same_table(t, u)
    assert_continue_alike(t, u)


def save_v2_snapshot(directory, t, server_meta):
    """A snapshot as format 2 wrote it: every preallocated array and both whole tree arrays."""
    state = {name: getattr(t, name) for name in STATE_ARRAYS}
    state["tree_sum"], state["tree_min"] = t.tree._sum, t.tree._min
    meta = {"table": {"E": t.E, "C": t.C, "K": t.K, "image_size": t.spec.image_size,
                      "expert_filled": t.expert_filled, "agent_total": t.agent_total,
                      "sample_calls": t.sample_calls, "max_priority": t.max_priority,
                      "counters": dict(t.counters), "streams": [[a, e, last] for (a, e), last in t.streams.items()]},
            "server": server_meta}
    state["meta_json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    data_path = directory / "snapshot-000001.npz"
    with atomic_open(data_path) as f:
        np.savez(f, **state)
    info = {"format": FORMAT_V2, "data": data_path.name, "sha256": sha256_file(data_path),
            "bytes": data_path.stat().st_size, "created": 0.0,
            "agent_total": t.agent_total, "expert_rows": t.expert_filled}
    atomic_write_bytes(directory / "snapshot-000001.json", json.dumps(info).encode())
    return data_path


def test_a_format_2_snapshot_from_an_older_run_still_restores_exactly(tmp_path):
    t = wrapped_table()
    save_v2_snapshot(tmp_path, t, {"watermarks": {"a": 7}})
    r = latest_good_snapshot(tmp_path)
    assert r.problems == [] and r.server == {"watermarks": {"a": 7}}
    u = make_table(capacity=32, expert_rows=15)
    u.load_state_dict(r.state)
    assert_same_table(t, u)
    assert_continue_alike(t, u)
    save_snapshot(tmp_path, u.state_dict(), {})  # the next one is written as format 3 beside it
    assert json.loads((tmp_path / "snapshot-000002.json").read_text())["format"] == "sesa-replay-snapshot/3"


def test_an_unknown_format_is_refused(tmp_path):
    save_snapshot(tmp_path, filled_table().state_dict(), {})
    info_path = tmp_path / "snapshot-000001.json"
    info_path.write_text(info_path.read_text().replace("sesa-replay-snapshot/3", "sesa-replay-snapshot/1"))
    r = latest_good_snapshot(tmp_path)
    assert r.state is None and "unknown format" in r.problems[0]


def test_a_snapshot_holds_the_used_rows_not_the_capacity(tmp_path):
    t = make_table(capacity=640, expert_rows=12)        # 10x the rows it will hold
    t.load_expert([expert_episode(5, 1000), expert_episode(5, 2000)])
    for i in range(8):
        t.insert(("a", 0), episode_rows(100 * i, 5))     # 48 agent rows: 60 of 652 slots used
    old = save_v2_snapshot(tmp_path / "v2", t, {}).stat().st_size
    new = save_snapshot(tmp_path / "v3", t.state_dict(), {}).stat().st_size
    assert new < old / 3, (new, old)
    assert not {"tree_sum", "tree_min", "depth_mm"} & set(latest_good_snapshot(tmp_path / "v3").state)


def test_a_snapshot_whose_arrays_do_not_fit_its_counts_is_refused_and_the_table_kept(tmp_path):
    t = filled_table()
    state = t.state_dict()
    state["agent_priority"] = state["agent_priority"][:-1]
    u = filled_table()
    before = u.depth_mm.copy()
    with pytest.raises(ValueError, match="agent_priority"):
        u.load_state_dict(state)
    np.testing.assert_array_equal(u.depth_mm, before)
    assert_same_table(filled_table(), u)
