"""Fine-tune ablation: resume a shipped run with changed training options, then evaluate (docs/learning.md).

Each variant fine-tunes the last full checkpoint of ``models/<robot>/run`` into ``OUT/<name>`` with its config
changes (``hypergnc train --init CKPT -o ...``) for ``--iterations`` more and runs ``hypergnc eval``
(``--seeds`` × ``--episodes``).

    python benchmarks/finetune_ablation.py run --out runs/ft --variants P0 P1 F0 F0b F1 F2 F3
    python benchmarks/finetune_ablation.py report --out docs/learning_runs/finetune_safe \
        --png docs/learning_finetune_safe.png
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NO_CHANGE: dict = {}
# name: (robot, label, config changes under env)
VARIANTS = {
    "P0": ("floating_platform", "platform, as shipped (control)", NO_CHANGE),
    "P1": ("floating_platform", "platform + docking safe U(0, 1)", {"embedding_train_ranges": ["docking:safe:0:1"]}),
    "F0": ("intball2", "Int-Ball2, table ranges (as its fine-tune trained)", {"embedding_active_low": None}),
    "F0b": ("intball2", "Int-Ball2, active dims U(0.3, high)", NO_CHANGE),
    "F1": ("intball2", "Int-Ball2, U(0.3, high) + docking safe U(0, 1)",
           {"embedding_train_ranges": ["docking:safe:0:1"]}),
    "F2": ("intball2", "Int-Ball2, table ranges + docking safe U(0, 1)",
           {"embedding_active_low": None, "embedding_train_ranges": ["docking:safe:0:1"]}),
    "F3": ("intball2", "Int-Ball2, F1 + navigation att U(0, 1)",
           {"embedding_train_ranges": ["docking:safe:0:1", "navigation_obstacles:att:0:1"]}),
    # navigation observes a random attitude goal its reward ignores (controls: P0 and F0b)
    "PD": ("floating_platform", "platform + navigation decoy goal_att",
           {"observation_decoys": ["navigation_obstacles:goal_att"]}),
    "FD": ("intball2", "Int-Ball2, U(0.3, high) + navigation decoy goal_att",
           {"observation_decoys": ["navigation_obstacles:goal_att"]}),
    "FD0": ("intball2", "Int-Ball2, table ranges + navigation decoy goal_att (control F0)",
            {"embedding_active_low": None, "observation_decoys": ["navigation_obstacles:goal_att"]}),
    # a quarter of navigation's episodes without obstacles: the empty obstacle slot of point navigation (control F0)
    "FE": ("intball2", "Int-Ball2, table ranges + obstacle-free navigation episodes 0.25 (control F0)",
           {"embedding_active_low": None, "obstacle_free_episodes": ["navigation_obstacles:0.25"]}),
}
COLUMNS = (("docking", "e_p"), ("docking", "e_o"), ("track_velocities", "e_v"), ("inspection", "sr"),
           ("navigation_obstacles", "e_p"), ("navigation_obstacles", "collided"), ("docking_obstacles", "e_p"),
           ("docking_obstacles", "e_o"), ("docking_obstacles", "collided"), ("stabilization", "e_v"),
           ("stabilization", "e_w"), ("point_navigation", "e_p"))


def run(args) -> None:
    out = Path(args.out)
    for name in args.variants:
        robot, _, changes = VARIANTS[name]
        src, dst = ROOT / "models" / robot / "run", out / name
        if dst.exists():
            shutil.rmtree(dst)
        last = sorted((src / "checkpoints").glob("model_*.pt"))[-1]
        sets = [f"env.{k}={'null' if v is None else '[' + ', '.join(v) + ']' if isinstance(v, list) else v}"
                for k, v in changes.items()]
        subprocess.run(["hypergnc", "train", "--init", str(last), "--run-dir", str(dst), "--iterations",
                        str(int(last.stem.split("_")[1]) + args.iterations), *(a for o in sets for a in ("-o", o))],
                       check=True)
        ckpt = sorted((dst / "checkpoints").glob("model_*.pt"))[-1]
        subprocess.run(["hypergnc", "eval", str(ckpt), "--seeds", str(args.seeds), "--episodes",
                        str(args.episodes), "--json", str(dst / "eval.json")], check=True)


def report(args) -> None:
    out = Path(args.out)
    names = [n for n in VARIANTS if (out / n / "eval.json").exists()]
    evals = {n: json.loads((out / n / "eval.json").read_text()) for n in names}
    print("| variant | " + " | ".join(f"{t} {m}" for t, m in COLUMNS) + " |")
    print("|---|" + "---|" * len(COLUMNS))
    for n in names:
        cells = [f"{evals[n][t][m]:.3g}" if t in evals[n] else "–" for t, m in COLUMNS]
        print(f"| {n}: {VARIANTS[n][1]} | " + " | ".join(cells) + " |")
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        shown = [("docking_obstacles", "e_p"), ("docking_obstacles", "collided"), ("stabilization", "e_w"),
                 ("inspection", "sr"), ("navigation_obstacles", "e_p")]
        fig, axes = plt.subplots(1, len(shown), figsize=(4 * len(shown), 4))
        for ax, (t, m) in zip(axes, shown):
            vals = [evals[n][t][m] for n in names]
            ax.bar(range(len(names)), vals, color=["#888" if VARIANTS[n][0] == "floating_platform" else "#37c"
                                                    for n in names])
            ax.set_xticks(range(len(names)), names)
            ax.set_title(f"{t}\n{m}", fontsize=9)
            if m in ("e_p", "e_w"):
                ax.set_yscale("log")
        fig.suptitle("fine-tunes from the shipped runs, 150 iterations (grey: platform, blue: Int-Ball2)")
        fig.tight_layout()
        fig.savefig(args.png, dpi=90)
        print(f"wrote {args.png}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="fine-tune and evaluate the variants")
    r.add_argument("--out", required=True)
    r.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    r.add_argument("--iterations", type=int, default=150)
    r.add_argument("--seeds", type=int, default=1)
    r.add_argument("--episodes", type=int, default=64)
    p = sub.add_parser("report", help="markdown table (and a PNG) of the variants' evaluations")
    p.add_argument("--out", required=True)
    p.add_argument("--png")
    args = ap.parse_args()
    (run if args.cmd == "run" else report)(args)


if __name__ == "__main__":
    main()
