"""Ctrl-C on a running `sesa train`, as a terminal sends it (SIGINT to the whole process group):
collection and learning halt at once, the checkpoint and snapshot are written, a second Ctrl-C
skips the final evaluation and says so (a SIGTERM, as docker or Ray send, counts as one: Ray's own
handler would end the driver uncleanly), the process exits 0, and the run resumes.
While it runs, each service's process is titled after it (`ray::actor-0`, not `ray::RolloutActor`)."""

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from common.metrics import LEARNER_UPDATES, target_file_name
from tests.processes import session_pids, stop_session

# A hang guard, not a speed claim (a loaded machine took 10.7 s): that the second signal skipped the
# 500-episode evaluation is asserted by what the run says and leaves, and the halt's promptness by its
# update count; the seconds a stop takes are measured in docs/results.md ("Stopping a run").
EXIT_WITHIN_S = 120.0


def _learner_updates(sd_dir: Path) -> float | None:
    """sesa_learner_updates_total from the learner's own /metrics (None until it serves)."""
    target = sd_dir / target_file_name("tiny", "learner", "tiny")
    try:
        url = f"http://{json.loads(target.read_text())[0]['targets'][0]}/metrics"
        text = urllib.request.urlopen(url, timeout=2).read().decode()
    except (OSError, ValueError, KeyError, IndexError):
        return None
    m = re.search(rf"^{LEARNER_UPDATES.name}{{[^}}]*}} ([0-9.e+]+)$", text, re.M)
    return float(m.group(1)) if m else None


def _titles(sid: int) -> set[str]:
    """The process titles of a session, as `ps` shows them, less a task's `.method` suffix."""
    titles = set()
    for pid in session_pids(sid):
        try:
            titles.add(Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode().split(".")[0].strip())
        except OSError:
            pass
    return titles


def _sesa_train(tmp_path: Path, *overrides: str, resume: bool = False) -> subprocess.Popen:
    args = [sys.executable, "-m", "services.cli", "train", "--preset", "tiny", f"run.dir={tmp_path}",
            f"replay.expert_dir={tmp_path / 'expert'}", *overrides]
    if resume:
        args = [sys.executable, "-m", "services.cli", "train", "--resume", str(tmp_path / "tiny"), *overrides]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, cwd=Path(__file__).parents[2])


def _wait_for(pred, timeout_s: float, what: str, proc: subprocess.Popen):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        assert proc.poll() is None, f"sesa train exited ({proc.returncode}) before {what}: {proc.stderr.read()[-3000:]}"
        time.sleep(0.2)
    raise AssertionError(f"no {what} within {timeout_s} s")


def _saved(progress: Path) -> bool:
    """progress.json as a stop leaves it, after the checkpoint and the snapshot (each poll writes one too)."""
    try:
        return json.loads(progress.read_text())["saved"]
    except (FileNotFoundError, json.JSONDecodeError):
        return False


def test_ctrl_c_halts_at_once_saves_and_a_second_skips_the_final_evaluation(tmp_path):
    run, sd_dir = tmp_path / "tiny", tmp_path / "prometheus"
    # No step limit, and a final evaluation long enough that only the second Ctrl-C ends it in time.
    proc = _sesa_train(tmp_path, "train.total_env_steps=0", "actor.final_eval_episodes=500")
    try:
        _wait_for(lambda: (_learner_updates(sd_dir) or 0) > 20, 240, "learning", proc)
        assert {"ray::replay", "ray::learner", "ray::evaluator", "ray::actor-0", "ray::actor-1",
                "ray::router"} <= _titles(proc.pid)
        first = _learner_updates(sd_dir)
        time.sleep(1.0)
        rate = _learner_updates(sd_dir) - first  # updates per second, for the bound below
        at_signal = _learner_updates(sd_dir)
        os.killpg(proc.pid, signal.SIGINT)
        _wait_for(lambda: _saved(run / "progress.json"), EXIT_WITHIN_S, "the stop's progress.json", proc)
        os.killpg(proc.pid, signal.SIGTERM)  # during the final evaluation (docker stop, ray job stop): skip it
        out, err = proc.communicate(timeout=EXIT_WITHIN_S)
    finally:
        stop_session(proc.pid)
    assert proc.returncode == 0, err[-3000:]
    assert "Ctrl-C again skips the final evaluation" in err
    assert "final evaluation skipped (second Ctrl-C or SIGTERM)" in err + out
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["final_eval_skipped"] and not (run / "final_eval.json").exists()
    progress = json.loads((run / "progress.json").read_text())
    # Halted at once: only the updates already under way when the signal came (a second's worth, at most
    # a few), not the tens of seconds of learning an evaluation before the halt used to give it.
    assert progress["updates"] - at_signal <= 2 * rate + 10, (progress, at_signal, rate)
    assert summary["rows_sent"] == summary["rows_stored"] and summary["replay_gaps"] == 0
    ckpts = sorted((run / "learner").glob("ckpt-*.sesa"))
    assert ckpts and int(ckpts[-1].stem.split("-")[1]) == progress["updates"]  # the halt's own checkpoint
    assert list((run / "replay").glob("snapshot-*.json"))

    # The saved run resumes: the learner goes on from its checkpoint, the replay from its snapshot.
    resumed = _sesa_train(tmp_path, f"train.total_env_steps={progress['env_steps'] + 300}",
                          "actor.final_eval_episodes=2", resume=True)
    try:
        out, err = resumed.communicate(timeout=300)
    finally:
        stop_session(resumed.pid)
    assert resumed.returncode == 0, err[-3000:]
    after = json.loads(out.strip().splitlines()[-1])
    assert after["env_steps"] >= progress["env_steps"] + 300 and after["updates"] > progress["updates"]
    assert after["rows_stored"] == after["rows_sent"] + summary["rows_sent"]
    final = json.loads((run / "final_eval.json").read_text())
    assert final["episodes"] == 2 and final["weight_version"] == after["updates"]  # the last policy evaluated
    episodes = list(csv.DictReader(open(run / "final_episodes.csv")))  # its episodes, to pair with another run's
    assert [(e["suite"], e["episode"]) for e in episodes] == [("standard", "0"), ("standard", "1")]
    assert sum(e["success"] == "True" for e in episodes) / 2 == final["success_rate"]
