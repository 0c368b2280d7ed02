"""`sesa bench collect`: both sides run the depth the config names (the model: in-process against the
depth server over Zenoh; or the renderer), and what it cannot measure is refused in one line."""

import json

import numpy as np
import pytest

from common.config import load_config
from common.sim.env import NavEnv
from common.spec import DEPTH, RGB, make_spec
from services.bench.collect import InProcessDepth
from services.cli import main
from services.depth.client import LocalDepthClient, ServedDepth
from services.depth.server import build_server


@pytest.mark.parametrize("model", ["shipped", "oracle"])
def test_the_single_process_side_sees_the_served_maps(model):
    cfg = load_config("tiny", ["sim.depth_source=model", f"depth.model={model}"])
    env = NavEnv(cfg.sim)
    obs = [env.reset(seed=s)[0] for s in range(3)]
    env.close()
    rgb, truth = np.stack([o[RGB] for o in obs]), np.stack([o[DEPTH] for o in obs])
    server = build_server(cfg).start()
    try:
        served = ServedDepth(LocalDepthClient(server, make_spec(cfg.sim))).predict(rgb, truth)
    finally:
        server.close()
    local = InProcessDepth(cfg)
    # the same model, runtime and millimetre rounding: the maps the actors get from the server, exactly
    np.testing.assert_array_equal(local.predict(rgb, truth), served)
    assert local.what.startswith("DepthNet(" if model == "shipped" else "oracle")


@pytest.mark.parametrize("source", ["model", "oracle"])
def test_bench_collect_measures_both_sides_end_to_end(source, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert main(["bench", "collect", "--seconds", "1", "--preset", "tiny", f"run.dir={tmp_path}",
                 f"sim.depth_source={source}"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (res["actors"], res["envs_per_actor"], res["image_size"], res["seconds"]) == (2, 1, 16, 1.0)
    assert res["depth_source"] == source
    single, distributed = res["single_process_steps_per_s"], res["distributed_steps_per_s"]
    assert single > 0 and distributed > 0 and res["ratio"] == pytest.approx(distributed / single)
    if source == "model":
        assert res["depth"].startswith("DepthNet(")
        # every env step of the distributed side was a frame the depth server answered (resets add some)
        served = res["depth_server"]
        # (the window's start and end counters are read while requests are in flight: one per actor)
        assert served["busy"] == 0 and served["frames"] >= served["requests"] - res["actors"] > 0
        assert 0.8 <= served["frames"] / served["env_steps"] <= 2.0  # the same window (not the nominal seconds,
        # which a loaded machine's slower stats polls stretch)
    else:
        assert res["depth_server"] is None and res["depth"].startswith("renderer")
    assert list(tmp_path.iterdir()) == []  # the replay's log and snapshot went to scratch, not the run's dir


def test_bench_collect_refuses_what_it_cannot_measure(capsys):
    for args, field in ((["train.ray_address=auto"], "train.ray_address"),
                        (["metrics.port=9400"], "metrics.port"),
                        (["--seconds", "0"], "--seconds")):
        assert main(["bench", "collect", "--preset", "tiny", "sim.depth_source=model", *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"sesa: config error: {field}=") and err.count("\n") == 1, err
