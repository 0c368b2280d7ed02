import json

from services.cli import main


def test_collect_expert_is_rerunnable_and_refuses_a_mismatch(tmp_path, capsys):
    out = str(tmp_path / "expert")
    assert main(["collect-expert", "--episodes", "2", "--out", out]) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert first["episodes"] == 2 and "reused" not in first
    assert main(["collect-expert", "--episodes", "2", "--out", out]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["reused"] == out
    # the episodes store ground-truth depth: the same data set serves a run with either depth source
    for source in ("oracle", "model"):
        assert main(["collect-expert", "--episodes", "2", "--out", out, f"sim.depth_source={source}"]) == 0
        assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["reused"] == out
    assert main(["collect-expert", "--episodes", "3", "--out", out]) == 1
    assert "--overwrite" in capsys.readouterr().err
    assert main(["collect-expert", "--episodes", "3", "--out", out, "--overwrite"]) == 0
