"""The summary of driven episodes, and the episodes files that let two drivers be paired.

One summariser (`summarise`) for every command that drives episodes: rates with Wilson 95% intervals
(common/stats.py), SPL (success weighted by path length, Anderson et al. 2018, against the planner's
shortest path), return, path length. An episodes file holds one row per driver and episode
(`sesa eval --out`, a run's final_episodes.csv, `sesa sim-robot --out`); `paired_runs` pairs two of
them episode for episode, the success difference with Newcombe's paired interval, and `paired_criterion`
judges the pair on both outcomes (common/stats.py `judge`: ahead, level or behind); `pooled_runs` judges
several seeds' paired files at once, the interval across seeds.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from common.config import ConfigError
from common.protocol import Protocol, protocol_fields
from common.stats import judge, paired_difference, wilson
from common.suites import episode_seed, get_suite, split_of

OUTCOMES = ("success", "collision", "timeout")
# one row per driver and episode: `sesa eval --out`, and a run's final evaluation (final_episodes.csv)
EPISODE_FIELDS = ("driver", "suite", "episode", "seed", "success", "collision", "timeout", "hit", "steps",
                  "return", "path_length_m", "optimal_path_m", "spl", "overrides", "hit_bearing_deg",
                  "hit_seen_ago", "hit_seen_path_m", "hit_memory_gap_m", "split", "protocol", "protocol_commit")
# absent from files written before them; empty where nothing was hit (or, hit_seen_*, the spot never seen;
# hit_memory_gap_m, a driver without the scan memory; protocol*, episodes driven under no protocol)
NEWER_FIELDS = ("hit_bearing_deg", "hit_seen_ago", "hit_seen_path_m", "hit_memory_gap_m", "split", "protocol",
                "protocol_commit")


def summarise(eps: list[dict]) -> dict:
    """Episodes (`episode.run_episode`'s records, or an expert data set's entries) -> the summary every
    command reports: episodes and their mean steps, each outcome's rate with its Wilson 95% interval
    (`<outcome>_lo/_hi`), and where the episodes carry them SPL, mean return and path length, what the
    collisions hit, and the shield's override rate when one drove."""
    n = len(eps)
    out = {"episodes": n, "mean_steps": sum(e["steps"] for e in eps) / n}
    for key in OUTCOMES:
        k = sum(e[key] for e in eps)
        lo, hi = wilson(k, n)
        out |= {f"{key}_rate": k / n, f"{key}_lo": lo, f"{key}_hi": hi}
    for key, name in (("spl", "spl"), ("return", "mean_return"), ("path_length_m", "mean_path_length_m")):
        if key in eps[0]:
            out[name] = float(np.mean([e[key] for e in eps]))
    if "hit" in eps[0]:
        hits = [e["hit"] for e in eps if e["collision"]]
        out |= {"obstacle_hits": sum(h != "wall" for h in hits), "wall_hits": sum(h == "wall" for h in hits)}
    if "overrides" in eps[0]:
        out["shield_override_rate"] = sum(e["overrides"] for e in eps) / sum(e["steps"] for e in eps)
    return out


def paired_criterion(first: list[dict], second: list[dict]) -> dict:
    """Two drivers' episodes of one run, in the same episode order (records with boolean `success` and
    `collision`): the criterion's verdict on first - second (`common.stats.judge`), the run as one seed, so
    its intervals span the episodes only."""
    if len(first) != len(second) or not first:
        raise ValueError(f"paired episodes need the same episodes: {len(first)} and {len(second)} given")
    diffs = {k: [[float(a[k]) - float(b[k]) for a, b in zip(first, second)]] for k in ("success", "collision")}
    return judge(diffs["success"], diffs["collision"])


def write_episodes(out: str | Path, suite: str, indices, names: list[str], runs: list[list[dict]],
                   protocol: Protocol | None = None) -> None:
    """Each driver's episodes (`run_episode`'s dicts, in `indices` order) as EPISODE_FIELDS rows; each row
    names its split, and the protocol it was driven under (test episodes: `common.protocol`)."""
    s = get_suite(suite)
    signed = protocol_fields(protocol)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as f:
        w = csv.DictWriter(f, EPISODE_FIELDS, extrasaction="ignore", restval="")
        w.writeheader()
        for name, eps in zip(names, runs):
            for i, e in zip(indices, eps):
                w.writerow({**e, "driver": name, "suite": s.name, "episode": i,
                            "seed": episode_seed(s, i, protocol), "split": split_of(i).name, **signed,
                            "hit": e["hit"] or "", "hit_bearing_deg": _blank(e["hit_bearing_deg"], 1),
                            # the ROS robot bench's episodes (services/robot/sim_robot.py) have no sightings
                            "hit_seen_ago": _blank(e.get("hit_seen_ago")),
                            "hit_seen_path_m": _blank(e.get("hit_seen_path_m"), 3),
                            "hit_memory_gap_m": _blank(e.get("hit_memory_gap_m"), 3)})


def _blank(value, digits: int | None = None):
    """An episodes file's cell: empty for None (nothing hit, never seen), else the value, rounded."""
    return "" if value is None else value if digits is None else round(value, digits)


def read_episodes(path: str | Path, driver: str | None = None) -> dict[tuple[str, int], dict]:
    """One driver's rows of a file `write_episodes` made, by (suite, episode): `driver`'s (its name, or
    the part before the name's first ':', e.g. 'reactive'), else the file's first driver's (a file of two
    drivers, `sesa eval --against ... --out`, holds both)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or not set(EPISODE_FIELDS) - set(NEWER_FIELDS) <= set(rows[0]):
        raise ConfigError(f"{path}: not an episodes file (`sesa eval --out`, a run's final_episodes.csv)")
    names = list(dict.fromkeys(r["driver"] for r in rows))
    chosen = [n for n in names if driver in (n, n.split(":", 1)[0])] if driver else names[:1]
    if len(chosen) != 1:
        raise ConfigError(f"{path}: {'no' if not chosen else 'more than one'} driver {driver!r}; "
                          f"it holds {', '.join(names)}")
    return {(r["suite"], int(r["episode"])): r for r in rows if r["driver"] == chosen[0]}


def paired_runs(first: str | Path, second: str | Path) -> dict:
    """Two episodes files (`sesa eval --out`, or two runs' final_episodes.csv: any configs, e.g. two
    frame stacks) paired on the episodes both hold: each one's figures, the success difference
    first - second with Newcombe's paired interval (`paired`), and the criterion on both outcomes
    (`criterion`, `paired_criterion`). They must share at least one suite episode.
    `FILE@DRIVER` takes that driver's rows of a file of two (`read_episodes`), else its first's."""
    a, b = (read_episodes(*_file_and_driver(p)) for p in (first, second))
    both = sorted(a.keys() & b.keys())
    if not both:
        raise ConfigError(f"{first} and {second} share no suite episode")
    if moved := [e for e in both if a[e]["seed"] != b[e]["seed"]]:  # suites defined differently when written
        raise ConfigError(f"{first} and {second}: {moved[0][0]} episode {moved[0][1]} has another seed in each")
    _same_protocol({first: a[both[0]], second: b[both[0]]})
    out = {"episodes": len(both), "suites": sorted({s for s, _ in both})}
    records = {}
    for name, path, rows in (("first", first, a), ("second", second, b)):
        records[name] = [{k: rows[e][k] == "True" for k in OUTCOMES} for e in both]
        out[name] = {"file": str(path), "driver": rows[both[0]]["driver"],
                     **{f"{k}_rate": sum(r[k] for r in records[name]) / len(both) for k in OUTCOMES}}
    out["paired"] = paired_difference(*([r["success"] for r in records[n]] for n in ("first", "second")))
    out["criterion"] = paired_criterion(records["first"], records["second"])
    return out


def pooled_runs(files: list[str | Path]) -> dict:
    """Several seeds' paired episodes files (each `sesa eval --against REFERENCE --out FILE`: its first driver
    the seed's policy, its second the reference driver) on the same episodes: each seed's figures and
    verdict, and the criterion over the seeds (`common.stats.judge`: the hierarchical bootstrap, seeds
    resampled, then the episodes they share). The files must hold the same episodes, driven under the same
    protocol, and the same reference outcomes on each episode (one reference run, paired with every seed)."""
    if len(files) < 2:
        raise ConfigError(f"--pooled needs two or more seeds' files, {len(files)} given")
    drivers, outcomes = {}, {}
    for f in files:
        with open(f, newline="") as fh:
            names = list(dict.fromkeys(r["driver"] for r in csv.DictReader(fh)))
        if len(names) != 2:
            raise ConfigError(f"{f}: {len(names)} driver(s) ({', '.join(names)}); a pooled file holds two, the "
                              "policy then the reference (`sesa eval --against ... --out`)")
        drivers[f] = [read_episodes(f, n) for n in names]
    keys = sorted(drivers[files[0]][0])
    for f, (policy, reference) in drivers.items():
        if sorted(policy) != keys or sorted(reference) != keys:
            raise ConfigError(f"{f} and {files[0]} hold other episodes: a pooled figure needs the same ones")
        for e in keys:
            if policy[e]["seed"] != drivers[files[0]][0][e]["seed"]:
                raise ConfigError(f"{f}: {e[0]} episode {e[1]} has another seed than in {files[0]}")
            if any(reference[e][k] != drivers[files[0]][1][e][k] for k in OUTCOMES):
                raise ConfigError(f"{f}: the reference's {e[0]} episode {e[1]} ended otherwise than in {files[0]}: "
                                  "not one reference run paired with every seed")
        outcomes[f] = [[{**{k: rows[e][k] == "True" for k in OUTCOMES}, "steps": int(rows[e]["steps"])} for e in keys]
                       for rows in (policy, reference)]
    _same_protocol({f: d[0][keys[0]] for f, d in drivers.items()})
    seeds = []
    for f, (policy, reference) in outcomes.items():
        seeds.append({"file": str(f), "driver": drivers[f][0][keys[0]]["driver"],
                      "policy": summarise(policy),
                      "criterion": paired_criterion(policy, reference)})
    diffs = {k: [[float(a[k]) - float(b[k]) for a, b in zip(*outcomes[f])] for f in files] for k in ("success",
                                                                                                      "collision")}
    first = drivers[files[0]]
    return {"seeds": seeds, "episodes": len(keys), "suites": sorted({s for s, _ in keys}),
            "reference": {"driver": first[1][keys[0]]["driver"], **summarise(outcomes[files[0]][1])},
            "protocol": first[0][keys[0]].get("protocol") or None,
            "protocol_commit": first[0][keys[0]].get("protocol_commit") or None,
            "criterion": judge(diffs["success"], diffs["collision"])}


def _same_protocol(first_rows: dict) -> None:
    """Files paired or pooled must have been driven under one protocol (or all under none): {file: a row}."""
    signed = {f: (r.get("protocol") or None, r.get("protocol_commit") or None) for f, r in first_rows.items()}
    if len(set(signed.values())) > 1:
        raise ConfigError("episodes driven under different protocols cannot be paired: " +
                          "; ".join(f"{f}: {p or 'none'}{f' at {c[:12]}' if c else ''}" for f, (p, c) in signed.items()))


def _file_and_driver(spec: str | Path) -> tuple[str, str | None]:
    """'FILE@DRIVER' -> (FILE, DRIVER); a path that exists as given (an '@' in a file name) is a file alone."""
    path, at, driver = str(spec).rpartition("@")
    return (path, driver) if at and driver and not Path(spec).exists() else (str(spec), None)
