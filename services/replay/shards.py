"""Replay shards drawn as one table (replay.shards = K > 1).

Each of K replay servers holds part of the run's items: every K-th expert episode (`build_server`) and
the streams of the actors `shard_of` sends to it. The learner's `ShardedReplayClient` draws a batch of B
as ONE prioritized table holding the union would:

- per-shard batch sizes n ~ Multinomial(B, M_s / M), M_s a shard's total mass (sum of priority^alpha,
  which it reports with every batch), M = sum M_s; within shard s its own sampler draws n_s items with
  P(i | s) = p_i / M_s. So a draw is item i with probability p_i / M, one table's P(i). (A shard stratifies
  its own draws, as one table stratifies the whole batch: the draws' marginal is exact, not their joint.)
- importance weights are that table's (`table.importance_weights`): N = sum N_s items, P(i) as above,
  P_min = min_s(smallest leaf) / M, beta annealed by the batches the learner has drawn.
- samples-per-insert holds for the run, not per shard: every request carries the run's samples (the
  learner's count plus the rest of this batch) and the other shards' inserts (`rate_limiter.RateLimiter.others`).

A batch's keys are global, the shard encoded in the key rather than kept in a map (no state that grows,
is lost with a restarted learner or is shared between threads): shard s's expert ids [0, E_s) become
[o_s, o_s + E_s), o_s = E_0 + ... + E_{s-1}, so the learner's `key < E` still tells expert items (E = sum E_s);
its agent id a becomes E + (a - E_s) K + s. With K = 1 the map is the identity.

A shard that does not answer in time is marked down (`sesa_replay_shard_up` 0) and the batch is drawn again
from the others, as one table of theirs; a thread asks a down shard for its stats every `probe_s` and takes
it back when it answers. Its actors hold what they sent meanwhile and resend it when it is back.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from common import metrics as M
from common.config import ReplayConfig
from common.wire import WireError
from services.replay.client import ReplayNotReady
from services.replay.table import anneal_beta, importance_weights

log = logging.getLogger("sesa.replay.shards")

SHARD_NUMBERS = ("mass", "items", "min_mass", "inserts")  # what a batch (and a stats answer) says of its shard


def shard_of(actor: str, shards: int) -> int:
    """The shard of an actor's stream: stable across processes and restarts (BLAKE2b; Python's hash() is
    salted per process). A hash balances many actors, not a few: actor-0..2 of 3 shards go to 0, 2, 2."""
    return int.from_bytes(hashlib.blake2b(actor.encode(), digest_size=8).digest(), "little") % shards


def mass_sizes(rng: np.random.Generator, batch: int, masses: np.ndarray) -> np.ndarray:
    """Per-shard batch sizes as one table draws them: Multinomial(batch, each shard's share of the mass)."""
    return rng.multinomial(batch, masses / masses.sum())


class KeySpace:
    """Global keys <-> (shard, the shard's own id); see the module docstring."""

    def __init__(self, expert_rows: list[int]):
        self.expert = np.asarray(expert_rows, np.int64)
        self.shards = len(expert_rows)
        self.offsets = np.concatenate([[0], np.cumsum(self.expert)[:-1]]).astype(np.int64)
        self.E = int(self.expert.sum())

    def encode(self, shard: int, ids: np.ndarray) -> np.ndarray:
        ids, e = np.asarray(ids, np.int64), self.expert[shard]
        return np.where(ids < e, self.offsets[shard] + ids, self.E + (ids - e) * self.shards + shard)

    def decode(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        keys = np.asarray(keys, np.int64)
        expert = keys < self.E
        agent = np.maximum(keys - self.E, 0)
        shard = np.where(expert, np.searchsorted(self.offsets, keys, side="right") - 1, agent % self.shards)
        shard = np.clip(shard, 0, self.shards - 1)
        return shard, np.where(expert, keys - self.offsets[shard], self.expert[shard] + agent // self.shards)


@dataclass
class ShardView:
    """What the sampler last heard from a shard."""
    expert_rows: int | None = None  # E_s, fixed for the run; None: never heard from
    mass: float = 0.0
    items: int = 0
    min_mass: float = 0.0
    inserts: int = 0
    up: bool = False


class ShardedReplayClient:
    """The replay client interface (`sample`, `update_priorities`, `stats`) over K shard clients
    (`ReplayClient` over Zenoh, `LocalReplayClient` in-process), drawn as one table. `sizes`: how a batch is
    split between the shards (tests pass a wrong one to see the checks fail)."""

    def __init__(self, clients: list, cfg: ReplayConfig, metrics: M.Metrics | None = None, seed: int = 0,
                 sizes=mass_sizes, probe_s: float = 1.0):
        self.clients, self.cfg, self.metrics, self.sizes = clients, cfg, metrics, sizes
        self.views = [ShardView() for _ in clients]
        self.keyspace: KeySpace | None = None
        self.rng = np.random.default_rng(seed + 11)
        self._lock = threading.Lock()  # the Prefetcher's threads sample at once
        self._pool = ThreadPoolExecutor(max_workers=4 * len(clients), thread_name_prefix="replay-shard")
        self._stop = threading.Event()
        self._prober = threading.Thread(target=self._probe, args=(probe_s,), name="replay-shard-probe", daemon=True)
        self._prober.start()

    # ---- shard state ---------------------------------------------------------------------
    def _heard(self, s: int, numbers: dict) -> None:
        """Take in a shard's numbers (a batch's or a stats answer) (caller holds the lock)."""
        v = self.views[s]
        for name in SHARD_NUMBERS:
            setattr(v, name, type(getattr(v, name))(numbers[name]))
        if "expert_rows" in numbers:
            v.expert_rows = int(numbers["expert_rows"])
        if not v.up:
            log.info("replay shard %d up: %d items", s, v.items)
        v.up = True
        self._gauge(s, 1)

    def _down(self, s: int, why: BaseException) -> None:
        with self._lock:
            if self.views[s].up:
                log.warning("replay shard %d down (%s): drawing from the others", s, why)
            self.views[s].up = False
        self._gauge(s, 0)

    def _gauge(self, s: int, up: int) -> None:
        if self.metrics is not None:
            self.metrics(M.REPLAY_SHARD_UP, shard=str(s)).set(up)

    def _ask_stats(self, shards: list[int]) -> None:
        """Each of `shards` asked for its numbers, at once; one that does not answer is down."""
        futures = {s: self._pool.submit(self.clients[s].stats) for s in shards}
        for s, f in futures.items():
            try:
                numbers = f.result()
            except (TimeoutError, WireError) as e:
                self._down(s, e)
                continue
            with self._lock:
                self._heard(s, numbers)

    def _probe(self, every_s: float) -> None:
        while not self._stop.wait(every_s):
            if down := [s for s, v in enumerate(self.views) if not v.up]:
                self._ask_stats(down)

    def _keys(self) -> KeySpace:
        """The global key space, once every shard has said how many expert rows it holds."""
        if self.keyspace is None:
            if unheard := [s for s, v in enumerate(self.views) if v.expert_rows is None]:
                self._ask_stats(unheard)
            if unheard := [s for s, v in enumerate(self.views) if v.expert_rows is None]:
                raise ReplayNotReady(f"replay shards {unheard} not heard from yet (their expert rows name the keys)")
            self.keyspace = KeySpace([v.expert_rows for v in self.views])
        return self.keyspace

    # ---- the client interface --------------------------------------------------------------
    def sample(self, batch_size: int, learner: str, drawn: int, others: int = 0) -> dict[str, np.ndarray]:
        """A batch of the union of the shards that are up, drawn as one table (`others` is for one server)."""
        keyspace = self._keys()
        while True:
            with self._lock:
                live = [s for s, v in enumerate(self.views) if v.up]
                if not live:
                    raise ReplayNotReady("no replay shard is up")
                masses = np.array([self.views[s].mass for s in live])
                # Every shard up is asked, for 0 items too: its answer carries its numbers for the next batch.
                sizes = self.sizes(self.rng, batch_size, masses) if masses.sum() > 0 else np.zeros(len(live), int)
                inserts = np.array([v.inserts for v in self.views])  # a down shard's rows still count
            futures = {s: self._pool.submit(self.clients[s].sample, int(n), learner, drawn + batch_size - int(n),
                                            int(inserts.sum() - inserts[s]))
                       for s, n in zip(live, sizes)}
            replies, failed, not_ready = {}, False, None
            for s, f in futures.items():
                try:
                    replies[s] = f.result()
                except ReplayNotReady as e:
                    not_ready = e
                except TimeoutError as e:
                    self._down(s, e)
                    failed = True
            with self._lock:
                for s, r in replies.items():
                    self._heard(s, r)
            if failed:  # drawn again from the shards that answered: one table of theirs
                continue
            if not_ready is not None:
                self._ask_stats(live)  # the other shards' inserts, which the rate limiters go by, afresh
                raise not_ready
            if sum(r["items"] for r in replies.values()) == 0:
                raise ReplayNotReady("the replay shards hold no items yet")
            if sizes.sum() == 0:  # drawn by numbers from before the first items: again, by their answers
                continue
            return self._merge(keyspace, replies, batch_size, drawn)

    def _merge(self, keyspace: KeySpace, replies: dict[int, dict], batch_size: int, drawn: int) -> dict:
        """One batch of the shards' parts, with one table's probabilities and importance weights."""
        total = sum(r["mass"] for r in replies.values())
        n_items = sum(r["items"] for r in replies.values())
        min_mass = min(r["min_mass"] for r in replies.values() if r["items"])
        parts = [(s, r) for s, r in sorted(replies.items()) if len(r["key"])]
        prob = np.concatenate([r["prob"] * (r["mass"] / total) for _, r in parts])  # p_i / M_s -> p_i / M
        out = {name: np.concatenate([r[name] for _, r in parts]) for name in parts[0][1] if name not in SHARD_NUMBERS}
        # beta after the batches the learner drew: a table's count of sample calls
        out.update(key=np.concatenate([keyspace.encode(s, r["key"]) for s, r in parts]), prob=prob,
                   weight=importance_weights(n_items, prob, min_mass / total,
                                             anneal_beta(self.cfg, drawn // batch_size)),
                   mass=total, items=n_items, min_mass=min_mass, inserts=sum(r["inserts"] for r in replies.values()))
        return out

    def update_priorities(self, keys: np.ndarray, priorities: np.ndarray) -> None:
        """Each key's priority to the shard that owns it (a down shard's are lost, as stale ones are)."""
        shard, ids = self._keys().decode(keys)
        priorities = np.asarray(priorities, np.float64)
        for s in np.unique(shard):
            mine = shard == s
            self.clients[s].update_priorities(ids[mine], priorities[mine])

    def stats(self) -> dict:
        """The union's numbers as the sampler last heard them; `expert_rows` is E, the global keys' expert region."""
        try:
            keyspace = self._keys()
        except ReplayNotReady as e:
            raise TimeoutError(str(e)) from None
        with self._lock:
            return {"expert_rows": keyspace.E, "shards_up": sum(v.up for v in self.views),
                    **{n: sum(getattr(v, n) for v in self.views) for n in ("mass", "items", "inserts")}}

    def close(self) -> None:
        self._stop.set()
        self._prober.join(timeout=5)
        self._pool.shutdown(wait=False, cancel_futures=True)
