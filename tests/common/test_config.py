import re
import subprocess
import sys

import pytest

from common.config import (RENAMED, Config, ConfigError, config_from_dict, describe, dump_yaml, load_config,
                           preset_path)
from services.cli import main


@pytest.mark.parametrize("preset", [None, "paper"])  # the dataclass defaults (the default preset) and the paper's
def test_defaults_match_table_one(preset):
    cfg = load_config(preset)
    assert (cfg.learner.lr, cfg.learner.gamma, cfg.learner.tau) == (3e-4, 0.99, 5e-3)
    assert (cfg.learner.log_std_min, cfg.learner.log_std_max) == (-20.0, 2.0)
    assert cfg.sim.frame_stack == 4 and cfg.sim.max_episode_steps == 500 and cfg.expert.episodes == 200


def test_the_paper_preset_has_the_papers_sizes_reward_and_state():
    cfg = load_config("paper")
    assert (cfg.learner.batch_size, cfg.replay.capacity, cfg.sim.image_size) == (128, 100_000, 64)  # Table I, 64x64
    assert (cfg.learner.conv_channels, cfg.learner.hidden_1, cfg.learner.hidden_2) == (32, 800, 600)
    sim = cfg.sim
    assert (sim.memory_bins, sim.shaping_progress, sim.shaping_step, sim.shaping_proximity) == (0, 0, 0, 0)
    assert (cfg.learner.bc_weight, cfg.learner.barrier_weight, cfg.learner.policy_ema_decay) == (0, 0, 0)


def test_the_defaults_are_the_default_preset():
    assert dump_yaml(Config()) == dump_yaml(load_config(None)) == dump_yaml(load_config("default"))


def test_config_show_without_a_preset_is_the_default_preset_and_help_shows_what_runs(capsys):
    assert main(["config", "show"]) == 0
    plain = capsys.readouterr().out
    assert main(["config", "show", "--preset", "default"]) == 0
    assert plain == capsys.readouterr().out == dump_yaml(load_config("default"))
    assert main(["config", "help"]) == 0
    text, cfg = capsys.readouterr().out, load_config("default")
    for key, value in (("sim.image_size", cfg.sim.image_size), ("learner.hidden_1", cfg.learner.hidden_1),
                       ("sim.memory_bins", cfg.sim.memory_bins)):
        assert re.search(rf"^{re.escape(key)} +\w+ +default={value!r}$", text, re.M), key


@pytest.mark.parametrize("old", sorted(RENAMED))
def test_an_old_key_as_an_override_names_its_new_one(old):
    with pytest.raises(ConfigError, match=f"'{re.escape(old)}' was renamed '{re.escape(RENAMED[old])}'"):
        load_config(None, [f"{old}=1"])


def test_an_old_key_in_a_preset_or_a_saved_run_config_names_its_new_one(tmp_path):
    path = tmp_path / "config.yaml"  # a run's saved config, as `sesa train --resume` reads it
    path.write_text(dump_yaml(load_config(None)).replace("  policy_ema_decay:", "  policy_average:"))
    with pytest.raises(ConfigError, match="'learner.policy_average' was renamed 'learner.policy_ema_decay'"):
        load_config(path)
    path.write_text("extends: default\nexpert:\n  out: data/x\ndepth:\n  epochs: 3\n")
    with pytest.raises(ConfigError, match="'expert.out' was renamed 'replay.expert_dir'"):
        load_config(path)
    path.write_text("depth:\n  epochs: 3\n")
    with pytest.raises(ConfigError, match="'depth.epochs' was renamed 'depth_train.epochs'"):
        load_config(path)
    with pytest.raises(ConfigError, match="'depth.epochs' was renamed"):  # how config crosses into Ray actors
        config_from_dict({"depth": {"epochs": 3}})


def test_the_config_does_not_import_the_spec():
    code = "import sys, common.config; print('common.spec' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"  # the robot's constants come from common.constants: no circle


def test_overrides_are_typed():
    cfg = load_config(None, ["sim.image_size=32", "learner.lr=1e-3", "transport.connect=[tcp/127.0.0.1:7000]"])
    assert cfg.sim.image_size == 32 and cfg.learner.lr == pytest.approx(1e-3)
    assert cfg.transport.connect == ["tcp/127.0.0.1:7000"]


@pytest.mark.parametrize("override, names", [
    ("sim.no_such_key=1", "sim.no_such_key"),
    ("nosection.x=1", "nosection"),
    ("sim.image_size=4", "sim.image_size"),
    ("sim.image_size=abc", "sim.image_size"),
    ("sim.image_size=2.5", "sim.image_size"),
    ("expert.store_rgb=3", "expert.store_rgb"),
    ("learner.variant=ppo", "learner.variant"),
    ("learner.gamma=1.5", "learner.gamma"),
    ("learner.lr=.nan", "learner.lr"),
    ("run.name=../etc", "run.name"),
    ("sim.obstacles_min=9", "sim.obstacles_min"),
    ("learner.log_std_min=3", "learner.log_std_min"),
    ("transport.connect=5", "transport.connect"),
])
def test_bad_config_names_the_field(override, names):
    with pytest.raises(ConfigError, match=names.replace(".", r"\.")):
        load_config(None, [override])


def test_malformed_override_and_unknown_preset():
    with pytest.raises(ConfigError, match="section.key=value"):
        load_config(None, ["image_size"])
    with pytest.raises(ConfigError, match="unknown preset 'nope'"):
        preset_path("nope")


def test_preset_file_round_trip(tmp_path):
    cfg = load_config(None, ["sim.image_size=48", "run.name=r1"])
    path = tmp_path / "resolved.yaml"
    path.write_text(dump_yaml(cfg))
    assert load_config(path) == cfg


def test_preset_with_unknown_key_is_refused(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("sim:\n  imagesize: 64\n")
    with pytest.raises(ConfigError, match="sim.imagesize"):
        load_config(path)


def test_every_option_has_help():
    rows = describe(Config)
    assert len(rows) > 30
    assert all(help_text.strip() for _, _, _, help_text in rows), [r[0] for r in rows if not r[3].strip()]


def test_preset_extends_another_key_by_key(tmp_path):
    base, top = load_config("default"), load_config("compose")
    assert top.learner.hidden_1 == base.learner.hidden_1 and top.sim.image_size == base.sim.image_size  # from default
    assert top.transport.connect == ["tcp/zenoh:7447"] and top.replay.min_size == base.replay.min_size
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text(f"extends: {b}\n")
    b.write_text(f"extends: {a}\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_config(a)


def test_the_barrier_needs_the_scan_memory_and_an_arc_short_of_its_range():
    assert load_config("default").learner.barrier_weight == 1.0  # the default preset's
    assert load_config("paper").learner.barrier_weight == 0.0  # the paper's: off
    assert (load_config("default").learner.barrier_min_speed_mps, load_config("paper").learner.barrier_min_speed_mps) \
        == (0.15, 0.0)
    with pytest.raises(ConfigError, match="sim.memory_bins > 0"):
        load_config("default", ["learner.barrier_weight=1", "sim.memory_bins=0"])
    with pytest.raises(ConfigError, match="sim.memory_range_m"):  # 0.05 + 0.22 m/s * 5 s reaches past 1 m
        load_config("default", ["learner.barrier_weight=1", "learner.barrier_horizon_s=5"])
    with pytest.raises(ConfigError, match="top speed"):
        load_config("default", ["learner.barrier_min_speed_mps=0.3"])
    off = load_config("default", ["learner.barrier_weight=0", "learner.barrier_horizon_s=5"])
    assert off.learner.barrier_weight == 0  # off: no check


def test_migrate_moves_old_keys_to_their_new_names_in_place():
    from common.config.renamed import migrate

    old = {"expert": {"episodes": 3, "out": "data/a"}, "replay": {"expert_dir": "data/b"},
           "learner": {"vector": 1, "pos_features": 16, "policy_average": 0.9}, "depth": {"epochs": 2, "max_batch": 8},
           "train": {}}
    new = migrate(old)
    assert new["expert"] == {"episodes": 3} and new["replay"] == {"expert_dir": "data/b"}  # the key the code read
    assert list(new["learner"]) == ["vector", "vector_features", "policy_ema_decay"]  # renamed where it stood
    assert new["depth"] == {"max_batch": 8} and new["depth_train"] == {"epochs": 2}
    assert list(new) == ["expert", "replay", "learner", "depth", "depth_train", "train"]
    del new["learner"]["vector"]  # (not a config key: it only marks the position)
    assert config_from_dict(new).depth_train.epochs == 2


def test_ray_gpu_requests_are_a_share_of_one_card_or_whole_cards():
    assert (Config().ray.learner_gpus, Config().ray.depth_gpus) == (0.0, 0.0)  # today's run: no GPU asked for
    cfg = load_config("default", ["ray.learner_gpus=0.5", "ray.depth_gpus=2"])
    assert (cfg.ray.learner_gpus, cfg.ray.depth_gpus) == (0.5, 2.0)
    with pytest.raises(ConfigError, match=r"ray.learner_gpus=1.5: above 1 GPU it must be a whole number"):
        load_config("default", ["ray.learner_gpus=1.5"])
    with pytest.raises(ConfigError, match=r"ray.depth_gpus"):
        load_config("default", ["ray.depth_gpus=-1"])
