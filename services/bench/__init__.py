"""Benchmarks and the fuzzer (`sesa bench ...`), above the run.

They may import the run (services/run/) and the services, since a bench measures them as a run
would compose them; nothing imports them but the CLI and the tests, so a service never depends on
how it is measured (tests/test_layering.py holds the tree to that).
  collect.py  `sesa bench collect`: rollout env steps/s with each depth source
  replay.py   `sesa bench replay`: the replay table in-process (against cpprb) and over Zenoh
  learner.py  `sesa bench learner`: updates/s per variant and precision, an update's time split
  depth.py    `sesa bench depth`: the depth server batched vs unbatched
  pipeline.py `sesa bench pipeline`: an actor's envs in groups (actor.depth_pipeline) vs the blocking loop
  scale.py    `sesa bench scale`: replay shards, depth servers and the router with stub actors and learner
  env.py      `sesa bench env`: the simulator's step, render and physics costs
  fuzz.py     hostile messages for every endpoint, and `sesa bench fuzz` (the fuzz test shares them)
  stall.py    `sesa bench stall`: messages lost when a receiver stalls, Zenoh's transport vs ours
  robot.py    `sesa bench robot`: the closed loop `sesa robot` + `sesa sim-robot` against `sesa eval`; latency
  chaos.py    `sesa bench chaos`: a run's services SIGKILLed at random, then what survived checked
  commits.py  `sesa bench commits`: one bench on another commit and on this tree, alternating
  children.py a bench's child processes, each logging to runs/bench-<bench>/<child>.log
"""

from __future__ import annotations

import json
from pathlib import Path

from common.durable import atomic_write_bytes


def write_result(result: dict, out: str | Path, command: str) -> None:
    """A bench's result as JSON at `out`, headed by the command that made it."""
    atomic_write_bytes(Path(out), (json.dumps({"command": command, **result}, indent=2) + "\n").encode())
