"""Replay shards drawn as one table: key space, the draw against one table, the run's rate limit."""

import dataclasses
import threading
import time

import numpy as np
import pytest
from scipy.stats import chisquare

from common.transport import Keys
from services.replay.client import LocalReplayClient, LocalTransitionWriter, ReplayNotReady
from services.replay.server import server_from
from services.replay.shards import KeySpace, ShardedReplayClient, mass_sizes, shard_of
from services.replay.table import Table
from tests.configs import paper_config
from tests.services.replay.helpers import SPEC, episode_rows, expert_episode

K = 3


def config(**replay):
    over = [f"replay.{k}={v}" for k, v in {"shards": K, "capacity": 512, "min_size": 1, "samples_per_insert": 0,
                                            **replay}.items()]
    return paper_config(["sim.image_size=16", "run.name=t", "replay.expert_dir=''", "sim.reward_goal=100000",
                         "learner.batch_size=16", *over])


def of_shard(cfg, s):
    return dataclasses.replace(cfg, replay=dataclasses.replace(cfg.replay, shard=s))


def equal_sizes(rng, batch, masses):
    """The naive split: the same share of the batch from every shard, whatever it holds."""
    n = np.full(len(masses), batch // len(masses))
    n[:batch % len(masses)] += 1
    return n


# (shard, base, length): a row is told by its depth frame's value (base + step); uneven masses per shard
AGENT = [(0, 1000, 9), (0, 1100, 7), (0, 1200, 5), (1, 2000, 4), (2, 3000, 8), (2, 3100, 6)]
EXPERT = [(0, 0, 3), (1, 100, 5), (2, 200, 2), (1, 300, 4)]


def priority(value):
    return 0.05 + (np.asarray(value) % 7) ** 2  # items of very different weight


def value(table, ids):
    return table.depth_mm[table.slot(ids), 0, 0].astype(np.int64)


def fill(table, episodes, agent):
    if not agent:
        table.load_expert([expert_episode(n, base) for _, base, n in episodes])
    for i, (_, base, n) in enumerate(episodes if agent else ()):
        table.insert(("a", i), episode_rows(base, n))


def set_priorities(table):
    ids = np.arange(table.E + table.agent_total)
    ids = ids[table.live(ids)]
    ids = ids[table.tree.get(table.slot(ids)) > 0]  # the items
    table.update_priorities(ids, priority(value(table, ids)))


def shards_and_one_table(cfg):
    """K shard servers and one table holding their union, every item at the same priority (by its value)."""
    servers = []
    for s in range(K):
        ex = [e for e in EXPERT if e[0] == s]
        t = Table(SPEC, cfg.replay, expert_rows=sum(n + 1 for *_, n in ex))
        fill(t, ex, agent=False)
        fill(t, [a for a in AGENT if a[0] == s], agent=True)
        set_priorities(t)
        servers.append(server_from(of_shard(cfg, s), t))
        servers[-1].limiter.inserted(t.agent_total)  # stored past the server: its rate limiter counts them here
    one = Table(SPEC, dataclasses.replace(cfg.replay, shards=1), expert_rows=sum(n + 1 for *_, n in EXPERT))
    fill(one, EXPERT, agent=False)
    fill(one, AGENT, agent=True)
    set_priorities(one)
    return servers, one


def one_table_probabilities(one):
    ids = np.arange(one.E + one.agent_total)
    ids = ids[one.live(ids)]
    leaf = one.tree.get(one.slot(ids))
    ids, leaf = ids[leaf > 0], leaf[leaf > 0]
    return dict(zip(value(one, ids).tolist(), leaf / leaf.sum())), len(ids), leaf.min() / leaf.sum()


def against_one_table(sizes, batches=300, batch=64):
    """(chi-square p of the sampled items against one table's P(i), the largest gap to its importance weights)."""
    cfg = config()
    servers, one = shards_and_one_table(cfg)
    p_one, n_items, p_min = one_table_probabilities(one)
    client = ShardedReplayClient([LocalReplayClient(s) for s in servers], cfg.replay, seed=3, sizes=sizes)
    try:
        counts, gap = dict.fromkeys(p_one, 0), 0.0
        for b in range(batches):
            got = client.sample(batch, "learner", drawn=b * batch)
            beta = cfg.replay.beta_start + min(1.0, b / cfg.replay.beta_steps) * (cfg.replay.beta_end -
                                                                                   cfg.replay.beta_start)
            drew = got["frames"][:, SPEC.frame_stack - 1, 0, 0].tolist()  # the item's own row: its value
            p = np.array([p_one[v] for v in drew])
            want = (n_items * p) ** -beta / (n_items * p_min) ** -beta  # Schaul et al., one table of the union
            gap = max(gap, float(np.abs(got["weight"] - want).max()), float(np.abs(got["prob"] - p).max()))
            for v in drew:
                counts[v] += 1
    finally:
        client.close()
    items = sorted(p_one)
    return chisquare([counts[v] for v in items], [batches * batch * p_one[v] for v in items]).pvalue, gap


@pytest.mark.parametrize("sizes", [mass_sizes, equal_sizes], ids=["by-mass", "naive-equal-split"])
def test_keys_drawn_from_three_shards_are_distributed_as_from_one_table_and_weighted_as_it(sizes):
    p, gap = against_one_table(sizes)
    one_table = p > 0.01 and gap < 1e-6
    assert one_table == (sizes is mass_sizes), (p, gap)  # the naive split must be caught


def test_global_keys_name_the_shard_and_keep_expert_keys_first():
    space = KeySpace([4, 0, 3])
    for s, ids in ((0, [0, 3, 4, 9]), (1, [0, 5]), (2, [0, 2, 3, 8])):
        keys = space.encode(s, np.array(ids))
        shard, back = space.decode(keys)
        assert (shard == s).all() and back.tolist() == ids
        assert ((keys < space.E) == (np.array(ids) < space.expert[s])).all()  # `key < E`: an expert item
    assert KeySpace([5]).encode(0, np.arange(9)).tolist() == list(range(9))  # one server: its own keys


def test_an_actor_goes_to_the_same_shard_in_every_process():
    assert [shard_of(f"actor-{i}", 2) for i in range(4)] == [0, 1, 1, 1]
    assert [shard_of(f"actor-{i}", 3) for i in range(4)] == [0, 2, 2, 1]
    assert all(shard_of(f"actor-{i}", 1) == 0 for i in range(8))


def test_one_server_keeps_its_keys_and_shards_get_their_own():
    assert Keys("r").for_shard(0, 1) == Keys("r") and Keys("r").transitions("a") == "sesa/r/replay/insert/a"
    k = Keys("r").for_shard(2, 3)
    assert (k.transitions("a"), k.sample, k.priorities, k.watermark, k.acks("a"), k.replay_service) == (
        "sesa/r/replay/shard-2/insert/a", "sesa/r/replay/shard-2/sample", "sesa/r/replay/shard-2/priorities",
        "sesa/r/replay/shard-2/watermark", "sesa/r/replay/shard-2/ack/a", "replay-2")


def test_samples_per_insert_holds_for_the_run_not_per_shard():
    """All inserts on shard 0, the items' mass spread over both: the run's ratio decides, not shard 1's
    (which, alone, has no agent rows and would never serve)."""
    cfg = config(shards=2, samples_per_insert=2, error_buffer=8, min_size=4, sample_timeout_s=0)
    servers = []
    for s in range(2):
        t = Table(SPEC, cfg.replay, expert_rows=6)
        t.load_expert([expert_episode(5, 100 * s)])
        servers.append(server_from(of_shard(cfg, s), t))
    writer = LocalTransitionWriter(servers[0], "actor-0")
    writer.send(0, episode_rows(1000, 9))  # 10 agent rows: the run may draw 10 * 2 + 8 - 4 * 2 = 20 items
    client = ShardedReplayClient([LocalReplayClient(s) for s in servers], cfg.replay, seed=1)
    try:
        drawn = 0
        for _ in range(5):
            got = client.sample(4, "learner", drawn)
            drawn += 4
            assert len(got["key"]) == 4
        with pytest.raises(ReplayNotReady):  # the sixth batch would pass the run's ratio
            client.sample(4, "learner", drawn)
        assert servers[1].limiter.others == 10  # shard 0's inserts, as the sampler heard them
    finally:
        client.close()



# ---- one shard of three killed under load, over Zenoh ------------------------------------------

WINDOW, CHUNK = 8, 10  # chunks a writer may have unacknowledged (<= actor.ack_window); rows a chunk


def start_shard(cfg, transport):
    from common.build import build
    from services.replay.server import ZenohReplay, build_server

    server = build_server(cfg)  # its snapshot and log, as a restarted service restores them
    return server, ZenohReplay(server, build(cfg).keys, transport)


def write(writer, chunks, stop_at):
    """`chunks` chunks of one episode, at most WINDOW unacknowledged (the actor's AckWindow, short)."""
    from tests.services.replay.test_server import chunk

    for c in chunks:
        while writer.next_seq - 1 - writer.acked >= WINDOW and time.monotonic() < stop_at:
            if not writer.wait_acked(writer.acked + 1, 0.5):
                writer.recover(1.0)  # a shard that is down answers nothing: the writer holds and asks again
        writer.send(0, chunk(CHUNK * c, CHUNK, first=c == 0))


def test_one_shard_of_three_killed_under_load_loses_nothing_and_sampling_goes_on(zenoh_router, tmp_path):
    from common.transport import open_session
    from services.replay.client import ReplayClient, TransitionWriter

    cfg = config(snapshot_dir=str(tmp_path), wal=True, snapshot_every_s=0)
    cfg.transport = zenoh_router
    shards = [start_shard(of_shard(cfg, s), zenoh_router) for s in range(K)]
    session = open_session(zenoh_router)
    actors = [f"actor-{i}" for i in range(6)]
    home = {a: shard_of(a, K) for a in actors}  # 0, 2, 2, 1, 1, 1
    killed = 1
    writers = {a: TransitionWriter(session, Keys("t").for_shard(home[a], K), SPEC, a) for a in actors}
    client = ShardedReplayClient([ReplayClient(session, Keys("t").for_shard(s, K), SPEC, timeout_s=2)
                                  for s in range(K)], cfg.replay, seed=0, probe_s=0.3)
    batches, sampling = [], threading.Event()

    def learner():
        drawn = 0
        while not sampling.is_set():
            try:
                got = client.sample(16, "learner", drawn)
            except ReplayNotReady:
                time.sleep(0.05)
                continue
            drawn += 16
            shard, _ = client.keyspace.decode(got["key"])
            client.update_priorities(got["key"], np.ones(16))
            batches.append((client.views[killed].up, set(shard.tolist())))

    time.sleep(0.3)
    stop_at = time.monotonic() + 120
    sampler = threading.Thread(target=learner, daemon=True)
    try:
        first = [threading.Thread(target=write, args=(w, range(10), stop_at)) for w in writers.values()]
        for t in first + [sampler]:
            t.start()
        for t in first:
            t.join(60)
        server, z = shards[killed]
        z.close()  # killed: what it acknowledged is in its log, nothing else survives (no snapshot)
        server.wal.close()
        rest = [threading.Thread(target=write, args=(w, range(10, 30), stop_at)) for w in writers.values()]
        for t in rest:
            t.start()
        while sum(not up for up, _ in batches) < 5:  # the learner goes on without it
            assert time.monotonic() < stop_at, "no batches while a shard was down"
            time.sleep(0.1)
        assert all(killed not in drew for up, drew in batches if not up)
        shards[killed] = start_shard(of_shard(cfg, killed), zenoh_router)  # back
        for t in rest:
            t.join(max(1.0, stop_at - time.monotonic()))
        for a, w in writers.items():
            while not w.wait_acked(w.next_seq - 1, 0.5):
                assert time.monotonic() < stop_at, f"{a}: not everything acknowledged"
                w.recover(1.0)
        n = len(batches)
        while not any(killed in drew for _, drew in batches[n:]):  # sampling is of the union again
            assert time.monotonic() < stop_at, "the returned shard is never drawn from"
            time.sleep(0.1)
    finally:
        sampling.set()
        sampler.join(10)
        client.close()
        for w in writers.values():
            w.close()
        session.close()
        for server, z in shards:
            z.close()
            server.wal.close()
    for s, (server, _) in enumerate(shards):
        st = server.stats()
        sent = sum(30 * CHUNK for a in actors if home[a] == s)
        assert (st["agent_rows_total"], st["gaps"]) == (sent, 0), s  # 0 rows lost


def test_each_shard_is_seeded_with_every_kth_expert_episode(monkeypatch, tmp_path):
    import common.episodes
    import services.replay.server as server_module
    from services.replay.server import build_server

    lengths = [3, 4, 5, 6, 7]
    monkeypatch.setattr(common.episodes, "read_manifest", lambda *a: {})  # the episodes as read from disk
    monkeypatch.setattr(common.episodes, "check_recorded_with", lambda *a: None)
    monkeypatch.setattr(common.episodes, "read_episodes", lambda *a: [expert_episode(n, 100 * i)
                                                                        for i, n in enumerate(lengths)])
    monkeypatch.setattr(server_module, "check_expert", lambda *a: None)
    cfg = config(expert_dir=str(tmp_path / "expert"), snapshot_dir=str(tmp_path / "replay"), wal=False)
    tables = [build_server(of_shard(cfg, s)).table for s in range(K)]
    assert [t.expert_filled for t in tables] == [sum(n + 1 for n in lengths[s::K]) for s in range(K)]
    firsts = [sorted(set(t.depth_mm[:t.expert_filled, 0, 0] // 100)) for t in tables]
    assert firsts == [[0, 3], [1, 4], [2]]  # episode i on shard i % K
