"""Learning curves in the style of the paper: Fig. 4 (mean training reward per 10 episodes)
and Fig. 5 (test reward every 5,000 steps), plus evaluation success rate; PNG beside the CSV."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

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
