"""Adders: how an actor's env steps become seq-numbered `transitions` chunks (Acme's adders).

An `Adder` per env turns its episodes into rows of the spec's row signature and the rows into
chunks: `add_first(observation)` opens an episode, `add(step, observation)` records the step
taken from the open row and the observation it led to, `add_last(step, observation)` ends the
episode with its LAST row (the final observation, a zero step) and sends what is open. A chunk
goes out whenever `actor.chunk_rows` rows are complete and at the end of every episode (so the
last chunk of an episode may hold chunk_rows + 1 rows). The open chunk of an unfinished episode
stays unsent when the actor stops; a restarted actor starts a new episode.

The adders of one actor share its writer (one sequence per actor) through an `AckWindow`: at
most `actor.ack_window` chunks are ever unacknowledged (backpressure), and every
`actor.ack_timeout_s` without the ack it waits for it asks the replay server where the
sequence stands (`writer.recover`), so a restarted or briefly unreachable server gets what it
lacks again. The writer (services/replay/client.py) is the wire protocol: it holds the outbox,
hears the acks and resends from the outbox when an ack or `recover` asks.

The adder lives with the actor, not with the replay client: what it decides (rows, chunk
boundaries, the window, when to recover) is the actor's policy, configured by `actor.*` and
counted in the actor's metrics, while the writer serves any sender (the replay bench has none).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from common import metrics as M
from common.config import ActorConfig
from common.spec import OBSERVATION, PLACE, STEP, STEP_FIRST, STEP_LAST, STEP_MID, STEP_TYPE, RowField, make_rows

if TYPE_CHECKING:
    from services.replay.client import ChunkWriter

log = logging.getLogger("sesa.actor")


class AckWindow:
    """One actor's chunks in flight through its writer: at most `ack_window` unacknowledged,
    recovery after each `ack_timeout_s` without an ack. Shared by the actor's adders."""

    def __init__(self, writer: ChunkWriter, cfg: ActorConfig, actor_id: str, metrics: M.Metrics):
        self.writer, self.cfg, self.actor_id, self.metrics = writer, cfg, actor_id, metrics
        self.rows_sent = 0

    def send(self, env: int, rows: dict[str, np.ndarray]) -> int:
        """Wait for room in the window, then send one chunk; returns its sequence number."""
        t0 = time.perf_counter()
        self.wait_stored(self.writer.next_seq - self.cfg.ack_window, float("inf"))
        self.metrics(M.ACTOR_ACK_WAIT).observe(time.perf_counter() - t0)
        seq = self.writer.send(env, rows)
        self.rows_sent += len(rows[STEP_TYPE])
        return seq

    def wait_stored(self, seq: int, timeout_s: float) -> bool:
        """Until chunk `seq` is stored; every `ack_timeout_s` without it, ask the server where the
        sequence stands and resend what it lacks (a restarted or briefly unreachable server)."""
        deadline = time.monotonic() + timeout_s
        while True:
            resent = self.writer.resent
            ok = self.writer.wait_acked(seq, min(self.cfg.ack_timeout_s, max(0.0, deadline - time.monotonic())))
            if not ok and time.monotonic() < deadline:
                state = self.writer.recover(self.cfg.ack_timeout_s)
                log.warning("%s: chunk %d not acknowledged after %.0fs; replay server %s, %d chunks resent",
                            self.actor_id, seq, self.cfg.ack_timeout_s, state, self.writer.resent - resent)
            self.metrics(M.ACTOR_RESENT).inc(self.writer.resent - resent)
            if ok or time.monotonic() >= deadline:
                return ok


class Adder:
    """One env's episodes -> rows of `signature` -> chunks sent through `window` (module docstring).

    `observation` holds the signature's OBSERVATION fields, `step` its STEP fields (each by name,
    each value of the field's per-row shape); the PLACE field (`step_type`) follows from the calls.
    """

    def __init__(self, window: AckWindow, env: int, signature: tuple[RowField, ...], chunk_rows: int):
        if chunk_rows < 1:
            raise ValueError(f"actor.chunk_rows={chunk_rows} must be >= 1")
        self.window, self.env, self.signature, self.chunk_rows = window, env, signature, chunk_rows
        self._names = {kind: {f.name for f in signature if f.kind == kind} for kind in (OBSERVATION, STEP)}
        self._shapes = {f.name: f.shape for f in signature}
        self._place = next(f.name for f in signature if f.kind == PLACE)
        self._rows = self._new_chunk()
        self._n = 0          # complete rows in the open chunk; row _n is the open row (its step to come)
        self._open = False   # an episode is open: its newest observation waits for its step
        self.last_seq = -1   # the newest chunk this adder sent

    def _new_chunk(self) -> dict[str, np.ndarray]:
        return make_rows(self.signature, self.chunk_rows + 1)  # + 1: an episode's LAST row

    # ---- the episode -------------------------------------------------------------------
    def add_first(self, observation: Mapping[str, np.ndarray]) -> None:
        """An episode starts at `observation`."""
        if self._open:
            raise ValueError(f"env {self.env}: add_first while an episode is open (end it with add_last)")
        self._observe(observation, STEP_FIRST)
        self._open = True

    def add(self, step: Mapping, observation: Mapping[str, np.ndarray]) -> None:
        """The step taken from the open row, and the observation it led to (the episode goes on)."""
        self._complete(step)
        if self._n >= self.chunk_rows:
            self._send()
        self._observe(observation, STEP_MID)

    def add_last(self, step: Mapping, observation: Mapping[str, np.ndarray]) -> None:
        """The episode's final step and observation: its LAST row, and the open chunk goes out."""
        self._complete(step)
        self._observe(observation, STEP_LAST)
        for name in self._names[STEP]:
            self._rows[name][self._n] = 0  # a LAST row takes no step
        self._n += 1
        self._open = False
        self._send()

    def flush(self, timeout_s: float) -> bool:
        """Until every chunk this adder sent is stored, at most `timeout_s`; whether they all were.
        Rows of an open episode are not sent (module docstring)."""
        return self.window.wait_stored(self.last_seq, timeout_s)

    # ---- rows and chunks ---------------------------------------------------------------
    def _observe(self, observation: Mapping, place: int) -> None:
        self._fill(observation, OBSERVATION)
        self._rows[self._place][self._n] = place

    def _complete(self, step: Mapping) -> None:
        if not self._open:
            raise ValueError(f"env {self.env}: a step before add_first (no episode is open)")
        self._fill(step, STEP)
        self._n += 1

    def _fill(self, values: Mapping, kind: str) -> None:
        if values.keys() != self._names[kind]:
            missing, extra = self._names[kind] - values.keys(), values.keys() - self._names[kind]
            raise ValueError(f"env {self.env}: {kind} fields {sorted(values)}: missing {sorted(missing)}, "
                             f"not in the row signature {sorted(extra)}")
        for name, value in values.items():
            if np.shape(value) != self._shapes[name]:  # numpy would broadcast a scalar into a vector field
                raise ValueError(f"env {self.env}: {name} of shape {np.shape(value)}, the row signature "
                                 f"says {self._shapes[name]}")
            self._rows[name][self._n] = value

    def _send(self) -> None:
        rows, n = self._rows, self._n
        self._rows, self._n = self._new_chunk(), 0  # the writer may keep what it was given
        self.last_seq = self.window.send(self.env, {name: a[:n] for name, a in rows.items()})
