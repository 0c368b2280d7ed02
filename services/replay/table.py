"""The replay table: frame storage, expert region, prioritized sampling, priority updates.

Storage holds one array per field of the spec's row signature (`Spec.row_signature`): each
step's new depth frame once (uint16 millimetres, exactly as it came over the wire) with P_t,
action, reward and flags; the 4-frame states `s` and `s'` are assembled at
sample time by following per-row `prev` links, so frames are never stored 4 times and stacks
at episode starts are padded exactly as the env's frame stack pads them (first map repeated).

Rows live in one id space: ids [0, E) are the expert region (loaded once, never evicted);
agent rows get ids E, E+1, ... in arrival order and live in a FIFO ring of `capacity` slots.
A row id is also the item's key: a priority update for a key whose slot has since been
overwritten names an id older than the ring and is ignored (the generation check).
One sum/min tree has a leaf per slot (expert slots first), so a batch is one tree descent.

An item is a row with a successor in the same episode (the successor holds `s'`). Rows of
one (actor, env) stream are linked as they arrive, so streams may interleave freely.
When a row is evicted, items whose 4-frame history reached it are disabled.
"""

from __future__ import annotations

import math

import numpy as np

from common.config import ReplayConfig, SimConfig
from common.framestack import pad_history
from common.spec import STEP_FIRST, STEP_LAST, STEP_TYPE, Spec, episode_rows, make_rows, make_spec
from services.replay.sumtree import SumMinTree

LINK_ARRAYS = ("prev", "next", "priority")  # per slot beside the row fields, in a snapshot too
# The row fields of the spec's signature (their names do not depend on the config, only their
# shapes): what a format-2 snapshot holds. A table's own are `Table.row_fields`.
ROW_FIELDS = tuple(f.name for f in make_spec(SimConfig()).row_signature)
STATE_ARRAYS = ROW_FIELDS + LINK_ARRAYS
STATE_SCALARS = ("expert_filled", "agent_total", "sample_calls", "max_priority")


def used_slots(expert_rows: int, capacity: int, expert_filled: int, agent_total: int) -> dict[str, slice]:
    """The filled slots of each region, what a snapshot stores: expert [0, expert_filled) and the
    ring's first min(agent_total, capacity) slots (the ring fills from its start, then wraps)."""
    return {"expert": slice(0, expert_filled),
            "agent": slice(expert_rows, expert_rows + min(agent_total, capacity))}


_POW = np.frompyfunc(math.pow, 2, 1)


def power(x: np.ndarray, exponent: float) -> np.ndarray:
    """x ** exponent, float64, by the C library's pow: the same bits on every CPU. NumPy's own runs an
    AVX-512 kernel (SVML) where the CPU has one, whose last bit differs from elsewhere, so one seed would
    draw other batches on another machine (tests/integration/test_pinned_rows.py)."""
    return _POW(np.asarray(x, np.float64), float(exponent)).astype(np.float64)


def anneal_beta(cfg: ReplayConfig, sample_calls: int) -> float:
    """The importance-sampling exponent after `sample_calls` batches: beta_start to beta_end, linearly."""
    frac = min(1.0, sample_calls / cfg.beta_steps)
    return cfg.beta_start + frac * (cfg.beta_end - cfg.beta_start)


def importance_weights(n_items: int, prob: np.ndarray, pmin: float, beta: float) -> np.ndarray:
    """(N P(i))^-beta, normalised by the largest possible weight (N P_min)^-beta (Schaul et al.): the
    one formula of one table and of shards drawn as one (services/replay/shards.py)."""
    return (power(n_items * prob, -beta) / math.pow(n_items * pmin, -beta)).astype(np.float32)


class Table:
    def __init__(self, spec: Spec, cfg: ReplayConfig, expert_rows: int = 0):
        self.spec, self.cfg = spec, cfg
        self.E, self.C, self.K = expert_rows, cfg.capacity, spec.frame_stack
        n = self.E + self.C
        self.prev = np.full(n, -1, np.int64)
        self.next = np.full(n, -1, np.int64)
        # The same links as slots: sampling walks these, with no id -> slot arithmetic per level.
        self.prev_slot = np.full(n, -1, np.int64)
        self.next_slot = np.full(n, -1, np.int64)
        self.priority = np.zeros(n, np.float64)
        self.tree = SumMinTree(n)  # leaf = slot
        self.expert_filled = 0
        self.agent_total = 0          # agent rows ever inserted
        self.sample_calls = 0
        self.max_priority = 1.0
        self.streams: dict[tuple[str, int], int] = {}  # (actor, env) -> last row id
        self.counters = {"broken_links": 0, "stale_priority_updates": 0, "evicted_items": 0}
        self.row_fields = tuple(f.name for f in spec.row_signature)
        self.state_arrays = self.row_fields + LINK_ARRAYS
        for name, storage in make_rows(spec.row_signature, n).items():  # self.depth_mm, self.pos, ...
            if hasattr(self, name):  # last, so every name of the table's own is already taken
                raise ValueError(f"row field {name!r} clashes with a name of the replay table's own")
            setattr(self, name, storage)

    # ---- ids and slots -------------------------------------------------------------------
    @property
    def oldest_agent_id(self) -> int:
        return self.E + max(0, self.agent_total - self.C)

    def slot(self, ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(ids, np.int64)
        return np.where(ids < self.E, ids, self.E + (ids - self.E) % self.C)

    def live(self, ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(ids, np.int64)
        expert = (ids >= 0) & (ids < self.expert_filled)
        agent = (ids >= self.oldest_agent_id) & (ids < self.E + self.agent_total)
        return expert | agent

    @property
    def size(self) -> int:
        """Sampleable items (expert and agent)."""
        return self.tree.count

    def num_items(self, expert: bool) -> int:
        n_ex = self.tree.count_positive(0, self.expert_filled)
        return n_ex if expert else self.size - n_ex

    # ---- priorities ----------------------------------------------------------------------
    def _leaf(self, ids: np.ndarray, priority: np.ndarray) -> np.ndarray:
        if self.cfg.sampler != "prioritized":
            return np.ones(len(ids))  # uniform and mix draw uniformly within a region
        bonus = np.where(ids < self.E, self.cfg.expert_bonus, 0.0)
        return power(priority + self.cfg.priority_eps + bonus, self.cfg.alpha)

    def _set_items(self, ids: np.ndarray, priority: np.ndarray | None) -> None:
        """Enable items at `priority` (None: disable). Ids must be live."""
        ids = np.asarray(ids, np.int64)
        if ids.size == 0:
            return
        if priority is None:
            leaf = np.zeros(len(ids))
        else:
            priority = np.broadcast_to(np.asarray(priority, np.float64), ids.shape)
            self.priority[self.slot(ids)] = priority
            leaf = self._leaf(ids, priority)
        self.tree.set(self.slot(ids), leaf)

    def _history(self, ids: np.ndarray) -> list[np.ndarray]:
        """[h_0 = ids, h_1 = parents, ...] K deep; a missing parent repeats the row: the frame
        stack's padding (common/framestack.pad_history, the rule FrameStack keeps live)."""
        return pad_history(lambda h: self.prev[self.slot(h)], ids, self.K)

    def update_priorities(self, keys: np.ndarray, priorities: np.ndarray) -> int:
        """Set |TD| priorities; keys whose slot was overwritten (or is no item) are ignored. Returns applied."""
        keys = np.asarray(keys, np.int64)
        priorities = np.asarray(priorities, np.float64)
        if keys.shape != priorities.shape or not np.all(np.isfinite(priorities)) or np.any(priorities < 0):
            raise ValueError("priorities must be finite, >= 0 and one per key")
        ok = self.live(keys)
        ok[ok] &= self._is_item(keys[ok])
        self.counters["stale_priority_updates"] += int((~ok).sum())
        self._set_items(keys[ok], priorities[ok])
        if ok.any():
            self.max_priority = max(self.max_priority, float(priorities[ok].max()))
        return int(ok.sum())

    def _is_item(self, ids: np.ndarray) -> np.ndarray:
        return self.tree.get(self.slot(ids)) > 0

    # ---- inserting -----------------------------------------------------------------------
    def load_expert(self, episodes: list[dict]) -> int:
        """Episodes in the on-disk format (T+1 frames, T actions) -> the never-evicted region."""
        for ep in episodes:
            rows = episode_rows(self.spec.row_signature, ep)
            t = len(rows[STEP_TYPE]) - 1
            start = self.expert_filled
            if start + t + 1 > self.E:
                raise ValueError(f"expert region holds {self.E} rows; episodes need more")
            ids = np.arange(start, start + t + 1)
            self._write(ids, rows)
            self._link(ids[1:], ids[:-1])
            self.expert_filled += t + 1
            self._set_items(ids[:-1], self.max_priority)
        return self.expert_filled

    def _write(self, ids: np.ndarray, rows: dict) -> None:
        s = self.slot(ids)
        for name in self.row_fields:
            getattr(self, name)[s] = rows[name]
        for links in (self.prev, self.next, self.prev_slot, self.next_slot):
            links[s] = -1

    def _link(self, children: np.ndarray, parents: np.ndarray) -> None:
        cs, ps = self.slot(children), self.slot(parents)
        self.prev[cs], self.next[ps] = parents, children
        self.prev_slot[cs], self.next_slot[ps] = ps, cs

    def insert(self, stream: tuple[str, int], rows: dict) -> int:
        """Append one chunk of consecutive rows of one env (wire `transitions` layout)."""
        n = len(rows[STEP_TYPE])
        if n > self.C:
            raise ValueError(f"chunk of {n} rows exceeds the capacity of {self.C}")
        first_id = self.E + self.agent_total
        ids = np.arange(first_id, first_id + n)
        self._evict(max(0, self.agent_total + n - self.C) - max(0, self.agent_total - self.C))
        self._write(ids, rows)
        self.agent_total += n
        # Link each row to its predecessor in the stream; a FIRST row starts a new episode.
        prev = np.concatenate([[self.streams.get(stream, -1)], ids[:-1]])
        first = rows[STEP_TYPE] == STEP_FIRST
        prev[first] = -1
        gone = (prev >= 0) & ~self.live(prev)
        prev_last = np.zeros(n, bool)
        prev_last[prev >= 0] = self.step_type[self.slot(prev[prev >= 0])] == STEP_LAST
        broken = (~first & (prev < 0)) | gone | prev_last
        self.counters["broken_links"] += int(broken.sum())
        prev[broken] = -1
        linked = prev >= 0
        self._link(ids[linked], prev[linked])
        self.streams[stream] = int(ids[-1])
        # A linked predecessor now has its s'; it becomes an item if its history is all present.
        parents = prev[linked]
        hist_ok = np.ones(parents.shape, bool)
        for h in self._history(parents):
            hist_ok &= self.live(h)
        self._set_items(parents[hist_ok], self.max_priority)
        return n

    def _evict(self, count: int) -> None:
        """Before `count` oldest agent rows are overwritten: disable them and items stacked on them."""
        if count <= 0:
            return
        old = np.arange(self.oldest_agent_id, self.oldest_agent_id + count)
        hit = [old]
        for _ in range(self.K - 1):  # descendants whose 4-frame history includes an evicted row
            nxt = self.next[self.slot(hit[-1])]
            nxt = nxt[(nxt >= 0) & self.live(nxt)]
            hit.append(nxt)
        ids = np.unique(np.concatenate(hit))
        ids = ids[self._is_item(ids)]
        self.counters["evicted_items"] += len(ids)
        self._set_items(ids, None)

    # ---- sampling ------------------------------------------------------------------------
    @property
    def beta(self) -> float:
        return anneal_beta(self.cfg, self.sample_calls)

    def mass(self) -> dict:
        """What a shard reports for drawing as one table: total leaf mass, items, smallest positive leaf (0: none)."""
        n = self.size
        return {"mass": self.tree.total if n else 0.0, "items": n, "min_mass": self.tree.min_positive if n else 0.0}

    def _draw(self, rng: np.random.Generator, batch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(slots, ids, P(i), P_min) for the configured sampler."""
        tree, total = self.tree, self.tree.total
        if self.cfg.sampler == "mix":
            # Leaves are all 1 here, so the expert slots (first in the tree) hold mass n_ex.
            n_ex, n_ag = self.num_items(True), self.num_items(False)
            f = self.cfg.expert_fraction if n_ex and n_ag else float(n_ex > 0)
            b_ex = int(round(f * batch))
            slots = tree.find(np.concatenate([rng.uniform(0, n_ex, b_ex), rng.uniform(n_ex, total, batch - b_ex)]))
            p_ex, p_ag = f / max(1, n_ex), (1 - f) / max(1, n_ag)
            prob = np.concatenate([np.full(b_ex, p_ex), np.full(batch - b_ex, p_ag)])
            pmin = min(p for p, live in ((p_ex, n_ex and f), (p_ag, n_ag and 1 - f)) if live)
        else:
            # Stratified: one draw per equal slice of the mass, lower variance than i.i.d. draws.
            mass = (np.arange(batch) + rng.random(batch)) * (total / batch)
            slots = tree.find(np.minimum(mass, np.nextafter(total, 0)))
            prob, pmin = tree.get(slots) / total, tree.min_positive / total
        return slots, self._slot_to_id(slots), prob, pmin

    def _slot_to_id(self, slots: np.ndarray) -> np.ndarray:
        """Slot -> the live row id stored there (an agent slot holds the newest id mapping to it)."""
        ring = slots - self.E
        return np.where(ring < 0, slots, self.E + ring + self.C * ((self.agent_total - 1 - ring) // self.C))

    def sample(self, rng: np.random.Generator, batch: int) -> dict:
        """`batch` items (0: none, from any table: a shard asked only for its numbers)."""
        n_items = self.size
        if n_items == 0 and batch:
            raise ValueError("cannot sample: the table has no items")
        if batch == 0:
            si = ids = np.zeros(0, np.int64)
            prob, weight = np.zeros(0), np.zeros(0, np.float32)
        else:
            si, ids, prob, pmin = self._draw(rng, batch)
            weight = importance_weights(n_items, prob, pmin, self.beta)
            self.sample_calls += 1
        nxt = self.next_slot[si]
        hist = [si]  # slots of h_0, h_1, ...; a missing parent repeats the row (padding)
        for _ in range(self.K - 1):
            p = self.prev_slot[hist[-1]]
            hist.append(np.where(p >= 0, p, hist[-1]))
        # s and s' share K-1 frames: gather K+1 frames once; s = frames[:, :K], s' = frames[:, 1:].
        frames = np.take(self.depth_mm, np.stack(hist[::-1] + [nxt], axis=1).ravel(), axis=0)
        return {
            "key": ids, "prob": prob, "weight": weight,
            "frames": frames.reshape(len(ids), self.K + 1, *self.depth_mm.shape[1:]),
            "pos": self.pos[si], "action": self.action[si], "reward": self.reward[si],
            "done": self.terminated[si], "next_pos": self.pos[nxt],
        }

    # ---- snapshots -----------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed to continue exactly, over the used slots only (views, no copies).

        Per region (`expert_*`, `agent_*`): the row fields, the id links, the priorities and the
        tree leaves, in slot order (agent ring position 0 first; the id in each slot follows from
        `agent_total`, as in sampling). Unused slots hold their initial values and the tree's inner
        nodes are a function of its leaves, so neither is stored.
        """
        state = {}
        for region, s in used_slots(self.E, self.C, self.expert_filled, self.agent_total).items():
            for name in self.state_arrays:
                state[f"{region}_{name}"] = getattr(self, name)[s]
            state[f"{region}_leaf"] = self.tree.get(np.arange(s.start, s.stop))
        state["meta"] = {
            "E": self.E, "C": self.C, "K": self.K, "image_size": self.spec.image_size,
            **{k: getattr(self, k) for k in STATE_SCALARS},
            "counters": dict(self.counters),
            "streams": [[a, e, last] for (a, e), last in self.streams.items()],
        }
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore a state_dict(). Everything is checked before anything is written; then the
        whole table is reset to its initial values, the used slots filled and the tree rebuilt."""
        meta = state["meta"]
        mine = {"E": self.E, "C": self.C, "K": self.K, "image_size": self.spec.image_size}
        theirs = {k: meta[k] for k in mine}
        if mine != theirs:
            raise ValueError(f"snapshot layout {theirs} does not match this table {mine}")
        scalars = {k: type(getattr(self, k))(meta[k]) for k in STATE_SCALARS}
        if not 0 <= scalars["expert_filled"] <= self.E or scalars["agent_total"] < 0:
            raise ValueError(f"snapshot expert_filled={scalars['expert_filled']} / agent_total="
                             f"{scalars['agent_total']} out of range for {self.E} expert rows")
        used = used_slots(self.E, self.C, scalars["expert_filled"], scalars["agent_total"])
        arrays = self._checked_regions(state, used)
        self._reset()
        for (region, name), arr in arrays.items():
            if name != "leaf":
                getattr(self, name)[used[region]] = arr
        for region, s in used.items():
            self.tree.set(np.arange(s.start, s.stop), arrays[region, "leaf"])  # rebuilds the inner nodes
        for ids, slots in ((self.prev, self.prev_slot), (self.next, self.next_slot)):
            slots[...] = np.where(ids >= 0, self.slot(np.maximum(ids, 0)), -1)
        for k, v in scalars.items():
            setattr(self, k, v)
        self.counters = {k: int(v) for k, v in meta["counters"].items()}
        self.streams = {(str(a), int(e)): int(last) for a, e, last in meta["streams"]}

    def _checked_regions(self, state: dict, used: dict[str, slice]) -> dict[tuple[str, str], np.ndarray]:
        """{(region, name): array} from `state`, each of the shape its used slots need (else ValueError)."""
        out = {}
        for region, s in used.items():
            for name in self.state_arrays + ("leaf",):
                if f"{region}_{name}" not in state:
                    raise ValueError(f"snapshot has no {region}_{name}: written for another row signature")
                arr = np.asarray(state[f"{region}_{name}"])
                row = () if name == "leaf" else getattr(self, name).shape[1:]
                want = (s.stop - s.start, *row)
                if arr.shape != want:
                    raise ValueError(f"snapshot {region}_{name}: shape {arr.shape}, expected {want}")
                if name == "leaf" and not (np.all(np.isfinite(arr)) and np.all(arr >= 0)):
                    raise ValueError(f"snapshot {region}_leaf: tree leaves must be finite and >= 0")
                out[region, name] = arr
        return out

    def _reset(self) -> None:
        """Every array and the tree back to a new table's values (a restore may land on a used table)."""
        for name in self.row_fields + ("priority",):
            getattr(self, name)[...] = 0
        for links in (self.prev, self.next, self.prev_slot, self.next_slot):
            links[...] = -1
        self.tree._sum[...], self.tree._min[...], self.tree.count = 0.0, np.inf, 0
