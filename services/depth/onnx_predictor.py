"""A user's ONNX depth model, run by ONNX Runtime behind the same predictor interface.

The model contract is the TorchScript one (services/depth/model.py, docs/DEPTH.md): one input
(N, 3, H, W) float32 RGB in [0, 1], one output (N, 1, H, W) or (N, H, W) float32 metric depth.
The model runs at its own precision (no autocast); the batch dimension must be dynamic for the
batcher's batches (a fixed batch of 1 is refused at load with the shapes in the message).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.config import SimConfig
from common.spec import CAMERA_NEAR_M
from services.depth.errors import DepthModelError


class OnnxPredictor:
    """uint8 RGB frames (N, H, W, 3) -> float32 metric depth (N, H, W) through ONNX Runtime."""

    def __init__(self, path: str | Path, sim: SimConfig, cuda: bool = False, threads: int = 0):
        import onnxruntime as ort

        from common.export import onnx_session

        self.size, self.near, self.far = sim.image_size, CAMERA_NEAR_M, sim.depth_max_m
        try:
            self.session, cuda = onnx_session(path, threads, cuda)
        except ValueError as e:
            raise DepthModelError(f"{path}: not a loadable ONNX model ({e})") from None
        self.name = f"ONNX({path})"
        self.runs_on = f"ONNX Runtime {ort.__version__}, {'CUDA' if cuda else 'CPU'}, {threads or 'default'} threads"
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1 or len(outputs) != 1 or inputs[0].type != "tensor(float)":
            raise DepthModelError(f"{path}: inputs {[(i.name, i.type) for i in inputs]}, outputs "
                                  f"{[o.name for o in outputs]}; the contract is one float32 input and one output")
        self.input = inputs[0].name
        for n in (1, 3):  # one frame and a batch: the batcher sends both
            probe = np.zeros((n, self.size, self.size, 3), np.uint8)
            try:
                out = self.session.run(None, {self.input: self._input(probe)})[0]
            except Exception as e:
                raise DepthModelError(f"{path}: fails on input {self._input(probe).shape} float32 ({e}); the "
                                      f"contract is (N, 3, H, W) with a dynamic N") from None
            if out.shape not in ((n, 1, self.size, self.size), (n, self.size, self.size)):
                raise DepthModelError(f"{path}: output shape {out.shape} for input {self._input(probe).shape}; "
                                      f"the contract is (N, 1, H, W) or (N, H, W)")

    @staticmethod
    def _input(rgb: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(rgb.transpose(0, 3, 1, 2), np.float32) * np.float32(1.0 / 255.0)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """rgb (N, H, W, 3) uint8 -> depth (N, H, W) float32 metres in [near, far]."""
        out = self.session.run(None, {self.input: self._input(rgb)})[0]
        return np.clip(out.reshape(len(rgb), self.size, self.size), self.near, self.far).astype(np.float32)
