"""The monocular depth network and the predictor the server runs.

`DepthNet` is a small U-Net: a stride-2 encoder to 1/32 resolution, a decoder that adds
1x1-projected skips (cheaper than concatenating them; the 32x32 level dominates the cost),
and a sub-pixel (PixelShuffle) head that predicts the 64x64 map from 32x32 features. Two
constant coordinate channels join the RGB input: the camera is level at a fixed height, so
the image row alone says a lot about the floor's depth, and a plain CNN can only learn
position indirectly from padding.

Output: log-depth squashed into [log near, log far] by a sigmoid, so every prediction is a
valid metric depth and the network works in the space the loss and the metrics live in
(relative error).

The contract every model the server loads must meet (the shipped one and a user's
TorchScript or ONNX file alike; `sesa depth export` writes the shipped one in both formats):

    input   (N, 3, H, W) float32, RGB in [0, 1], channels first (memory layout may be channels_last)
    output  (N, 1, H, W) or (N, H, W) float32, metric depth in metres along the optical axis

The server clamps the output to [CAMERA_NEAR_M, sim.depth_max_m] and sends uint16 mm.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from common.config import DepthConfig, SimConfig
from common.runtime import Runtime
from common.spec import CAMERA_NEAR_M
from services.depth.errors import DepthModelError

if TYPE_CHECKING:
    from services.depth.onnx_predictor import OnnxPredictor

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SHIPPED_WEIGHTS = WEIGHTS_DIR / "depth_64.pt"   # trained on 64x64 frames; other sizes are resized to it
WEIGHTS_FORMAT, WEIGHTS_VERSION = "sesa-depth-weights", 1
ENC_WIDTHS = (8, 16, 32, 64, 128)     # 32, 16, 8, 4, 2 px at 64x64 input
DEC_WIDTHS = (8, 16, 32, 64)          # decoder at 32, 16, 8, 4 px


def _cbr(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class DepthNet(nn.Module):
    def __init__(self, near_m: float = CAMERA_NEAR_M, far_m: float = 5.0,
                 enc: tuple[int, ...] = ENC_WIDTHS, dec: tuple[int, ...] = DEC_WIDTHS):
        super().__init__()
        if len(enc) != len(dec) + 1:
            raise ValueError(f"encoder widths {enc} need exactly one more level than decoder widths {dec}")
        self.log_near, self.log_range = math.log(near_m), math.log(far_m) - math.log(near_m)
        self.enc = nn.ModuleList()
        cin = 5  # RGB + row and column coordinates
        for i, c in enumerate(enc):
            self.enc.append(nn.Sequential(_cbr(cin, c, 2), _cbr(c, c)) if i else _cbr(cin, c, 2))
            cin = c
        self.lateral = nn.ModuleList(nn.Conv2d(e, d, 1) for e, d in zip(enc[:-1], dec))
        self.dec = nn.ModuleList(_cbr(d, d) for d in dec)
        self.up = nn.ModuleList(nn.Conv2d(dec[i + 1] if i + 1 < len(dec) else enc[-1], dec[i], 1)
                                for i in range(len(dec)))
        self.head = nn.Conv2d(dec[0], 4, 3, 1, 1)  # 4 = 2x2 sub-pixels of the full-resolution map

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) RGB in [0, 1] -> (N, 1, H, W) depth in metres."""
        return torch.exp(self.log_depth(rgb))

    def log_depth(self, rgb: torch.Tensor) -> torch.Tensor:
        n, _, h, w = rgb.shape
        rows = torch.linspace(-1.0, 1.0, h, device=rgb.device, dtype=rgb.dtype).view(1, 1, h, 1).expand(n, 1, h, w)
        cols = torch.linspace(-1.0, 1.0, w, device=rgb.device, dtype=rgb.dtype).view(1, 1, 1, w).expand(n, 1, h, w)
        x = torch.cat([rgb - 0.5, rows, cols], 1)
        skips = []
        for stage in self.enc:
            x = stage(x)
            skips.append(x)
        x = skips.pop()
        for i in reversed(range(len(self.dec))):
            x = F.interpolate(self.up[i](x), scale_factor=2.0, mode="nearest")
            x = self.dec[i](x + self.lateral[i](skips[i]))
        x = F.pixel_shuffle(self.head(x), 2)
        return self.log_near + self.log_range * torch.sigmoid(x)


# ---- weights on disk ------------------------------------------------------------------------

def save_weights(path: str | Path, net: DepthNet, sim: SimConfig, facts: dict) -> None:
    """A plain dict of tensors and JSON-able facts, loadable with torch.load(weights_only=True)."""
    from common.durable import atomic_open

    state = {k: v.detach().cpu().contiguous().clone() for k, v in net.state_dict().items()}
    blob = {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "camera": _camera(sim),
            "image_size": sim.image_size, "state_dict": state, "facts": facts}
    with atomic_open(path) as f:
        torch.save(blob, f)


def _camera(sim: SimConfig) -> dict:
    """What the weights are only valid for: the camera's optics and pose and its depth range."""
    return {"fov_deg": sim.fov_deg, "camera_height_m": sim.camera_height_m, "depth_max_m": sim.depth_max_m}


def shipped_weights(sim: SimConfig) -> Path:
    """The shipped weights for this image size if there are some, else the 64x64 ones."""
    exact = WEIGHTS_DIR / f"depth_{sim.image_size}.pt"
    return exact if exact.exists() else SHIPPED_WEIGHTS


def load_net(path: str | Path, sim: SimConfig) -> tuple[nn.Module, dict]:
    """The net the weights describe, wrapped to resize when trained at another image size."""
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise DepthModelError(f"{path}: no such weights file") from None
    except Exception as e:  # a truncated or foreign file
        raise DepthModelError(f"{path}: not a weights file ({type(e).__name__}: {e})") from None
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT or blob.get("version") != WEIGHTS_VERSION:
        raise DepthModelError(f"{path}: not {WEIGHTS_FORMAT} v{WEIGHTS_VERSION}")
    if blob["camera"] != _camera(sim):
        raise DepthModelError(f"{path}: trained for camera {blob['camera']}, configured {_camera(sim)}")
    net = DepthNet(far_m=sim.depth_max_m)
    try:
        net.load_state_dict(blob["state_dict"])
    except RuntimeError as e:
        raise DepthModelError(f"{path}: weights do not fit DepthNet ({e})") from None
    facts = {**blob["facts"], "image_size": blob["image_size"]}
    if blob["image_size"] != sim.image_size:
        return Resized(net, blob["image_size"], sim.image_size).eval(), facts
    return net.eval(), facts


class Resized(nn.Module):
    """A net trained at `trained` px run on `size` px frames: the same camera, another pixel count.

    The frame is resampled to the training size (bilinear; antialiased when shrinking) and the
    depth map back (area average when shrinking). Accuracy is the trained size's at best; ship
    weights trained at the size you run (`sesa depth train sim.image_size=...`) to do better.
    """

    def __init__(self, net: nn.Module, trained: int, size: int):
        super().__init__()
        self.net, self.trained, self.size = net, trained, size

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(rgb, size=(self.trained, self.trained), mode="bilinear", align_corners=False,
                          antialias=self.trained < self.size)
        d = self.net(x)
        if self.size < self.trained:
            return F.adaptive_avg_pool2d(d, (self.size, self.size))
        return F.interpolate(d, size=(self.size, self.size), mode="bilinear", align_corners=False)


# ---- the predictor --------------------------------------------------------------------------

class Predictor:
    """uint8 RGB frames -> float32 metric depth, on one `Runtime`, for a model meeting the contract.

    The model is traced and frozen for inference (BatchNorm folded into the convs, oneDNN
    weights prepacked): measured ~1.5x faster than eager at batch 1 on this CPU.
    """

    def __init__(self, module: torch.nn.Module | torch.jit.ScriptModule, runtime: Runtime, sim: SimConfig,
                 name: str, freeze: bool = True):
        self.runtime, self.name, self.runs_on = runtime, name, runtime.describe()
        self.size, self.near, self.far = sim.image_size, CAMERA_NEAR_M, sim.depth_max_m
        module = module.to(runtime.device).eval()
        if runtime.memory_format == torch.channels_last:
            module = module.to(memory_format=torch.channels_last)
        example = self._input(np.zeros((1, self.size, self.size, 3), np.uint8))
        with torch.inference_mode(), runtime.autocast(), warnings.catch_warnings():
            # TorchScript is deprecated in favour of torch.export/compile, but it is the user-model
            # contract here and trace+freeze is what makes batch-1 inference fast on this CPU
            warnings.simplefilter("ignore", DeprecationWarning)
            if freeze:
                # the trace's self-check compares two runs at 1e-5: in bf16 they differ by ~1e-3, and it warns
                scripted = module if isinstance(module, torch.jit.ScriptModule) else torch.jit.trace(
                    module, example, check_trace=runtime.amp_dtype is None)
                module = torch.jit.freeze(scripted.eval())
            out = module(example)
        if tuple(out.shape) not in ((1, 1, self.size, self.size), (1, self.size, self.size)):
            raise DepthModelError(f"{name}: output shape {tuple(out.shape)} for input {tuple(example.shape)}; "
                                  f"the contract is (N, 1, H, W) or (N, H, W)")
        self.module = module

    def _input(self, rgb: np.ndarray) -> torch.Tensor:
        x = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.runtime.device)
        x = x.permute(0, 3, 1, 2).float().mul_(1.0 / 255.0)  # NHWC bytes are channels_last already
        return x.contiguous(memory_format=self.runtime.memory_format)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """rgb (N, H, W, 3) uint8 -> depth (N, H, W) float32 metres in [near, far]."""
        with torch.inference_mode(), self.runtime.autocast():
            out = self.module(self._input(rgb))
            d = out.float().reshape(len(rgb), self.size, self.size).clamp_(self.near, self.far)
            return d.cpu().numpy()


def export_model(net: nn.Module, sim: SimConfig, fmt: str, out: str | Path) -> Path:
    """`net` as a file meeting the model contract, for `depth.model=torchscript` or `=onnx` (and for
    other runtimes): traced TorchScript, or ONNX with a dynamic batch dimension. Written atomically."""
    from common.export import export_network

    example = (torch.rand(2, 3, sim.image_size, sim.image_size),)
    return export_network(net, example, fmt, out, ["rgb"], ["depth"])


def build_predictor(sim: SimConfig, depth: DepthConfig, runtime: Runtime, threads: int = 0) -> Predictor | OnnxPredictor:
    """What `depth.model` names: the shipped weights (or `depth.model_path` weights), a TorchScript
    file, or an ONNX file (run by ONNX Runtime with `threads`, 0 = its default; torch's are the
    caller's). The oracle is no model: the server handles it."""
    if depth.model == "torchscript":
        return torchscript_predictor(sim, runtime, depth.model_path)
    if depth.model == "onnx":
        from services.depth.onnx_predictor import OnnxPredictor

        return OnnxPredictor(depth.model_path, sim, cuda=runtime.device.type == "cuda", threads=threads)
    if depth.model == "shipped":
        return shipped_predictor(sim, runtime, depth.model_path or None)
    raise DepthModelError(f"depth.model={depth.model}: not a model (the oracle sends the renderer's depth)")


def shipped_predictor(sim: SimConfig, runtime: Runtime, path: str | Path | None = None) -> Predictor:
    path = Path(path or shipped_weights(sim))
    net, _ = load_net(path, sim)
    return Predictor(net, runtime, sim, f"DepthNet({path.name})")


def torchscript_predictor(sim: SimConfig, runtime: Runtime, path: str | Path) -> Predictor:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(path), map_location=runtime.device)
    except (FileNotFoundError, ValueError):
        raise DepthModelError(f"{path}: no such TorchScript file") from None
    except RuntimeError as e:
        raise DepthModelError(f"{path}: not a TorchScript file ({e})") from None
    return Predictor(module, runtime, sim, f"TorchScript({path})")
