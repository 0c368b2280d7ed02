"""The depth model: its serving (the server that answers depth requests, the client that asks) and
its training (the data set and the recipe), apart."""

from __future__ import annotations

from dataclasses import dataclass

from common.config.options import ConfigError, opt


@dataclass
class DepthConfig:
    """The depth model as served: what answers depth requests, its batcher, and the clients' patience."""
    max_batch: int = opt(32, "most frames in one forward pass of the depth server's dynamic batcher",
                         lo=1, hi=4096)
    max_wait_ms: float = opt(2.0, "longest the batcher waits for more frames after the first one arrives "
                             "(0 = run whatever is queued at once)", lo=0.0, hi=10_000.0)
    queue_frames: int = opt(256, "frames queued for inference at most; a request that does not fit is "
                            "answered 'busy' at once", lo=1, hi=1_000_000)
    max_request_frames: int = opt(256, "most frames one request may carry (larger ones get an error reply)",
                                  lo=1, hi=1_000_000)
    model: str = opt("shipped", "what answers depth requests: the shipped weights, a user TorchScript or ONNX "
                     "file (depth.model_path; ONNX runs on ONNX Runtime), or the renderer's depth sent along with "
                     "the request (ablation)", choices=("shipped", "torchscript", "onnx", "oracle"))
    model_path: str = opt("", "TorchScript or ONNX file for depth.model=torchscript / onnx, or a `sesa depth "
                          "train` weights "
                          "file replacing the shipped ones for depth.model=shipped ('' = services/depth/weights/"
                          "depth_<image_size>.pt, else depth_64.pt resized)")
    device: str = opt("auto", "where the depth model runs: auto = CUDA when present, else CPU",
                      choices=("auto", "cpu", "cuda"))
    precision: str = opt("auto", "autocast precision: auto = bf16 on CUDA with bf16 or on a CPU with AMX, "
                         "else fp32", choices=("auto", "fp32", "bf16"))
    memory_format: str = opt("auto", "conv tensor layout: auto = channels_last on CPU and with bf16, "
                             "contiguous for CUDA fp32", choices=("auto", "contiguous", "channels_last"))
    server_threads: int = opt(1, "torch intra-op threads of the depth server (0 = torch's default). One leaves "
                              "the other cores to Zenoh, the request handling and the clients: on 2 cores it "
                              "served 1.4-2x the frames/s of two (docs/DEPTH.md); Ray's workers default to one",
                              lo=0, hi=1024)
    timeout_s: float = opt(2.0, "client: how long one depth request waits for its reply", lo=0.01, hi=3600.0)
    retries: int = opt(3, "client: extra tries after a timeout or a 'busy' reply, with backoff", lo=0, hi=100)
    servers: int = opt(1, "depth services the run starts; rollout actor i asks server i % K (round robin), the "
                       "evaluator server 0", lo=1, hi=1024)
    patience_s: float = opt(120.0, "actors and the evaluator: how long to keep asking an unanswering depth server "
                            "(one that is being restarted) before failing", lo=0.0, hi=1e6)

    def check(self) -> None:
        if self.max_request_frames > self.queue_frames:
            raise ConfigError(f"depth.max_request_frames={self.max_request_frames} exceeds depth.queue_frames="
                              f"{self.queue_frames}: such a request could never be queued and would be busy forever")
        if self.model in ("torchscript", "onnx") and not self.model_path:
            raise ConfigError(f"depth.model={self.model} needs depth.model_path (the {self.model} file to load)")


@dataclass
class DepthTrainConfig:
    """`sesa depth make-data`, `sesa depth train` and `sesa depth eval`: the data set and the recipe."""
    data_dir: str = opt("data/depth", "where `sesa depth make-data` writes and training/eval read the data set")
    train_scenes: int = opt(4000, "scenes (layouts) rendered for training", lo=1, hi=1_000_000)
    val_scenes: int = opt(150, "scenes rendered for validation (model selection)", lo=1, hi=1_000_000)
    test_scenes: int = opt(300, "held-out scenes for the accuracy report (never trained or selected on)",
                           lo=1, hi=1_000_000)
    views_per_scene: int = opt(10, "camera poses rendered per scene", lo=1, hi=10_000)
    close_views: float = opt(0.0, "share of the views drawn with the robot 1-20 cm from the obstacle it faces, "
                             "the range a scan memory is built from beside an obstacle (0: the data set as "
                             "before the option)", lo=0.0, hi=1.0)
    epochs: int = opt(25, "training epochs over the training split", lo=1, hi=10_000)
    batch_size: int = opt(64, "training batch size", lo=1, hi=65_536)
    lr: float = opt(2e-3, "peak AdamW learning rate (one-cycle schedule)", lo=1e-7, hi=1.0)
    grad_weight: float = opt(0.5, "weight of the multi-scale log-depth gradient term in the training loss",
                             lo=0.0, hi=100.0)
    threads: int = opt(0, "torch intra-op threads of `sesa depth train` and `sesa depth eval` (0 = torch's default)",
                       lo=0, hi=1024)
