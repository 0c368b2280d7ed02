"""`sesa bench chaos`: a run whose services are SIGKILLed at random, one at a time, and what survives.

Every `--every-s` seconds on average (exponential gaps, seeded), one service of the run is killed
with SIGKILL, no warning: a rollout actor, the depth server (with `sim.depth_source=model`), the
replay server, the learner or the evaluator (a router's restart is
tests/integration/test_router_restart.py). The bench then waits until the
service is back (a new process) and the run has moved on past where it stood (env steps and
learner updates both higher), before the next kill: the run makes progress throughout, or the
bench fails saying what did not come back.

At the end (`finish`: actors drain, learner checkpoints, replay snapshots) it checks what a crash
must not cost: every actor's last sent chunk is its last acknowledged one (published == stored),
the replay saw no sequence gap and stored no chunk twice (`rows_stored` counts what it holds),
and the learner never stepped back by more than its checkpoint interval after a kill. The
summary (kills per service, rows checked, the learner's largest step back) goes to `--out`.
"""

from __future__ import annotations

import os
import random
import signal
import time
from collections import Counter

import ray

from common.config import Config
from services.bench.children import print_ray_logs


def _pids(run) -> dict[str, int]:
    stats = run.poll()
    out = {a["actor"]: a["pid"] for a in stats["actors"]}
    handles = {"replay": run.replay, "learner": run.learner, "evaluator": run.evaluator}
    if run.depth is not None:
        handles["depth"] = run.depth
    out.update(zip(handles, ray.get([h.pid.remote() for h in handles.values()])))
    return out


def run_chaos(cfg: Config, minutes: float, every_s: float, seed: int = 0, recover_s: float = 240.0,
              log=print) -> dict:
    """Kill a random service about every `every_s` seconds for `minutes`; the summary and checks."""
    from services.run.launcher import finish, running

    rng, kills, back_s, step_back = random.Random(seed), Counter(), [], 0
    t0 = time.monotonic()
    with running(cfg) as run:
        print_ray_logs()
        _until(run, lambda s: s["updates"] > 10 and s["env_steps"] > 200, "a running start", recover_s)
        end = time.monotonic() + 60.0 * minutes
        while time.monotonic() < end:
            time.sleep(min(rng.expovariate(1.0 / every_s), max(0.0, end - time.monotonic())))
            pids, before = _pids(run), run.poll()
            target = rng.choice(sorted(pids))
            os.kill(pids[target], signal.SIGKILL)
            killed = time.monotonic()

            def back(s, target=target, old=pids[target], before=before):
                return (s["env_steps"] > before["env_steps"] and s["updates"] > before["updates"]
                        and _pids(run)[target] != old)

            after = _until(run, back, f"{target} back and the run going on", recover_s)
            kills[target] += 1
            back_s.append(time.monotonic() - killed)
            lowest = min(after["updates"], run.poll()["updates"])
            step_back = max(step_back, before["updates"] - lowest)
            log(f"kill {sum(kills.values())}: {target} back in {back_s[-1]:.1f}s "
                f"(env steps {before['env_steps']} -> {after['env_steps']}, updates {before['updates']} -> "
                f"{after['updates']})")
        out = finish(run, t0)
    seqs_ok = all(sent == acked for sent, acked in out["seqs"].values())
    result = {"minutes": minutes, "kills": sum(kills.values()), "kills_by_service": dict(sorted(kills.items())),
              "services_killed": len(kills), "median_back_s": round(sorted(back_s)[len(back_s) // 2], 1) if back_s else None,
              "max_back_s": round(max(back_s), 1) if back_s else None,
              "rows_checked": out["rows_stored"], "replay_gaps": out["replay_gaps"],
              "replay_duplicates_dropped": out["replay_duplicates"], "published_eq_stored": seqs_ok,
              "seqs": out["seqs"], "learner_max_step_back": step_back,
              "checkpoint_every": cfg.learner.checkpoint_every, "env_steps": out["env_steps"],
              "updates": out["updates"], "wall_s": out["wall_s"]}
    result["ok"] = bool(seqs_ok and out["replay_gaps"] == 0 and step_back <= cfg.learner.checkpoint_every
                        and result["kills"] > 0)
    return result


def _until(run, cond, what: str, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        stats = run.poll()
        if cond(stats):
            return stats
        if time.monotonic() > deadline:
            raise TimeoutError(f"sesa bench chaos: {what}: not within {timeout_s:.0f}s ({stats['env_steps']} env "
                               f"steps, {stats['updates']} updates)")
        time.sleep(0.5)
