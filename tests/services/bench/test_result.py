"""What every `sesa bench ... --out FILE` writes: the result headed by the command that made it."""

import json

from services.bench import write_result


def test_a_result_is_written_whole_with_its_command_first(tmp_path):
    out = tmp_path / "new" / "bench.json"
    write_result({"p50": 7.7}, out, "sesa bench robot --episodes 50")
    assert list(json.loads(out.read_text()).items()) == [("command", "sesa bench robot --episodes 50"), ("p50", 7.7)]
    write_result({"p50": 8.1}, out, "again")
    assert json.loads(out.read_text()) == {"command": "again", "p50": 8.1}
    assert [p.name for p in out.parent.iterdir()] == ["bench.json"]  # no temporary file left beside it
