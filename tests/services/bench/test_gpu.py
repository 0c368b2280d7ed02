"""`sesa bench gpu` and deploy/gpu-check.sh: on a machine without CUDA (this one, CI) a clear exit that measured
nothing; with CUDA stood in for, the figures it gathers and the settings it measures them at."""

import json
import subprocess

import torch

from services.bench import gpu
from services.cli import main
from services.cli.bench.gpu import NO_CUDA_EXIT
from tests.deploy.helpers import ROOT


def test_without_cuda_it_exits_saying_so(capsys):
    assert not torch.cuda.is_available()  # CI's torch is the CPU build
    assert main(["bench", "gpu", "--preset", "paper"]) == NO_CUDA_EXIT == 2
    out, err = capsys.readouterr()
    (line,) = out.strip().splitlines()
    res = json.loads(line)
    assert res["device"] is None and res["error"].startswith("no CUDA device: torch ")
    assert err.startswith("sesa bench gpu: no CUDA device")


def test_the_script_runs_the_bench_at_the_papers_size_and_passes_its_exit_on():
    out = subprocess.run([str(ROOT / "deploy" / "gpu-check.sh")], capture_output=True, text=True, timeout=300)
    assert out.returncode == NO_CUDA_EXIT, out.stderr[-2000:]
    assert json.loads(out.stdout)["device"] is None and "no CUDA device" in out.stderr
    assert "Traceback" not in out.stderr


def test_on_a_cuda_device_it_measures_the_learner_at_batch_256_in_each_mode_and_the_depth_server(monkeypatch):
    seen = {}

    def learner_bench(cfg, updates, repeats, variants, modes, warmup, log):
        seen["learner"] = cfg
        return {"results": {variants[0]: {m: {"updates_per_s": 10.0 + i, "runtime": f"cuda {m}"}
                                          for i, m in enumerate(modes)}}, "skipped": {}}

    def depth_bench(cfg, clients, seconds, inflight, frames, image_size, log):
        seen["depth"] = cfg
        return {"on": {str(clients[0]): {"frames_per_s": 5000.0}}, "bare": {"batch_8": 9000.0}, "runtime": "cuda"}

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a: "NVIDIA H100 80GB HBM3")
    monkeypatch.setattr(gpu, "run_learner_bench", learner_bench)
    monkeypatch.setattr(gpu, "run_depth_bench", depth_bench)
    from common.config import load_config

    res = gpu.run_gpu_check(load_config("paper"))
    assert res["device"] == "NVIDIA H100 80GB HBM3" and res["batch_size"] == 256
    assert list(res["learner_updates_per_s"]) == ["fp32", "bf16", "fp32_compiled", "bf16_compiled"]
    assert res["depth_frames_per_s"] == 5000.0 and res["depth_bare_frames_per_s"] == {"batch_8": 9000.0}
    paper = load_config("paper")
    assert seen["learner"].learner.batch_size == 256 and seen["learner"].learner.device == "cuda"
    assert seen["depth"].depth.device == "cuda"
    assert (seen["learner"].sim, seen["learner"].learner.hidden_1) == (paper.sim, paper.learner.hidden_1)
    json.dumps(res)  # one JSON line
