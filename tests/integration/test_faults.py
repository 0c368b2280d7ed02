"""Fault injection on a real run: SIGKILL a rollout actor, the depth server, the replay server, the
learner and the node's Zenoh router (Ray restarts it on its address, every session reconnects), one
at a time, while training goes on. The run finishes, nothing any actor published is lost or stored
twice, and the learner continues from its checkpoint."""

import os
import signal
import time

import ray

from services.run.launcher import finish, prepare, running


def _wait(run, until, what, timeout_s=180.0):
    deadline = time.monotonic() + timeout_s
    while True:
        stats = run.poll()  # calls to a restarting service wait for it (max_task_retries)
        if until(stats):
            return stats
        assert time.monotonic() < deadline, f"timed out waiting for {what}: {stats}"
        time.sleep(0.5)


def test_every_service_killed_in_turn_loses_nothing(tmp_path):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}", "sim.image_size=32",
                           "sim.depth_source=model", "replay.snapshot_every_s=3", "learner.checkpoint_every=10",
                           "actor.ack_timeout_s=2", "train.total_env_steps=0"], resume=None)
    t0 = time.monotonic()
    with running(cfg) as run:
        _wait(run, lambda s: s["updates"] > 20 and min(a["next_seq"] for a in s["actors"]) > 3, "a running start")
        targets = [("actor", None), ("depth", run.depth), ("replay", run.replay), ("learner", run.learner),
                   ("router", run.router.handles[run.router.head])]
        for name, handle in targets:
            before = run.poll()
            pid = before["actors"][0]["pid"] if handle is None else ray.get(handle.pid.remote())
            os.kill(pid, signal.SIGKILL)

            def back(s, handle=handle, pid=pid, before=before):
                now = s["actors"][0]["pid"] if handle is None else ray.get(handle.pid.remote())
                return (now != pid and s["env_steps"] > before["env_steps"] + 60
                        and s["updates"] > before["updates"] + 5)

            after = _wait(run, back, f"the {name} to come back and the run to go on")
            if name == "learner":  # resumed from its checkpoint, not from update 0
                assert after["updates"] >= before["updates"] - 2 * cfg.learner.checkpoint_every
        out = finish(run, t0)
    assert out["replay_gaps"] == 0  # chunks are stored in sequence: no gap means nothing was lost
    for actor, (last_sent, acked) in out["seqs"].items():
        assert last_sent == acked, f"{actor}: sent up to {last_sent}, stored up to {acked}"
    assert out["updates"] > 0 and out["last_eval"]["weight_version"] >= 0

