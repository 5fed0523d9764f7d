"""Learning ablations: short runs at equal budget and seed, one change at a time, then a table and a curves PNG.

    python benchmarks/learning_ablations.py run --out runs/ablations --iterations 100 --num-envs 2048
    python benchmarks/learning_ablations.py report --out runs/ablations --png docs/learning_curves.png
    python benchmarks/learning_ablations.py run --out runs/parity --iterations 200 --variants P0_fp32 P1_bf16 P2_fp32_s1

``run`` trains every variant that has no finished checkpoint yet (resumable: a stopped variant continues) and
evaluates it (``hypergnc eval``, 1 seed x 32 episodes, all seven tasks); ``report`` prints the markdown table of
docs/learning.md and draws the per-task return curves from the TensorBoard logs.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

# name -> (description, overrides). A0 is the reference every other row changes one thing of.
VARIANTS = {
    "A0_batch": ("batch advantage normalization (rsl_rl's)", ["-o", "ppo.advantage_normalization=batch"]),
    "A1_task": ("per-task advantage normalization", []),
    # precision parity (the training-speed work): the same run in fp32 and bf16, and a second fp32 seed for the noise
    "P0_fp32": ("fp32, seed 0", ["-o", "precision=fp32"]),
    "P1_bf16": ("bf16, seed 0", ["-o", "precision=bf16"]),
    "P2_fp32_s1": ("fp32, seed 1 (seed noise)", ["-o", "precision=fp32", "--seed", "1"]),
    # zero-shot composition (priority rewards), two seeds each:
    #   python benchmarks/learning_ablations.py run --robot floating_platform --out runs/zeroshot --iterations 200 \
    #       --variants Z0_base Z1_prio Z2_prio_wide Z3_prio_mid Z0_base_s1 Z1_prio_s1 Z2_prio_wide_s1 Z3_prio_mid_s1
    "Z0_base": ("A1 (today's defaults), seed 0", []),
    "Z1_prio": ("A1 + priority rewards, seed 0", ["-o", "env.augment.priority_rewards=true"]),
    "Z2_prio_wide": ("A1 + priority rewards + active dims U(0.3, high), seed 0",
                     ["-o", "env.augment.priority_rewards=true", "-o", "env.augment.embedding_active_low=0.3"]),
    "Z3_prio_mid": ("A1 + priority rewards + active dims U(0.6, high), seed 0",
                    ["-o", "env.augment.priority_rewards=true", "-o", "env.augment.embedding_active_low=0.6"]),
    "Z0_base_s1": ("A1 (today's defaults), seed 1", ["--seed", "1"]),
    "Z1_prio_s1": ("A1 + priority rewards, seed 1", ["-o", "env.augment.priority_rewards=true", "--seed", "1"]),
    "Z2_prio_wide_s1": ("A1 + priority rewards + active dims U(0.3, high), seed 1",
                        ["-o", "env.augment.priority_rewards=true", "-o", "env.augment.embedding_active_low=0.3",
                         "--seed", "1"]),
    "Z3_prio_mid_s1": ("A1 + priority rewards + active dims U(0.6, high), seed 1",
                       ["-o", "env.augment.priority_rewards=true", "-o", "env.augment.embedding_active_low=0.6",
                        "--seed", "1"]),
}
METRICS = [("docking", "e_p"), ("docking", "e_o"), ("track_velocities", "e_v"), ("track_velocities", "e_w"),
           ("inspection", "sr"), ("navigation_obstacles", "e_p"), ("navigation_obstacles", "collided"),
           ("docking_obstacles", "e_p"), ("stabilization", "e_v"), ("stabilization", "e_w"),
           ("point_navigation", "e_p")]
TASKS = ("docking", "track_velocities", "inspection", "navigation_obstacles")


def run(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in args.variants or VARIANTS:
        _, overrides = VARIANTS[name]
        run_dir = out / name
        final = run_dir / "checkpoints" / f"model_{args.iterations:06d}.pt"
        if not final.exists():
            cmd = ["hypergnc", "train", "--robot", args.robot, "--num-envs", str(args.num_envs), "--iterations",
                   str(args.iterations), "--seed", str(args.seed), "--run-dir", str(run_dir), *overrides]
            if (run_dir / "checkpoints").exists():
                cmd.append("--resume")
            print(" ".join(cmd), flush=True)
            subprocess.run(cmd, check=True)
        eval_json = out / f"{name}_eval.json"
        if not eval_json.exists():
            subprocess.run(["hypergnc", "eval", str(final), "--seeds", "1", "--episodes", "32", "--json",
                            str(eval_json)], check=True)


def _scalars(run_dir: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run_dir / "tensorboard"), size_guidance={"scalars": 0})
    ea.Reload()
    return {t: [(e.step, e.value) for e in ea.Scalars(t)] for t in ea.Tags()["scalars"]}


def report(args) -> None:
    out = Path(args.out)
    names = [n for n in VARIANTS if (out / f"{n}_eval.json").exists()]
    head = "| variant | " + " | ".join(f"{t}.{m}" for t, m in METRICS) + " |"
    print(head)
    print("|" + "---|" * (len(METRICS) + 1))
    for n in names:
        ev = json.loads((out / f"{n}_eval.json").read_text())
        cells = []
        for t, m in METRICS:
            v = ev.get(t, {}).get(m)
            cells.append("—" if v is None else (f"{v:.1f}" if m == "sr" else f"{v:.3f}"))
        print(f"| {n}: {VARIANTS[n][0]} | " + " | ".join(cells) + " |")
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(TASKS) + 1, figsize=(4 * (len(TASKS) + 1), 3.2))
        for n in names:
            s = _scalars(out / n)
            for ax, task in zip(axes, TASKS):
                xs = s.get(f"return/{task}", [])
                ax.plot([x for x, _ in xs], [y for _, y in xs], label=n)
                ax.set_title(f"return: {task}")
                ax.set_xlabel("iteration")
            lr = s.get("Loss/learning_rate") or s.get("train/learning_rate", [])  # rsl_rl's tag, or the earlier one
            axes[-1].plot([x for x, _ in lr], [y for _, y in lr], label=n)
            axes[-1].set_yscale("log")
            axes[-1].set_title("adaptive learning rate")
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.png, dpi=110)
        print(f"wrote {args.png}")
    if args.metrics_png:
        _metrics_png(out, names, args.metrics_png)


# The training metric of each task (stochastic actions, the training embedding draws), smoothed: unlike the returns,
# comparable between variants whose rewards differ (priority rewards scale them).
TRAIN_METRICS = [("docking", "e_p", True), ("track_velocities", "e_v", True), ("inspection", "sr", False),
                 ("navigation_obstacles", "e_p", True)]


def _metrics_png(out: Path, names: list[str], png: str, window: int = 9) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(TRAIN_METRICS), figsize=(4.2 * len(TRAIN_METRICS), 3.4))
    bases = list(dict.fromkeys(n.removesuffix("_s1") for n in names))  # a variant's seeds share a colour
    for n in names:
        s = _scalars(out / n)
        style = "--" if n.endswith("_s1") else "-"
        colour = f"C{bases.index(n.removesuffix('_s1')) % 10}"
        for ax, (task, metric, log) in zip(axes, TRAIN_METRICS):
            xs = s.get(f"episode/{task}/{metric}", [])
            if len(xs) < window:
                continue
            y = np.convolve([v for _, v in xs], np.ones(window) / window, mode="valid")
            ax.plot([x for x, _ in xs][window - 1:], y, style, color=colour, label=n)
            ax.set_title(f"training {task} {metric}")
            ax.set_xlabel("iteration")
            if log:
                ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    print(f"wrote {png}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train and evaluate the variants that are not done yet")
    r.add_argument("--out", required=True)
    r.add_argument("--robot", default="intball2")
    r.add_argument("--iterations", type=int, default=100)
    r.add_argument("--num-envs", type=int, default=2048)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--variants", nargs="*", choices=list(VARIANTS))
    p = sub.add_parser("report", help="markdown table and curves from finished variants")
    p.add_argument("--out", required=True)
    p.add_argument("--png", help="per-task return curves and the learning rate")
    p.add_argument("--metrics-png", help="per-task training metrics (comparable across reward changes)")
    args = ap.parse_args(argv)
    run(args) if args.cmd == "run" else report(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
