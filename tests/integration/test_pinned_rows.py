"""The same seed gives the same rows on the wire and the same sampled batches, pinned by digest.

A refactor of the data path (rollouts, chunking, wire schemas, frame stacks, replay storage,
sampling) must leave these bytes as they are: the rollout worker drives two envs with a scripted,
seeded policy (no network forward, so the bytes do not depend on a CPU's float kernels), its chunks go
through the real wire encoding into an in-process replay server, and prioritized batches are drawn
with a fixed generator. If a change is meant to alter what is stored, update the digests and say why.

The batches' digest changed once for that reason (2026-12-22): priorities and importance weights are
raised to their powers by the C library's pow (services/replay/table.power). NumPy's `**` ran an AVX-512
kernel where the CPU had one, and the digest made on such a machine was not an AVX2 machine's.
"""

import hashlib

import numpy as np

from common.config import load_config
from common.sim.wrappers import OracleDepth
from services.actor.worker import worker_from
from services.replay.client import LocalReplayClient, LocalTransitionWriter
from services.replay.server import build_server
from services.replay.shards import SHARD_NUMBERS

ROWS_SHA256 = "a7756af3ce48e5b9a3a97cd088982f2fc6d926855a8d513f1fc07bd9bb7a5940"
BATCHES_SHA256 = "4009272c81289c2397839876c613ec45ead17378e6e8409d000bb9bdc732ae39"


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


class ScriptedPolicy:
    """Seeded uniform actions in [-1, 1]^2 in place of the network's samples."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def __call__(self, stacks, pos, generator=None, deterministic=False, noise=None):
        import torch

        return torch.from_numpy(self.rng.uniform(-1, 1, (len(stacks), 2)).astype(np.float32))


def _fill_and_sample(tmp_path):
    cfg = load_config("tiny", ["sim.depth_source=oracle", "actor.envs_per_actor=2", "actor.chunk_rows=16",
                               "replay.expert_dir=", f"replay.snapshot_dir={tmp_path}", "replay.wal=false",
                               "replay.samples_per_insert=0", "replay.min_size=50", "run.seed=7"])
    server = build_server(cfg)
    writer, chunks = LocalTransitionWriter(server, "actor-0"), []
    send = writer.send
    writer.send = lambda env, rows: (chunks.append((env, rows)), send(env, rows))[1]  # what went on the wire
    worker = worker_from(cfg, "actor-0", 0, OracleDepth(), writer)
    worker.policy.act = ScriptedPolicy(11)
    for _ in range(400):
        worker.step()
    worker.close()
    rows = {f"{i}/{env}/{k}": v for i, (env, r) in enumerate(chunks) for k, v in r.items()}
    client, rng_batches = LocalReplayClient(server), []
    server.rng = np.random.default_rng(3)
    for i in range(5):
        batch = client.sample(32, "test", 0)
        rng_batches.append(batch)
        client.update_priorities(batch["key"], np.linspace(0.1, 2.0, len(batch["key"])) * (i + 1))
    # the sampled items (a batch's numbers of its table, for drawing shards as one, are not what is pinned)
    batches = {f"{i}/{k}": v for i, b in enumerate(rng_batches) for k, v in b.items() if k not in SHARD_NUMBERS}
    return server.table.agent_total, rows, batches


def test_the_same_seed_stores_the_same_rows_and_samples_the_same_batches(tmp_path):
    stored, rows, batches = _fill_and_sample(tmp_path)
    assert stored > 400 and len(batches) == 5 * 9
    assert (_digest(rows), _digest(batches)) == (ROWS_SHA256, BATCHES_SHA256)
