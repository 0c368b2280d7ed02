"""Learning curves in the style of the paper: Fig. 4 (mean training reward per 10 episodes)
and Fig. 5 (test reward every 5,000 steps), plus evaluation success rate; PNG beside the CSV."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in r.items() if k != "actor"} for r in csv.DictReader(f)]


def plot_run(run_dir: str | Path) -> list[Path]:
    run_dir = Path(run_dir)
    out = []
    episodes = sorted((r for p in (run_dir / "episodes").glob("*.csv") for r in _rows(p)),
                      key=lambda r: r["wall_s"])
    if episodes:
        means = [sum(r["return"] for r in episodes[i:i + 10]) / len(episodes[i:i + 10])
                 for i in range(0, len(episodes), 10)]
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot([10 * (i + 1) for i in range(len(means))], means)
        ax.set(xlabel="training episodes", ylabel="mean reward per 10 episodes", title="Training (cf. paper Fig. 4)")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        out.append(run_dir / "train_curve.png")
        fig.savefig(out[-1], dpi=110)
        plt.close(fig)
    if (run_dir / "eval.csv").exists():
        ev = _rows(run_dir / "eval.csv")
        steps = [r["env_steps"] for r in ev]
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5))
        a1.plot(steps, [r["mean_return"] for r in ev], marker="o")
        a1.set(xlabel="env steps", ylabel="test reward (mean of episodes)", title="Test (cf. paper Fig. 5)")
        a2.plot(steps, [r["success_rate"] for r in ev], marker="o", color="tab:green")
        a2.set(xlabel="env steps", ylabel="success rate", ylim=(-0.05, 1.05), title="Evaluation success")
        for a in (a1, a2):
            a.grid(alpha=0.3)
        fig.tight_layout()
        out.append(run_dir / "eval_curve.png")
        fig.savefig(out[-1], dpi=110)
        plt.close(fig)
    return out


def _variant(run_dir: Path) -> str:
    """What a run compares: its learner variant and the depth the policy saw."""
    import yaml

    cfg = yaml.safe_load((run_dir / "config.yaml").read_text()) if (run_dir / "config.yaml").exists() else {}
    return f"{cfg.get('learner', {}).get('variant', '?')}, {cfg.get('sim', {}).get('depth_source', '?')} depth"


def _summary(ev: list[dict], goal: float) -> dict:
    first = next((r for r in ev if r["success_rate"] >= goal), None)
    last = ev[-5:]
    return {"evaluations": len(ev), "env_steps_to_goal": first and int(first["env_steps"]),
            "minutes_to_goal": first and round(first["wall_s"] / 60, 1),
            "best_success": max(r["success_rate"] for r in ev),
            "last5_success": round(sum(r["success_rate"] for r in last) / len(last), 3),
            "last_env_steps": int(ev[-1]["env_steps"])}


def _group_row(variant: str, summaries: list[dict]) -> dict:
    """One variant over its runs (seeds): how many reached the goal, and success means with their spread."""
    minutes = [s["minutes_to_goal"] for s in summaries]
    last5 = np.array([s["last5_success"] for s in summaries])
    return {"variant": variant, "runs": len(summaries), "reached_goal": sum(m is not None for m in minutes),
            # each run's, in the order given ("-": never reached): a median would hide the runs that did not
            "minutes_to_goal": " ".join("-" if m is None else str(m) for m in minutes),
            "mean_best_success": round(float(np.mean([s["best_success"] for s in summaries])), 3),
            "mean_last5_success": round(float(last5.mean()), 3),
            "min_last5_success": float(last5.min()), "max_last5_success": float(last5.max())}


def compare_runs(run_dirs: list[str | Path], out: str | Path, goal: float = 0.8, by_variant: bool = False) -> dict:
    """Evaluation curves of several runs on one figure (`out`.png) and one row per run (`out`.csv):
    env steps and minutes to the first evaluation with success >= `goal`, best and last-5 success.

    `by_variant`: runs of the same variant and depth source (e.g. seeds) become one curve, their
    mean on a common env-step grid with the min-max band, and one CSV row per variant.
    """
    if not 0.0 < goal <= 1.0:
        raise ValueError(f"--goal {goal}: a success rate in (0, 1]")
    out = Path(out)
    runs = []
    for d in map(Path, run_dirs):  # every run read and checked before anything is drawn or written
        if not (d / "eval.csv").exists():
            raise FileNotFoundError(f"{d}: no eval.csv (is it a run directory?)")
        if not (ev := _rows(d / "eval.csv")):
            raise ValueError(f"{d / 'eval.csv'}: no evaluations")
        runs.append((d.name, _variant(d), ev))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    rows = []
    if by_variant:
        groups: dict[str, list[list[dict]]] = {}
        for _, variant, ev in runs:
            groups.setdefault(variant, []).append(ev)
        for variant, evs in groups.items():
            # the steps every run of the group reached: past the shortest run a mean would mix fewer seeds
            grid = np.linspace(max(ev[0]["env_steps"] for ev in evs), min(ev[-1]["env_steps"] for ev in evs), 60)
            label = f"{variant} ({len(evs)} runs)"
            for ax, key in ((a1, "mean_return"), (a2, "success_rate")):
                ys = np.array([np.interp(grid, [r["env_steps"] for r in ev], [r[key] for r in ev]) for ev in evs])
                line, = ax.plot(grid, ys.mean(0), label=label)
                ax.fill_between(grid, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.15, lw=0)
            rows.append(_group_row(variant, [_summary(ev, goal) for ev in evs]))
    else:
        for name, variant, ev in runs:
            label = f"{name} ({variant})"
            for ax, key in ((a1, "mean_return"), (a2, "success_rate")):
                ax.plot([r["env_steps"] for r in ev], [r[key] for r in ev], marker="o", ms=3, label=label)
            rows.append({"run": label, **_summary(ev, goal)})
    a1.set(xlabel="env steps", ylabel="test reward (mean of episodes)", title="Test reward")
    a2.set(xlabel="env steps", ylabel="success rate", ylim=(-0.05, 1.05), title="Evaluation success")
    a2.axhline(goal, color="grey", ls=":", lw=1)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a2.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out.with_suffix(".png"), dpi=110)
    plt.close(fig)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return {"png": str(out.with_suffix(".png")), "csv": str(out.with_suffix(".csv")), "runs": rows}
