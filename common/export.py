"""Exporting a torch network to a file other runtimes load, and opening such an ONNX file: shared by
the depth model (`sesa depth export`, depth.model=onnx) and the policy (`sesa export-policy`)."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import torch
import torch.nn as nn

from common.durable import atomic_open, atomic_write_bytes
from common.spec import EXPORT_FORMATS


def export_network(net: nn.Module, example: tuple[torch.Tensor, ...], fmt: str, out: str | Path,
                   input_names: list[str], output_names: list[str]) -> Path:
    """`net` traced on `example` into `out`, atomically: TorchScript, or ONNX with one dynamic batch
    dimension (dim 0) shared by every input. `input_names` are `net.forward`'s argument names."""
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"export format {fmt!r}: one of {EXPORT_FORMATS}")
    out, net = Path(out), net.eval()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit is deprecated, still a file format here
        if fmt == "torchscript":
            with atomic_open(out) as f:
                torch.jit.save(torch.jit.trace(net, example), f)
            return out
        warnings.simplefilter("ignore", FutureWarning)  # torch.export's own, about its internals
        warnings.filterwarnings("ignore", "# The axis name")  # inputs sharing one batch Dim, as meant
        logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)  # no torchvision
        batch = torch.export.Dim("batch")
        program = torch.onnx.export(net, example, input_names=input_names, output_names=output_names,
                                    dynamic_shapes={name: {0: batch} for name in input_names}, dynamo=True,
                                    verbose=False)
        atomic_write_bytes(out, program.model_proto.SerializeToString())
    return out


def onnx_session(path: str | Path, threads: int = 0, cuda: bool = False):
    """(ONNX Runtime session, whether it runs on CUDA); ValueError with ORT's message for a file it cannot load.
    `threads` 0: ONNX Runtime's default (every core); CUDA only where the installed runtime has it."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads, opts.inter_op_num_threads = threads, 1
    opts.log_severity_level = 3  # errors only: its warnings about unused initializers are not ours
    cuda = cuda and "CUDAExecutionProvider" in ort.get_available_providers()
    providers = (["CUDAExecutionProvider"] if cuda else []) + ["CPUExecutionProvider"]
    try:
        return ort.InferenceSession(str(path), opts, providers=providers), cuda
    except Exception as e:  # its NoSuchFile, InvalidProtobuf, InvalidGraph... derive from Exception only
        raise ValueError(str(e)) from None
