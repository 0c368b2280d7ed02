"""The paired summary's criterion: two drivers' episodes judged on both outcomes, from the records
`sesa eval --against` pairs and from the episodes files `sesa eval --paired` reads."""

import csv

import pytest

from common.stats import judge
from common.config import ConfigError
from services.evaluation.summary import EPISODE_FIELDS, paired_criterion, paired_runs, pooled_runs


def _records(success: int, collision: int, episodes: int = 400) -> list[dict]:
    """`success` episodes succeed, the next `collision` collide, the rest time out."""
    return [{"success": i < success, "collision": success <= i < success + collision,
             "timeout": i >= success + collision} for i in range(episodes)]


def test_the_criterion_judges_first_minus_second_on_both_outcomes_as_one_seed():
    policy, controller = _records(396, 2), _records(380, 0)  # 99% against 95% success, 0.5% against 0% collisions
    r = paired_criterion(policy, controller)
    diffs = {k: [[float(a[k]) - float(b[k]) for a, b in zip(policy, controller)]] for k in ("success", "collision")}
    assert r == judge(diffs["success"], diffs["collision"])
    assert r["success"]["point"] == pytest.approx(0.04) and r["collision"]["point"] == pytest.approx(0.005)
    # the success difference is clear of 0, but 2 of 400 collisions leave an upper bound past +0.5 points
    assert (r["verdict"], r["success"]["seeds"], r["success"]["episodes"]) == ("level", 1, 400)
    assert paired_criterion(controller, controller)["verdict"] == "level"  # nothing between them
    assert paired_criterion(_records(396, 0), controller)["verdict"] == "ahead"
    assert paired_criterion(controller, _records(396, 0))["verdict"] == "behind"  # the order says who is judged
    with pytest.raises(ValueError, match="same episodes"):
        paired_criterion(policy, controller[:-1])


def _write(path, driver: str, records: list[dict]) -> str:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, EPISODE_FIELDS, restval="")
        w.writeheader()
        for i, r in enumerate(records):
            w.writerow({"driver": driver, "suite": "standard", "episode": i, "seed": 1000 + i, "steps": 9,
                        "return": 1, "path_length_m": 1, "optimal_path_m": 1, "spl": 1, "overrides": "",
                        **{k: str(v) for k, v in r.items()}})
    return str(path)


def test_paired_files_carry_the_criterion_of_the_episodes_both_hold(tmp_path):
    policy, controller = _records(396, 0), _records(280, 0)
    a = _write(tmp_path / "a.csv", "policy:p", policy)
    b = _write(tmp_path / "b.csv", "reactive:camera-model", controller[:300])  # the first 300 episodes only
    r = paired_runs(a, b)
    assert r["episodes"] == 300 and r["criterion"] == paired_criterion(policy[:300], controller[:300])
    assert r["criterion"]["verdict"] == "ahead" and r["criterion"]["words"].startswith("ahead: success +")
    assert r["first"]["collision_rate"] == 0.0 and r["second"]["timeout_rate"] == pytest.approx(20 / 300)


def _write_pair(path, policy: list[dict], reference: list[dict], protocol: str = "") -> str:
    """A `sesa eval --against reactive --out` file: the policy's rows, then the reference's."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, EPISODE_FIELDS, restval="")
        w.writeheader()
        for driver, records in (("policy:p", policy), ("reactive:camera-model", reference)):
            for i, r in enumerate(records):
                w.writerow({"driver": driver, "suite": "standard", "episode": i, "seed": 1000 + i, "steps": 9,
                            "return": 1, "path_length_m": 1, "optimal_path_m": 1, "spl": 1, "overrides": "",
                            "split": "test", "protocol": protocol, "protocol_commit": "ab" * 20 if protocol else "",
                            **{k: str(v) for k, v in r.items()}})
    return str(path)


def test_pooled_seeds_are_judged_across_seeds_and_each_on_its_own(tmp_path):
    reference = _records(360, 0)
    seeds = [_records(392, 0), _records(380, 1), _records(396, 0)]  # 98%, 95% (1 collision), 99% against 90%
    files = [_write_pair(tmp_path / f"s{i}.csv", s, reference, "docs/protocol/v1.md") for i, s in enumerate(seeds)]
    r = pooled_runs(files)
    diffs = {k: [[float(a[k]) - float(b[k]) for a, b in zip(s, reference)] for s in seeds] for k in ("success",
                                                                                                    "collision")}
    assert r["criterion"] == judge(diffs["success"], diffs["collision"])  # seeds resampled, then their episodes
    assert (r["criterion"]["success"]["seeds"], r["episodes"], r["protocol"]) == (3, 400, "docs/protocol/v1.md")
    assert [s["criterion"] for s in r["seeds"]] == [paired_criterion(s, reference) for s in seeds]
    assert r["seeds"][1]["policy"]["collision_rate"] == pytest.approx(1 / 400)
    assert r["reference"]["success_rate"] == pytest.approx(0.9)
    assert r["criterion"]["verdict"] == "ahead"


def test_pooling_refuses_files_that_are_not_one_reference_run_on_the_same_episodes(tmp_path):
    reference = _records(360, 0)
    a = _write_pair(tmp_path / "a.csv", _records(392, 0), reference, "docs/protocol/v1.md")
    with pytest.raises(ConfigError, match="two or more"):
        pooled_runs([a])
    fewer = _write_pair(tmp_path / "fewer.csv", _records(392, 0)[:300], reference[:300], "docs/protocol/v1.md")
    with pytest.raises(ConfigError, match="other episodes"):
        pooled_runs([a, fewer])
    other_ref = _write_pair(tmp_path / "ref.csv", _records(392, 0), _records(361, 0), "docs/protocol/v1.md")
    with pytest.raises(ConfigError, match="not one reference run"):
        pooled_runs([a, other_ref])
    unsigned = _write_pair(tmp_path / "none.csv", _records(392, 0), reference)
    with pytest.raises(ConfigError, match="different protocols"):
        pooled_runs([a, unsigned])
    with pytest.raises(ConfigError, match="different protocols"):  # two files paired: the same rule
        paired_runs(a, unsigned)
    one = _write(tmp_path / "one.csv", "policy:p", _records(392, 0))
    with pytest.raises(ConfigError, match="1 driver"):
        pooled_runs([a, one])
