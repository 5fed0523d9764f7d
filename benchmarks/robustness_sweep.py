"""Floating Platform robustness sweep (the paper's robustness figure): relative error against CoM offset, mass
offset, external wrench (force and torque) and all three at once, levels 0.05-0.4, against the same policy on the
nominal robot (relative error 1.0 = nominal).

    python benchmarks/robustness_sweep.py [CHECKPOINT] [--episodes 32] [--out docs]

Per level: docking e_p, navigation-with-obstacles e_p, track-velocities e_v and inspection e_o, each divided by
its nominal value; the figure shows each task and their mean. Writes robustness.json and robustness_fp.png.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TASK_METRIC = {"docking": "e_p", "navigation_obstacles": "e_p", "track_velocities": "e_v", "inspection": "e_o"}
LEVELS = (0.05, 0.1, 0.2, 0.3, 0.4)
CATEGORIES = {"CoM offset": ("com_offset",), "mass offset": ("mass_offset",), "wrench": ("force", "torque"),
              "all": ("com_offset", "mass_offset", "force", "torque")}


def main() -> None:
    from hypergnc.sim import RandomizationCfg
    from hypergnc.train.evaluate import evaluate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", nargs="?", default=str(ROOT / "models/floating_platform/checkpoint.pt"))
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "docs"))
    args = ap.parse_args()
    tasks = tuple(TASK_METRIC)

    def run(dr):
        r = evaluate(args.checkpoint, seeds=args.seeds, episodes=args.episodes, tasks=tasks, randomization=dr)
        return {t: r["results"][t][m] for t, m in TASK_METRIC.items()}

    nominal = run(RandomizationCfg())
    print("nominal", nominal)
    out = {"checkpoint": args.checkpoint, "episodes": args.episodes, "seeds": args.seeds, "nominal": nominal,
           "levels": list(LEVELS), "metric": TASK_METRIC, "relative_error": {}}
    for cat, fields in CATEGORIES.items():
        rows = []
        for level in LEVELS:
            dr = RandomizationCfg(**{f: level for f in fields})
            m = run(dr)
            rel = {t: m[t] / max(nominal[t], 1e-9) for t in tasks}
            rel["mean"] = sum(rel[t] for t in tasks) / len(tasks)
            rows.append({"level": level, "metrics": m, "relative": rel})
            print(cat, level, {k: round(v, 3) for k, v in rel.items()})
        out["relative_error"][cat] = rows
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "robustness.json").write_text(json.dumps(out, indent=2) + "\n")
    plot(out, outdir / "robustness_fp.png")
    print(f"wrote {outdir / 'robustness.json'} and {outdir / 'robustness_fp.png'}")


def plot(out: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = list(out["relative_error"])
    fig, axes = plt.subplots(1, len(cats), figsize=(4 * len(cats), 3.6), sharey=True)
    for ax, cat in zip(axes, cats):
        rows = out["relative_error"][cat]
        x = [r["level"] for r in rows]
        for t in out["metric"]:
            ax.plot(x, [r["relative"][t] for r in rows], marker=".", lw=1, alpha=0.7, label=t.replace("_", " "))
        ax.plot(x, [r["relative"]["mean"] for r in rows], "k-o", lw=2, label="mean")
        ax.axhline(1.0, color="grey", ls="--", lw=1)
        ax.set_title(cat)
        ax.set_xlabel("perturbation (kg / m / N, N·m)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("relative error (1 = nominal)")
    axes[-1].legend(fontsize=8, loc="upper left")
    fig.suptitle("Floating Platform robustness (shipped hypergnc policy, torch simulator)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
