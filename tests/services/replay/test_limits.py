"""Messages that pass the schema but not common sense (common/limits.py): each is refused and counted
under its reason, the real actor's stream goes on storing every row, and no batch the learner gets
holds a value outside the limits."""

import numpy as np
import pytest

from common.config import load_config
from common.episodes import EpisodeFormatError, EpisodeWriter, iter_episodes
from common.limits import RowLimits, priority_cap, reward_bounds
from common.sim.wrappers import OracleDepth
from common.spec import STEP_FIRST, STEP_LAST, STEP_MID, make_spec
from common.wire import SEMANTIC_REASONS, encode
from services.evaluation.collect import collect_expert
from services.actor.worker import worker_from
from services.replay.client import LocalReplayClient, LocalTransitionWriter
from services.replay.server import build_server


def _config(tmp_path, *extra):
    return load_config("tiny", ["sim.depth_source=oracle", "sim.max_episode_steps=40", "actor.envs_per_actor=1",
                                "actor.chunk_rows=8", "replay.expert_dir=", "replay.wal=false",
                                "replay.samples_per_insert=0", "replay.min_size=20",
                                f"replay.snapshot_dir={tmp_path / 'snap'}", *extra])


def _rejects(server, endpoint: str) -> dict[str, float]:
    """The reasons counted at an endpoint (each is exposed at 0 from the start; those are left out)."""
    out = {}
    for family in server.metrics.registry.collect():
        for s in family.samples:
            if s.name == "sesa_wire_rejects_total" and s.labels.get("endpoint") == endpoint:
                out[s.labels["reason"]] = out.get(s.labels["reason"], 0.0) + s.value
    return {r: n for r, n in out.items() if n}


def len_rows(rows: dict) -> int:
    return len(rows["step_type"])


def _hostile(chunk: dict, what: str) -> dict:
    c = {k: v.copy() for k, v in chunk.items()}
    if what == "reward":
        c["reward"][0] = 3e38
    elif what == "action":
        c["action"][0, 1] = 1e9
    elif what == "pos":
        c["pos"][0, 0] = 1e20
    elif what == "depth":
        c["depth_mm"][0, 0, 0] = 60000
    elif what == "order":  # a FIRST row in the middle of an episode
        c["step_type"][2] = STEP_FIRST
    elif what == "done":  # an episode that ends on a step into a MID row
        c["terminated"][1] = True
    return c


def _recorded_worker(cfg, server):
    """actor-0's rollout worker writing to `server`, every chunk it sends also kept in `sent`."""
    writer, sent = LocalTransitionWriter(server, "actor-0"), []
    send = writer.send
    writer.send = lambda env, rows: (sent.append(rows), send(env, rows))[1]
    return worker_from(cfg, "actor-0", 0, OracleDepth(), writer), writer, sent


def test_hostile_rows_are_refused_by_reason_and_the_real_stream_stores_every_row(tmp_path):
    cfg = _config(tmp_path)
    server = build_server(cfg)
    worker, writer, sent = _recorded_worker(cfg, server)
    for _ in range(30):
        worker.step()
    real = next(r for r in sent if (r["step_type"] == STEP_MID).all())  # a mid-episode chunk to dress up

    def forge(rows, seq=None, held=None, actor="actor-0"):
        seq = writer.next_seq if seq is None else seq  # the next seq: only the values are wrong
        raw = encode(server.schemas["transitions"], {"actor": actor, "seq": seq,
                                                     "held_from": seq if held is None else held, "env": 0, **rows})
        return server.handle_insert(raw)

    stored = server.table.agent_total
    for what in ("reward", "action", "pos", "depth", "order", "done"):
        assert forge(_hostile(real, what)) is None, what
    last = server.watermarks["actor-0"]
    assert forge(real, seq=10**12) is None                        # a watermark far ahead would silence actor-0
    for _ in range(200):  # to an episode's end: the stream's last stored row a LAST
        if sent[-1]["step_type"][-1] == STEP_LAST and server.table.agent_total == sum(map(len_rows, sent)):
            break
        worker.step()
    assert sent[-1]["step_type"][-1] == STEP_LAST
    stored, last = server.table.agent_total, server.watermarks["actor-0"]
    assert forge(real) is None                                    # MID rows right after the LAST row
    assert forge(real, seq=last + 3) is None                      # a gap would skip its next two chunks
    assert server.table.agent_total == stored
    keys = LocalReplayClient(server).sample(8, "test", 0)["key"]
    assert server.handle_priorities(encode(server.schemas["priorities"], {
        "key": keys, "priority": np.full(len(keys), 1e300)})) == 0
    assert server.table.max_priority < priority_cap(cfg.sim, cfg.learner.gamma)

    want = {"reward": 1, "action": 1, "pos": 1, "depth": 1, "order": 3, "stream": 2}
    got = _rejects(server, "insert")
    assert {r: got.get(r, 0) for r in want} == want and set(want) <= set(SEMANTIC_REASONS)
    assert _rejects(server, "priorities") == {"priority": 1.0}

    for _ in range(60):  # the real actor goes on: every chunk it publishes is stored
        worker.step()
    worker.close()
    assert writer.acked == writer.next_seq - 1
    assert server.table.agent_total == sum(map(len_rows, sent)) and server.counts["gaps"] == 0

    limits = RowLimits.of(cfg.sim)
    for _ in range(20):  # and nothing outside the limits reaches a batch
        b = LocalReplayClient(server).sample(16, "test", 0)
        lo, hi = reward_bounds(cfg.sim)
        assert ((b["reward"] >= lo) & (b["reward"] <= hi)).all() and (np.abs(b["action"]) <= 1).all()
        for pos in (b["pos"], b["next_pos"]):
            assert ((pos >= limits.pos_low) & (pos <= limits.pos_high)).all()
        assert b["frames"].max() <= limits.depth_mm_max


def _forge_first(server, actor, seq, held=None):
    """A stranger's chunk on `actor`'s stream: one well-formed episode of 3 rows at `seq`."""
    row = {"step_type": np.array([STEP_FIRST, STEP_MID, STEP_LAST], np.uint8),
           "depth_mm": np.full((3, 16, 16), 1000, np.uint16), "pos": np.zeros((3, 4), np.float32),
           "action": np.zeros((3, 2), np.float32), "reward": np.zeros(3, np.float32),
           "terminated": np.array([False, True, False]), "truncated": np.zeros(3, bool)}
    return server.handle_insert(encode(server.schemas["transitions"], {
        "actor": actor, "seq": seq, "held_from": seq if held is None else held, "env": 0, **row}))


def test_a_forged_first_chunk_costs_only_itself_and_the_real_stream_stores_every_row(tmp_path):
    """Issue 44 item 5: a stranger starts actor-0's stream at seq 10^12 before actor-0 has sent anything;
    then the real actor-0 sends from seq 0 and every one of its rows is stored."""
    cfg = _config(tmp_path)
    server = build_server(cfg)
    forged = [_forge_first(server, "actor-0", 10**12),  # a start nobody can prove
              _forge_first(server, "actor-0", cfg.actor.ack_window, held=0),  # past seq 0 plus the window
              _forge_first(server, "actor-0", 1, held=1)]  # a claimed gap before any chunk
    worker, writer, sent = _recorded_worker(cfg, server)
    for _ in range(60):
        worker.step()
    worker.close()
    assert len(sent) > 3 and writer.acked == writer.next_seq - 1
    assert server.table.agent_total == sum(map(len_rows, sent)) and server.counts["gaps"] == 0
    assert forged == [None] * 3 and _rejects(server, "insert") == {"stream": 3.0}


def test_a_stranger_can_neither_start_a_stream_past_seq_0_nor_speak_for_a_known_one(tmp_path):
    """Identity by sequence alone: a stream the server holds nothing of begins at seq 0 (held_from 0),
    the one start any writer can prove; a known stream goes on only from its watermark. With
    authentication on, the router's access control is what keeps a stranger off another actor's key."""
    cfg = _config(tmp_path)
    server = build_server(cfg)
    worker = worker_from(cfg, "actor-0", 0, OracleDepth(), LocalTransitionWriter(server, "actor-0"))
    for _ in range(20):
        worker.step()
    worker.close()
    last = server.watermarks["actor-0"]
    assert _forge_first(server, "mallory", 7) is None and "mallory" not in server.watermarks
    assert _forge_first(server, "mallory", 0) is not None and server.watermarks["mallory"] == 0
    assert _forge_first(server, "actor-0", last + 2, held=last + 2) is None  # a gap the server knows is not
    assert server.watermarks["actor-0"] == last  # untouched


def test_rows_within_limits_pass_and_each_limit_names_what_broke():
    cfg = load_config("tiny")
    limits = RowLimits.of(cfg.sim)
    n = 5
    good = {"step_type": np.array([STEP_MID, STEP_LAST, STEP_FIRST, STEP_MID, STEP_MID], np.uint8),
            "depth_mm": np.full((n, 16, 16), 5000, np.uint16),
            "pos": np.tile(np.array([cfg.sim.arena_size_m * 1.414, -np.pi, 0.22, 2.84], np.float32), (n, 1)),
            "action": np.array([[1, -1]] * n, np.float32), "reward": np.array([-100, 0, 0, 100, 0], np.float32),
            "terminated": np.array([True, False, False, False, False]), "truncated": np.zeros(n, bool)}
    limits.check(good)  # a chunk may open mid-episode (its stream goes on) and end mid-episode
    good["reward"][1] = 1e30  # a LAST row's step fields are not read
    limits.check(good)
    for field, index, value, reason in (("reward", 0, -100.01, "reward"), ("action", (3, 0), 1.001, "action"),
                                        ("pos", (2, 2), 0.3, "pos"), ("pos", (0, 0), -0.01, "pos"),
                                        ("depth_mm", (4, 3, 3), 5002, "depth"), ("step_type", 3, STEP_FIRST, "order"),
                                        ("terminated", 3, True, "order"), ("terminated", 0, False, "order")):
        bad = {k: v.copy() for k, v in good.items()}
        bad[field][index] = value
        with pytest.raises(Exception) as e:
            limits.check(bad)
        assert e.value.reason == reason, (field, index, value)
    mem = load_config("tiny", ["sim.memory_bins=3"]).sim
    rows = {**good, "pos": np.concatenate([good["pos"], np.full((n, 3), mem.memory_range_m, np.float32)], 1)}
    RowLimits.of(mem).check(rows)
    rows["pos"][0, 5] = mem.memory_range_m + 0.01
    with pytest.raises(Exception, match="pos"):
        RowLimits.of(mem).check(rows)
    assert priority_cap(cfg.sim, 0.99) == pytest.approx(10 * 2 * 100 / 0.01)


def test_expert_data_from_another_reward_is_refused_at_start(tmp_path):
    shaped = load_config("tiny", ["sim.reward_goal=500", "expert.episodes=1"])
    collect_expert(shaped, 1, tmp_path / "expert")
    sparse = load_config("tiny", [f"replay.expert_dir={tmp_path / 'expert'}", f"replay.snapshot_dir={tmp_path / 's'}"])
    with pytest.raises(EpisodeFormatError, match="recorded with sim.reward_goal=500.0; this config has sim.reward_goal=100.0"):
        build_server(sparse)
    # a set that records no config (written by hand) is held to this config's limits
    spec = make_spec(shaped.sim)
    with EpisodeWriter(tmp_path / "hand", spec, meta={"source": "hand"}) as writer:
        for entry, episode in iter_episodes(tmp_path / "expert", spec):
            writer.add(episode, success=entry["success"])
    with pytest.raises(EpisodeFormatError, match="outside this config's limits: reward"):
        build_server(load_config("tiny", [f"replay.expert_dir={tmp_path / 'hand'}", f"replay.snapshot_dir={tmp_path / 'h'}"]))
    build_server(load_config("tiny", ["sim.reward_goal=500", f"replay.expert_dir={tmp_path / 'expert'}",
                                      f"replay.snapshot_dir={tmp_path / 's2'}"]))


def test_expert_data_from_another_reward_within_this_ones_limits_is_refused_at_start(tmp_path):
    # a per-step term of -0.05 against -0.1: every reward in range, every one another config's
    collect_expert(load_config("tiny", ["sim.shaping_step=-0.05"]), 1, tmp_path / "expert")
    other = load_config("tiny", ["sim.shaping_step=-0.1", f"replay.expert_dir={tmp_path / 'expert'}",
                                 f"replay.snapshot_dir={tmp_path / 's'}"])
    with pytest.raises(EpisodeFormatError, match=r"recorded with sim.shaping_step=-0.05; this config has "
                                                 r"sim.shaping_step=-0.1"):
        build_server(other)
    # the depth source is not part of it: the stored depth is ground truth
    build_server(load_config("tiny", ["sim.shaping_step=-0.05", "sim.depth_source=model",
                                      f"replay.expert_dir={tmp_path / 'expert'}", f"replay.snapshot_dir={tmp_path / 's2'}"]))
