"""`sesa depth export` and `sesa depth eval` of what it wrote: the report of a user's ONNX or
TorchScript model on the held-out scenes is the shipped model's, through the whole CLI."""

import json

import pytest

from common.config import DepthConfig, SimConfig
from services.cli import main
from services.depth import data as D

SIM = SimConfig(image_size=64)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("depth-data")
    D.make_data(SIM, DepthConfig(train_scenes=1, val_scenes=1, test_scenes=3, views_per_scene=4), out)
    return out


def _eval(capsys, data_dir, *args) -> dict:
    assert main(["depth", "eval", "--grid", "", f"depth.data_dir={data_dir}", "sim.image_size=64", *args]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_an_exported_model_reports_the_shipped_accuracy(tmp_path, capsys, data_dir, fmt):
    out = tmp_path / f"model.{fmt}"
    assert main(["depth", "export", "--format", fmt, "--out", str(out), "sim.image_size=64"]) == 0
    written = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert written["out"] == str(out) and 0 < out.stat().st_size < 5_000_000
    shipped = _eval(capsys, data_dir)
    user = _eval(capsys, data_dir, f"depth.model={fmt}", f"depth.model_path={out}")
    assert user["frames"] == shipped["frames"] == 12 and str(out) in user["model"]
    for part, m in shipped["metrics"].items():
        for k, v in m.items():
            assert user["metrics"][part][k] == pytest.approx(v, rel=1e-3, abs=1e-4, nan_ok=True), (part, k)


def test_eval_and_export_refuse_what_they_cannot_use(tmp_path, capsys, data_dir):
    assert main(["depth", "eval", f"depth.data_dir={data_dir}", "depth.model=onnx"]) == 2  # no model_path
    assert "depth.model=onnx needs depth.model_path" in capsys.readouterr().err
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    assert main(["depth", "eval", f"depth.data_dir={data_dir}", "depth.model=onnx",
                 f"depth.model_path={tmp_path / 'junk.onnx'}"]) == 1
    assert "not a loadable ONNX model" in capsys.readouterr().err
    assert main(["depth", "eval", f"depth.data_dir={data_dir}", "depth.model=oracle"]) == 1
    assert "not a model" in capsys.readouterr().err
    assert main(["depth", "export", "--format", "onnx", "--out", str(tmp_path / "x.onnx"),
                 "--weights", str(tmp_path / "missing.pt")]) == 1
    assert "no such weights file" in capsys.readouterr().err and not (tmp_path / "x.onnx").exists()
