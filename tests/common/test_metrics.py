import urllib.request

import pytest

from common.config import MetricsConfig
from common.metrics import ENV_STEPS, WIRE_REJECTS, MetricDef, Metrics


def test_metrics_served_on_loopback_with_base_labels():
    m = Metrics("actor", "a0", run="r1")
    m(ENV_STEPS).inc(3)
    m(WIRE_REJECTS, endpoint="insert", reason="shape").inc()
    server = m.serve(MetricsConfig(port=0))
    try:
        assert server.host == "127.0.0.1"
        body = urllib.request.urlopen(server.url, timeout=5).read().decode()
        assert 'sesa_env_steps_total{instance="a0",run="r1",service="actor"} 3.0' in body
        assert 'sesa_wire_rejects_total{endpoint="insert",instance="a0",reason="shape",run="r1",service="actor"} 1.0' in body
    finally:
        server.close()


@pytest.mark.parametrize("name, kind", [("env_steps_total", "counter"), ("sesa_steps", "counter"),
                                        ("sesa_size_total", "gauge")])
def test_naming_rules_are_enforced(name, kind):
    with pytest.raises(ValueError):
        MetricDef(name, kind, "help")


def test_target_file_written_atomically_and_removed_on_close(tmp_path):
    import json

    m = Metrics("actor", "actor-3", run="cpu-sac")
    server = m.serve(MetricsConfig(port=0, sd_dir=str(tmp_path)))
    other_run = Metrics("actor", "actor-3", run="cpu-sac-norm").serve(MetricsConfig(port=0, sd_dir=str(tmp_path)))
    try:
        f = tmp_path / "cpu-sac--actor--actor-3.json"  # the other run's actor-3 keeps its own file
        assert sorted(p.name for p in tmp_path.iterdir()) == [f.name, "cpu-sac-norm--actor--actor-3.json"]
        assert json.loads(f.read_text()) == [{"targets": [f"127.0.0.1:{server.port}"],
                                              "labels": {"run": "cpu-sac", "service": "actor", "instance": "actor-3"}}]
        other_run.close()  # removes its own file only
        assert [p.name for p in tmp_path.iterdir()] == [f.name]
        again = m.serve(MetricsConfig(port=0, sd_dir=str(tmp_path)))  # a restarted process: same file, new port
        assert json.loads(f.read_text())[0]["targets"] == [f"127.0.0.1:{again.port}"]
        again.close()
    finally:
        server.close()
    assert not list(tmp_path.iterdir())


def test_metric_names_are_unique_and_the_learning_gauges_carry_their_label():
    from common import metrics as M

    names = [d.name for d in M.ALL]
    assert len(names) == len(set(names))
    m = Metrics("learner", "r1", run="r1")
    m(M.LEARNER_GRAD_NORM, network="critic").set(2.5)
    m(M.LEARNER_TD_ERROR, stat="p99").set(7.0)
    m(M.LEARNER_EXPERT_RATIO).set(0.25)
    body = m.expose().decode()
    assert 'sesa_learner_grad_norm{instance="r1",network="critic",run="r1",service="learner"} 2.5' in body
    assert 'sesa_learner_td_error_abs{instance="r1",run="r1",service="learner",stat="p99"} 7.0' in body
    assert 'sesa_learner_batch_expert_ratio{instance="r1",run="r1",service="learner"} 0.25' in body
    with pytest.raises(ValueError):  # a gauge's labels are its definition's: no stray ones
        m(M.LEARNER_Q, network="critic")
