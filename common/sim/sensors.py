"""The robot's sensors: the forward RGB(-D) camera and the cheap 2D LiDAR.

Camera: a pinhole at the front of the robot (common.sim.robot.CAMERA_X_M) at
sim.camera_height_m, looking along the heading; square sim.image_size, vertical field of
view sim.fov_deg, clip planes spec.CAMERA_NEAR_M .. sim.depth_max_m. PyBullet's
TinyRenderer (CPU, deterministic) draws it; its z-buffer becomes metric depth along the
optical axis (what a depth camera reports), float32 metres, background = depth_max_m.

LiDAR: sim.lidar_beams beams over 360 degrees in the horizontal plane of the LiDAR mount
(beam 0 straight ahead, counter-clockwise), range sim.lidar_range_m. The first surface a
beam meets decides: a matte surface returns its true distance, a black or mirror-like one
returns no echo, reported as the max range - the failure of cheap LiDARs that motivates a
camera (the camera sees those surfaces like any other).
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from common.config import SimConfig
from common.sim.robot import CAMERA_X_M, LIDAR_XYZ_M
from common.sim.scene import SCENE_GROUP
from common.spec import CAMERA_NEAR_M


class Camera:
    def __init__(self, client: int, sim: SimConfig):
        self.client = client
        self.size = sim.image_size
        self.height = sim.camera_height_m
        self.near, self.far = CAMERA_NEAR_M, sim.depth_max_m
        self.proj = p.computeProjectionMatrixFOV(sim.fov_deg, 1.0, self.near, self.far, physicsClientId=client)
        # depth = near * far / (far - (far - near) * z) for z-buffer values z in [0, 1]
        self._nf = np.float32(self.near * self.far)
        self._f = np.float32(self.far)
        self._fn = np.float32(self.far - self.near)

    def capture(self, x: float, y: float, yaw: float, segmentation: bool = False) -> tuple:
        """The raw render: RGBA (H, W, 4) uint8, the z-buffer (H, W) float32, and PyBullet's
        per-link segmentation mask when `segmentation` (else None)."""
        c, s = math.cos(yaw), math.sin(yaw)
        eye = [x + CAMERA_X_M * c, y + CAMERA_X_M * s, self.height]
        view = p.computeViewMatrix(eye, [eye[0] + c, eye[1] + s, self.height], [0, 0, 1],
                                   physicsClientId=self.client)
        flags = p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if segmentation else p.ER_NO_SEGMENTATION_MASK
        _, _, rgba, zbuf, seg = p.getCameraImage(self.size, self.size, view, self.proj,
                                                 renderer=p.ER_TINY_RENDERER, flags=flags,
                                                 physicsClientId=self.client)
        return rgba, zbuf, (seg if segmentation else None)

    def to_arrays(self, rgba, zbuf) -> tuple[np.ndarray, np.ndarray]:
        """A raw render -> RGB (H, W, 3) uint8 and metric depth (H, W) float32 in [near, far]."""
        rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(self.size, self.size, 4)[..., :3])
        z = np.asarray(zbuf, dtype=np.float32).reshape(self.size, self.size)
        depth = self._nf / (self._f - self._fn * z)
        np.clip(depth, self.near, self.far, out=depth)
        return rgb, depth

    def observe(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8 and metric depth (H, W) float32 in [near, far]."""
        rgba, zbuf, _ = self.capture(x, y, yaw)
        return self.to_arrays(rgba, zbuf)


class Lidar:
    """Rays cast in the world frame from the LiDAR centre; only the scene body is tested.

    The robot sits in its own collision group that the rays' mask excludes, so a beam never
    sees the robot and Bullet never runs a narrow-phase test against it (that halves the cost).
    """

    def __init__(self, client: int, sim: SimConfig):
        self.client = client
        self.range = sim.lidar_range_m
        angles = 2.0 * np.pi * np.arange(sim.lidar_beams) / sim.lidar_beams
        self._angles = angles
        self._mount = np.array(LIDAR_XYZ_M[:2])
        self._from = np.empty((sim.lidar_beams, 3))
        self._from[:, 2] = LIDAR_XYZ_M[2]
        self._to = self._from.copy()

    def scan(self, x: float, y: float, yaw: float, scene: int, no_echo: np.ndarray) -> np.ndarray:
        """(beams,) float32 metres; max range where there is no echo."""
        c, s = math.cos(yaw), math.sin(yaw)
        mx, my = self._mount
        self._from[:, 0] = x + c * mx - s * my
        self._from[:, 1] = y + s * mx + c * my
        a = self._angles + yaw
        self._to[:, 0] = self._from[:, 0] + self.range * np.cos(a)
        self._to[:, 1] = self._from[:, 1] + self.range * np.sin(a)
        hits = p.rayTestBatch(self._from, self._to, collisionFilterMask=SCENE_GROUP,
                              physicsClientId=self.client)
        body = np.fromiter((h[0] for h in hits), dtype=np.int64, count=len(hits))
        link = np.fromiter((h[1] for h in hits), dtype=np.int64, count=len(hits))
        dist = np.fromiter((h[2] for h in hits), dtype=np.float32, count=len(hits)) * np.float32(self.range)
        blind = (body != scene) | no_echo[np.clip(link, 0, len(no_echo) - 1)]
        dist[blind] = self.range
        return dist
