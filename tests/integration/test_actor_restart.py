"""A rollout actor's process is SIGKILLed mid-run: Ray restarts it and its sequence goes on."""

import os
import signal
import time

from services.run.launcher import finish, prepare, running


def test_killed_actor_is_restarted_without_loss_or_duplicates(tmp_path):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}"], resume=None)
    t0 = time.monotonic()
    with running(cfg) as run:
        before = run.poll()["actors"][0]
        while before["next_seq"] < 5:
            time.sleep(0.5)
            before = run.poll()["actors"][0]
        os.kill(before["pid"], signal.SIGKILL)
        deadline = time.monotonic() + 120
        while True:  # stats() on a restarting actor waits for the restart; then it must collect again
            after = run.poll()["actors"][0]
            if after["pid"] != before["pid"] and after["env_steps"] > 50:
                break
            assert time.monotonic() < deadline, "the killed actor did not come back"
            time.sleep(0.5)
        out = finish(run, t0)
    seq, acked = out["seqs"]["actor-0"]
    assert seq > before["next_seq"] - 1   # continued after the old sequence numbers, not from 0
    assert seq == acked                   # everything sent after the restart was stored
    assert out["replay_gaps"] == 0 and out["replay_duplicates"] == 0
