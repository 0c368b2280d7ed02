"""The observation/action spec: the one source of shapes, dtypes and key names.

The simulator's spaces, the frame stack, the wire schema, the replay storage and the networks
are all built from `make_spec(sim_config)`; nothing else hard-codes a shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.config import SimConfig

# TurtleBot3 Burger (ROBOTIS e-manual): the limits the action is scaled to.
MAX_LINEAR_MPS = 0.22
MAX_ANGULAR_RPS = 2.84
WHEEL_SEPARATION_M = 0.160
WHEEL_RADIUS_M = 0.033
ROBOT_RADIUS_M = 0.105  # footprint 138 x 178 mm -> circumscribed radius ~0.105 m

CAMERA_NEAR_M = 0.05

# Observation keys (the env's dict observation and the wire/replay field names).
RGB = "rgb"          # (H, W, 3) uint8, the camera image the depth model reads
DEPTH = "depth"      # (H, W) float32 metres; ground truth from the renderer
POS = "pos"          # (4,) float32: P_t = (d_t, theta_t, v_{t-1}, w_{t-1})
LIDAR = "lidar"      # (beams,) float32 metres; max range where there is no echo
STACK = "stack"      # (K, H, W) float32 metres: S_t, the K most recent depth maps, oldest first
ACTION = "action"    # (2,) float32 in [-1, 1]: scaled to (v, w)

EXPORT_FORMATS = ("onnx", "torchscript")  # files a trained network is exported to: the depth model, the policy

POS_FIELDS = ("d_t", "theta_t", "v_prev", "w_prev")


@dataclass(frozen=True)
class Field:
    shape: tuple[int, ...]
    dtype: np.dtype
    low: float
    high: float

    def zeros(self) -> np.ndarray:
        return np.zeros(self.shape, self.dtype)


@dataclass(frozen=True)
class Spec:
    image_size: int
    frame_stack: int
    depth_max_m: float
    fields: dict[str, Field]

    def __getitem__(self, key: str) -> Field:
        return self.fields[key]

    @property
    def policy_obs(self) -> tuple[str, str]:
        """What the policy reads: the depth stack and P_t (never RGB or ground truth directly)."""
        return (STACK, POS)


def make_spec(sim: SimConfig) -> Spec:
    h = w = sim.image_size
    pos_high = np.float32(max(sim.arena_size_m * np.sqrt(2.0), np.pi, MAX_ANGULAR_RPS))
    fields = {
        RGB: Field((h, w, 3), np.dtype(np.uint8), 0, 255),
        DEPTH: Field((h, w), np.dtype(np.float32), 0.0, sim.depth_max_m),
        POS: Field((4,), np.dtype(np.float32), -float(pos_high), float(pos_high)),
        LIDAR: Field((sim.lidar_beams,), np.dtype(np.float32), 0.0, sim.lidar_range_m),
        STACK: Field((sim.frame_stack, h, w), np.dtype(np.float32), 0.0, sim.depth_max_m),
        ACTION: Field((2,), np.dtype(np.float32), -1.0, 1.0),
    }
    return Spec(image_size=sim.image_size, frame_stack=sim.frame_stack,
                depth_max_m=sim.depth_max_m, fields=fields)


def scale_action(action: np.ndarray) -> tuple[float, float]:
    """[-1, 1]^2 -> (v m/s, w rad/s). v is forward-only because the only camera faces forward."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return float((a[0] + 1.0) * 0.5 * MAX_LINEAR_MPS), float(a[1] * MAX_ANGULAR_RPS)


def unscale_action(v: float, w: float) -> np.ndarray:
    """(v, w) -> the [-1, 1]^2 action that produces it (for the expert, which plans in m/s)."""
    return np.array([np.clip(2.0 * v / MAX_LINEAR_MPS - 1.0, -1, 1),
                     np.clip(w / MAX_ANGULAR_RPS, -1, 1)], dtype=np.float32)


def quantize_depth(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres (1 mm steps up to 65.5 m): how depth is stored and sent."""
    return np.clip(np.rint(np.asarray(depth_m) * 1000.0), 0, 65535).astype(np.uint16)


def dequantize_depth(depth_mm: np.ndarray) -> np.ndarray:
    return np.asarray(depth_mm, dtype=np.float32) * np.float32(1e-3)
