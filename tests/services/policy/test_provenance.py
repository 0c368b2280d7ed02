"""A protocol's shipped policy: its card names the protocol, carries config_sha256 and the run's resolved
config, and `training_differences` says where today's default preset would train otherwise."""

import dataclasses
import json

import pytest

from common.config import ConfigError, dump_yaml, load_config, to_dict
from common.protocol import PROJECT_ROOT, committed_protocol
from common.spec import make_spec
from services.cli import main
from services.learner.checkpoint import save_checkpoint
from services.learner.sac import make_learner_state
from services.policy.provenance import protocol_preset, training_differences

PROTOCOL = "docs/protocol/v1.md"


def test_a_changed_training_key_is_a_difference_and_where_a_run_writes_is_not():
    card = to_dict(load_config("default"))
    today = to_dict(load_config("default", ["run.name=elsewhere", "metrics.port=9100", "learner.threads=2",
                                            "run.seed=7", "train.total_env_steps=5"]))
    assert training_differences(card, today) == []  # names, ports, threads; the protocol's seed and budget
    moved = to_dict(load_config("default", ["learner.lr=0.001", "sim.odom_noise_dist=0"]))
    assert training_differences(card, moved) == ["learner.lr: 0.0003 on the card, 0.001 today",
                                                 "sim.odom_noise_dist: 0.01 on the card, 0.0 today"]


def test_a_key_added_since_the_card_counts_unless_declared_to_keep_the_behaviour():
    today = to_dict(load_config("default"))
    card = json.loads(json.dumps(today))
    del card["replay"]["alpha"]
    assert training_differences(card, today, kept={}) == [
        "replay.alpha: added since the card (default 0.6); declare in services/policy/provenance.py "
        "KEPT_BEHAVIOUR why it trains as before, or re-ship"]
    assert training_differences(card, today, kept={"replay.alpha": "0.6: as before"}) == []
    assert training_differences(today, card) == ["replay.alpha: 0.6 on the card, gone from today's config"]


def test_the_protocol_names_the_preset_commit_and_its_config_sha256():
    named = protocol_preset((PROJECT_ROOT / PROTOCOL).read_text(), PROTOCOL)
    assert named == {"preset_commit": "f04daca4e60d",
                     "config_sha256": "ee69d42d0ca148048d66d25e67ff9f376f59e58f7394e5da2df9c3c0ecd01790"}
    with pytest.raises(ConfigError, match="names no preset commit"):
        protocol_preset("# a protocol of nothing", "x.md")


def test_export_under_a_protocol_puts_it_and_the_runs_config_on_the_card(tmp_path, capsys):
    cfg = load_config("tiny", ["sim.depth_source=oracle", "learner.device=cpu", "run.seed=3"])
    run = tmp_path / "run"
    (run / "learner").mkdir(parents=True)
    (run / "config.yaml").write_text(dump_yaml(cfg))
    state = make_learner_state(make_spec(cfg.sim), dataclasses.replace(cfg.learner, variant="sesa"), seed=3)
    ckpt = save_checkpoint(run / "learner", state)
    out = tmp_path / "policy.onnx"
    assert main(["export-policy", "--checkpoint", str(ckpt), "--format", "onnx", "--out", str(out),
                 "--protocol", PROTOCOL]) == 0  # --preset default, but the run's own config is what it was
    card = json.loads(out.with_name("policy.onnx.json").read_text())
    assert card["protocol"] == {"path": PROTOCOL, "commit": committed_protocol(PROTOCOL).commit,
                                "preset_commit": "f04daca4e60d"}
    assert card["config_sha256"] == "ee69d42d0ca148048d66d25e67ff9f376f59e58f7394e5da2df9c3c0ecd01790"
    assert card["config"] == to_dict(cfg) and card["protocol_keys"] == {"run.seed": 3, "train.total_env_steps": cfg.train.total_env_steps}
    assert card["inputs"]["stack"] == [None, 4, 16, 16]  # exported under the run's (tiny) camera
    assert training_differences(card["config"], to_dict(cfg)) == []
    (run / "config.yaml").unlink()
    capsys.readouterr()
    assert main(["export-policy", "--checkpoint", str(ckpt), "--format", "onnx", "--out", str(out),
                 "--protocol", PROTOCOL]) == 1
    assert "no config.yaml in its run directory" in capsys.readouterr().err


def test_todays_default_preset_trains_as_the_one_protocol_v1_names(tmp_path):
    """The protocol's preset, rebuilt from git at the commit it names: its `sesa config show --preset default`
    hashes to the protocol's config_sha256, and today's default differs from it on no key that changes
    training (keys added since are declared in KEPT_BEHAVIOUR)."""
    import hashlib
    import os
    import subprocess
    import sys

    import yaml

    named = protocol_preset((PROJECT_ROOT / PROTOCOL).read_text(), PROTOCOL)
    tree = tmp_path / "at-protocol"
    subprocess.run(["git", "-C", str(PROJECT_ROOT), "worktree", "add", "--detach", str(tree),
                    named["preset_commit"]], check=True, capture_output=True)
    try:
        env = {**os.environ, "PYTHONPATH": str(tree)}
        shown = subprocess.run([sys.executable, "-m", "services.cli", "config", "show", "--preset", "default"],
                               cwd=tree, env=env, check=True, capture_output=True).stdout
    finally:
        subprocess.run(["git", "-C", str(PROJECT_ROOT), "worktree", "remove", "--force", str(tree)], check=True)
    assert hashlib.sha256(shown).hexdigest() == named["config_sha256"]
    assert training_differences(yaml.safe_load(shown), to_dict(load_config("default"))) == []
