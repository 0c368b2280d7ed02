"""The default preset's recipe against the reactive controller over every seed put through the critic-choice
procedure: K chosen by choose.sh on the rotation half, then 800 `standard` episodes with that K, paired with the
controller's 800 on the same episodes (driven on the same kind of CPU). Each seed's paired difference
(`sesa eval --paired`, Newcombe's interval) and the mean over seeds with rliable's bootstrap over episodes and
seeds (`services.plots.paired_mean`). Run from the repository root:
    .venv/bin/python docs/studies/critic-choice/recipe.py    (writes docs/studies/critic-choice/recipe.json)
"""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from services.actor.evaluate_checkpoint import paired_runs  # noqa: E402
from services.actor.evaluator import read_episodes  # noqa: E402
from services.plots import paired_mean  # noqa: E402

HERE = Path("docs/studies/critic-choice")
CONTROLLER = "docs/studies/default/shipped-fp32-avx512/standard800-reactive.csv"
SEEDS = ("winning-bar1-s1", "winning-bar1-s2", "winning-bar1-s3")  # the default preset's own runs


def main() -> None:
    ref = read_episodes(CONTROLLER)
    rows, diffs = [], []
    for name in SEEDS:
        chosen = HERE / name / "chosen.txt"
        if not chosen.exists():
            print(f"{name}: not through the procedure yet, left out")
            continue
        k = int(chosen.read_text().split("K=")[1])
        episodes = HERE / name / f"standard800-c{k}.csv"
        p = paired_runs(episodes, CONTROLLER)
        mine = read_episodes(str(episodes))
        if p["episodes"] != 800:
            raise SystemExit(f"{episodes}: {p['episodes']} episodes paired with the controller's, not 800")
        both = sorted(mine.keys() & ref.keys())
        diffs.append([(mine[e]["success"] == "True") - (ref[e]["success"] == "True") for e in both])
        rows.append({"seed": name, "critic_choice": k, "success_rate": p["first"]["success_rate"],
                     "collision_rate": p["first"]["collision_rate"], "timeout_rate": p["first"]["timeout_rate"],
                     "paired": p["paired"]})
    out = {"controller": {k: v for k, v in p["second"].items() if k != "file"} | {"file": CONTROLLER},
           "seeds": rows, "mean_difference": paired_mean(np.array(diffs))}
    (HERE / "recipe.json").write_text(json.dumps(out, indent=1) + "\n")
    for r in rows:
        d = r["paired"]
        print(f"| {r['seed']} | {r['critic_choice']} | {r['success_rate']:.3%} | {r['collision_rate']:.3%} | "
              f"{r['timeout_rate']:.3%} | {100 * d['diff']:+.3f} [{100 * d['lo']:+.2f}, {100 * d['hi']:+.2f}] |")
    m = out["mean_difference"]
    print(f"mean over {m['runs']} seeds x {m['episodes']} episodes: {100 * m['point']:+.3f} "
          f"[{100 * m['lo']:+.2f}, {100 * m['hi']:+.2f}]")


if __name__ == "__main__":
    main()
