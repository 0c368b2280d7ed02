"""Wire batches onto the learner's device without stalling the update (docs/LEARNER.md, "On a GPU").

`Feeder.stage` runs in the replay client's prefetch thread (services/replay/client.Prefetcher's
`prepare`): it copies the decoded fields into host tensors and, on CUDA, into pinned memory whose copy to
the device it starts on a side stream, recording an event. `Feeder.take` runs on the learner's thread:
the update's stream waits on that event (no host sync), then the batch is assembled on the device. So
the copy of batch k+1 overlaps update k. On CPU both are plain copies: the tensors, and the numbers
the update computes from them, are those `batch_from_wire` always gave.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from common import spec as S

Batch = dict[str, torch.Tensor]
BATCH_FLOAT_FIELDS = ("pos", "action", "reward", "next_pos", "weight")
_COPIED = (*BATCH_FLOAT_FIELDS, "frames", "done", "key")  # the wire fields an update reads


@dataclass
class Staged:
    """One batch on its way: its tensors (on the device once `event` has fired) and its keys on the host,
    which go back out with the priorities."""
    tensors: dict[str, torch.Tensor]
    key: np.ndarray
    event: "torch.cuda.Event | None" = None


def host_tensor(array, pin: bool) -> torch.Tensor:
    """A writable host copy of a wire array (wire views are read-only); in pinned memory with `pin`, so the
    copy to the device can run asynchronously (pageable memory makes it synchronous)."""
    array = np.asarray(array)
    if not pin:
        return torch.from_numpy(np.array(array))
    out = torch.empty(array.shape, dtype=torch.from_numpy(array[:0]).dtype, pin_memory=True)
    out.numpy()[...] = array
    return out


class Feeder:
    """Stages wire batches for `device` (see the module doc); one per learner."""

    def __init__(self, device: torch.device | str):
        self.device = torch.device(device)
        self.cuda = self.device.type == "cuda"
        self.stream = torch.cuda.Stream(self.device) if self.cuda else None  # the copies' own stream

    def stage(self, fields: dict) -> Staged:
        """In the prefetch thread: host copies (pinned on CUDA) and, on CUDA, their copy started."""
        host = {name: host_tensor(fields[name], pin=self.cuda) for name in _COPIED}
        key = host["key"].numpy().copy() if self.cuda else host["key"].numpy()
        if not self.cuda:
            return Staged(host, key)
        with torch.cuda.stream(self.stream):
            dev = {name: t.to(self.device, non_blocking=True) for name, t in host.items()}
            event = self.stream.record_event()
        return Staged(dev, key, event)

    def take(self, staged: Staged, expert_rows: int | None = None) -> Batch:
        """On the learner's thread: the batch of `staged`, the current stream ordered after its copy."""
        t = staged.tensors
        if staged.event is not None:
            stream = torch.cuda.current_stream(self.device)
            stream.wait_event(staged.event)
            for v in t.values():  # allocated on the side stream, used on this one: freed only after it
                v.record_stream(stream)
        return assemble(t, staged.key, expert_rows)


def assemble(t: dict[str, torch.Tensor], key: np.ndarray, expert_rows: int | None) -> Batch:
    """The update's batch from the copied wire fields (see sac.batch_from_wire); device-side ops only."""
    out = {name: t[name] for name in BATCH_FLOAT_FIELDS}
    # depth as uint16 mm over PCIe (half the bytes), metres on the device: spec.dequantize_depth's scale
    frames = t["frames"].to(torch.float32).mul_(np.float32(1e-3))
    out[S.STACK], out["next_stack"] = frames[:, :-1], frames[:, 1:]
    out["done"] = t["done"].to(torch.float32)
    out["key"] = torch.from_numpy(key)  # stays on the host: it only goes back out with the priorities
    if expert_rows is not None:
        out["expert"] = (t["key"] < expert_rows).to(torch.float32)
    return out
