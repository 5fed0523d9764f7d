"""The paper's comparison at equal budget and several seeds: train every method, evaluate it, write the summary.

    python benchmarks/baselines.py run --robot floating_platform --budget 20e6 --seeds 0 1 --out runs/baselines
    python benchmarks/baselines.py report --out runs/baselines --docs docs/baselines

``run`` trains each (method, seed) that has no final checkpoint yet — a stopped run continues with ``--resume``, so
the command can be repeated until everything is done — and evaluates it with the paper's protocol (``hypergnc eval``,
5 seeds x 128 episodes, the four training tasks and the three zero-shot tasks). Runs go seed-major (every method of
seed 0, then seed 1, ...), so a cut-short session leaves whole seeds.

``report`` writes ``summary.json`` (mean over training seeds of each method's eval means, ``_std`` the std over
training seeds; ``train_loop_s`` the median iteration time x iterations, ``wall_s`` the whole process with
compilation and checkpoints), ``curves.png`` (each task's metric over the training episodes: mean and min-max band
over seeds), and prints the markdown table of docs/results.md.

Every method gets the same environment, PPO settings, network sizes, budget and seeds. The one method-specific
setting is the learning option chosen for hypergnc (docs/learning.md, "priority rewards"): it weights reward terms by
the sampled embedding, which only a policy that observes the embedding can act on, so it applies to hypergnc (and the
``hypergnc_noprio`` row measures hypergnc without it) and not to the task-id baselines.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time
from pathlib import Path

PRIORITY = ["-o", "env.augment.priority_rewards=true", "-o", "env.augment.embedding_active_low=0.3"]
# row name -> (--method, extra overrides, description)
METHODS = {
    "hypergnc": ("hypergnc", PRIORITY, "hypernetwork actor, embedding-conditioned; priority rewards"),
    "mtrl": ("mtrl", [], "one MLP actor-critic, task observations only"),
    "mtrl_taskid": ("mtrl_taskid", [], "MLP actor-critic + one-hot task id"),
    "pcgrad": ("pcgrad", [], "MLP + task id, PCGrad projected per-task gradients"),
    "multicritic": ("multicritic", [], "MLP actor + task id, one critic head per task"),
    "hypergnc_noprio": ("hypergnc", [], "hypergnc without priority rewards (ablation row)"),
}
CORE = ("hypergnc", "mtrl", "mtrl_taskid", "pcgrad", "multicritic")
TASKS = ("docking", "track_velocities", "inspection", "navigation_obstacles")
KEYS = ("docking.e_p", "docking.e_o", "track_velocities.e_v", "track_velocities.e_w", "inspection.e_o",
        "inspection.sr", "navigation_obstacles.e_p", "docking_obstacles.e_p", "stabilization.e_v",
        "point_navigation.e_p")
EXTRA_KEYS = ("navigation_obstacles.collided", "docking_obstacles.collided", "stabilization.e_w",
              "track_velocities.e_v_norm", "track_velocities.e_w_norm", "docking_obstacles.e_o")
# "higher is better" keys; every other metric is an error (lower is better)
HIGHER = {"inspection.sr"}
STEPS_PER_ENV = 16


def iterations_for(budget: float, num_envs: int) -> int:
    return max(1, math.ceil(budget / (num_envs * STEPS_PER_ENV)))


def run(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    iters = iterations_for(args.budget, args.num_envs)
    meta = {"robot": args.robot, "num_envs": args.num_envs, "iterations": iters,
            "budget_env_steps": iters * args.num_envs * STEPS_PER_ENV}
    meta_path = out / "meta.json"
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        if {k: old.get(k) for k in meta} != meta:
            sys.exit(f"error: {out} holds runs with {old}, not {meta}; use another --out")
    meta_path.write_text(json.dumps(meta, indent=1))
    for seed in args.seeds:
        for name in args.methods:
            method, overrides, _ = METHODS[name]
            run_dir = out / f"{name}_s{seed}"
            final = run_dir / "checkpoints" / f"model_{iters:06d}.pt"
            eval_json = out / f"{name}_s{seed}_eval.json"
            if eval_json.exists():  # done (its checkpoints need not be kept: the eval and the logs are)
                continue
            if not final.exists():
                cmd = ["hypergnc", "train", "--robot", args.robot, "--method", method, "--num-envs",
                       str(args.num_envs), "--iterations", str(iters), "--seed", str(seed), "--run-dir",
                       str(run_dir), *overrides]
                if (run_dir / "checkpoints").exists() and any((run_dir / "checkpoints").glob("model_*.pt")):
                    cmd = ["hypergnc", "train", "--run-dir", str(run_dir), "--resume", "--iterations", str(iters)]
                print(time.strftime("%H:%M:%S"), " ".join(cmd), flush=True)
                t0 = time.time()
                subprocess.run(cmd, check=True)
                _add_wall(run_dir, time.time() - t0)
            if not eval_json.exists():
                cmd = ["hypergnc", "eval", str(final), "--seeds", str(args.eval_seeds), "--episodes",
                       str(args.episodes), "--json", str(eval_json)]
                print(time.strftime("%H:%M:%S"), " ".join(cmd), flush=True)
                subprocess.run(cmd, check=True)


def _add_wall(run_dir: Path, seconds: float) -> None:
    path = run_dir / "wall_s.json"
    done = json.loads(path.read_text())["process_s"] if path.exists() else 0.0
    path.write_text(json.dumps({"process_s": done + seconds}))


def _scalars(run_dir: Path, prefix: tuple[str, ...]) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run_dir / "tensorboard"), size_guidance={"scalars": 0})
    ea.Reload()
    out = {}
    for t in ea.Tags()["scalars"]:
        if t.startswith(prefix):
            last = {}
            for e in ea.Scalars(t):  # a resumed run may repeat steps: keep the last value per step
                last[e.step] = e.value
            out[t] = sorted(last.items())
    return out


def _parameters(run_dir: Path, iterations: int) -> dict:
    """Trainable parameters of the actor and the critic (the paper counts both; normalizer statistics excluded), from
    the run's final checkpoint; kept in the run's ``parameters.json`` so the report runs without the checkpoints."""
    kept = run_dir / "parameters.json"
    if kept.exists():
        return json.loads(kept.read_text())
    ckpt = run_dir / "checkpoints" / f"model_{iterations:06d}.pt"
    if not ckpt.exists():
        raise SystemExit(f"{run_dir}: neither parameters.json nor the final checkpoint {ckpt.name} to count from")
    import torch

    alg = torch.load(ckpt, map_location="cpu", weights_only=False)["alg"]
    count = {}
    for part in ("actor", "critic"):
        sd = alg[f"{part}_state_dict"]
        multi = any(k.startswith("critics.") for k in sd)  # the multi-critic's heads; its base mlp is unused
        count[part] = int(sum(v.numel() for k, v in sd.items()
                              if "normalizer" not in k and not (multi and k.startswith("mlp."))))
    count["total"] = count["actor"] + count["critic"]
    kept.write_text(json.dumps(count) + "\n")
    return count


def _get(ev: dict, key: str):
    task, metric = key.split(".")
    v = ev.get(task, {}).get(metric)
    return None if v is None else float(v)


def report(args) -> None:
    out, docs = Path(args.out), Path(args.docs)
    meta = json.loads((out / "meta.json").read_text())
    docs.mkdir(parents=True, exist_ok=True)
    summary = {"robot": meta["robot"], "budget_env_steps": meta["budget_env_steps"], "num_envs": meta["num_envs"],
               "iterations": meta["iterations"], "seeds": [], "eval": "5 seeds x 128 episodes per training seed",
               "methods": {}}
    seeds_all: set[int] = set()
    per_method_runs = {}
    for name in METHODS:
        runs = sorted(p for p in out.glob(f"{name}_s*_eval.json") if p.name[len(name) + 2:-10].isdigit())
        if not runs:
            continue
        seeds = [int(p.name[len(name) + 2:-10]) for p in runs]
        evals = [json.loads(p.read_text()) for p in runs]
        row: dict = {"seeds": seeds, "description": METHODS[name][2]}
        for key in KEYS + EXTRA_KEYS:
            vals = [v for v in (_get(e, key) for e in evals) if v is not None]
            if vals:
                row[key] = statistics.fmean(vals)
                row[f"{key}_std"] = statistics.pstdev(vals) if len(vals) > 1 else 0.0
                row[f"{key}_per_seed"] = vals
        walls, train_s = [], []
        for s in seeds:
            rd = out / f"{name}_s{s}"
            w = rd / "wall_s.json"
            if w.exists():
                walls.append(json.loads(w.read_text())["process_s"])
            # the rsl_rl tag names, or those runs of earlier versions wrote
            sc = _scalars(rd, ("Perf/collection_time", "Perf/learning_time", "perf/rollout_s", "perf/update_s"))
            rollout = sc.get("Perf/collection_time") or sc.get("perf/rollout_s", [])
            update = sc.get("Perf/learning_time") or sc.get("perf/update_s", [])
            per_it = [a + b for (_, a), (_, b) in zip(rollout, update)]
            # median iteration time x iterations: robust to other work on the machine during a few iterations
            train_s.append(statistics.median(per_it) * meta["iterations"] if per_it else float("nan"))
        row["wall_s"] = statistics.fmean(walls) if walls else None
        row["train_loop_s"] = statistics.fmean(train_s)
        row["parameters"] = _parameters(out / f"{name}_s{seeds[0]}", meta["iterations"])
        summary["methods"][name] = row
        per_method_runs[name] = seeds
        if name in CORE:
            seeds_all.update(seeds)
    summary["seeds"] = sorted(seeds_all)
    # the paper's claim, counted: hypergnc beats mtrl on how many trained / zero-shot metrics (means over seeds)
    m = summary["methods"]
    if "hypergnc" in m and "mtrl" in m:
        common = sorted(set(m["hypergnc"]["seeds"]) & set(m["mtrl"]["seeds"]))  # compare on the same seeds only

        def mean_on(row, key):
            vals = dict(zip(row["seeds"], row.get(f"{key}_per_seed", [])))
            picked = [vals[s] for s in common if s in vals]
            return statistics.fmean(picked) if picked else None

        def wins(keys):
            out = []
            for k in keys:
                a, b = mean_on(m["hypergnc"], k), mean_on(m["mtrl"], k)
                if a is not None and b is not None and ((a > b) if k in HIGHER else (a < b)):
                    out.append(k)
            return out

        summary["hypergnc_vs_mtrl"] = {"seeds": common, "trained_wins": wins(KEYS[:7]), "trained_of": 7,
                                       "zero_shot_wins": wins(KEYS[7:]), "zero_shot_of": 3}
    (docs / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"wrote {docs / 'summary.json'}")
    _table(summary)
    _curves(out, per_method_runs, docs / "curves.png")


def _fmt(row: dict, key: str) -> str:
    if key not in row:
        return "–"
    v, s = row[key], row[f"{key}_std"]
    return f"{v:.1f} ± {s:.1f}" if key == "inspection.sr" else f"{v:.3f} ± {s:.3f}"


def _table(summary: dict) -> None:
    print("| method | " + " | ".join(KEYS) + " | train loop s | parameters |")
    print("|" + "---|" * (len(KEYS) + 3))
    for name, row in summary["methods"].items():
        cells = [_fmt(row, k) for k in KEYS]
        print(f"| {name} | " + " | ".join(cells) + f" | {row['train_loop_s']:.0f} | {row['parameters']['total']:,} |")
    if "hypergnc_vs_mtrl" in summary:
        c = summary["hypergnc_vs_mtrl"]
        print(f"\nhypergnc beats mtrl on {len(c['trained_wins'])}/{c['trained_of']} trained-task metrics "
              f"({', '.join(c['trained_wins'])}) and {len(c['zero_shot_wins'])}/{c['zero_shot_of']} zero-shot "
              f"({', '.join(c['zero_shot_wins'])})")


CURVES = (("docking", "e_p", "final position error [m]"), ("track_velocities", "e_v", "velocity error [m/s]"),
          ("inspection", "sr", "success [%]"), ("navigation_obstacles", "e_p", "final position error [m]"))


def _curves(out: Path, runs: dict, png: Path) -> None:
    """Per-task metric of the training episodes (stochastic actions, the training embeddings and curriculum) over
    iterations: mean and min-max band over seeds. Metrics, not returns: hypergnc's returns are priority-weighted
    and do not compare in scale with the baselines'."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(CURVES), figsize=(4.4 * len(CURVES), 3.4))
    for name, seeds in runs.items():
        per_task = {t: [] for t, _, _ in CURVES}
        for s in seeds:
            sc = _scalars(out / f"{name}_s{s}", ("episode/",))
            for t, metric, _ in CURVES:
                if f"episode/{t}/{metric}" in sc:
                    per_task[t].append(dict(sc[f"episode/{t}/{metric}"]))
        for ax, (t, metric, label) in zip(axes, CURVES):
            curves = per_task[t]
            if not curves:
                continue
            steps = sorted(set.intersection(*(set(c) for c in curves)))
            ys = np.array([[c[x] for x in steps] for c in curves])  # sr is logged in percent
            line, = ax.plot(steps, ys.mean(0), label=f"{name} ({len(curves)} seeds)", lw=1.1)
            ax.fill_between(steps, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.2)
            ax.set_title(f"{t.replace('_', ' ')}: {metric} (training episodes)", fontsize=9)
            ax.set_ylabel(label, fontsize=8)
            ax.set_xlabel("iteration")
            if metric != "sr":
                ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train and evaluate every (method, seed) not done yet (resumable)")
    r.add_argument("--out", required=True, help="folder of the runs (one per method and seed)")
    r.add_argument("--robot", default="floating_platform", choices=("floating_platform", "intball2"))
    r.add_argument("--budget", type=float, default=20e6, help="env steps per run (rounded up to whole iterations)")
    r.add_argument("--num-envs", type=int, default=4096)
    r.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    r.add_argument("--methods", nargs="+", default=list(CORE), choices=list(METHODS))
    r.add_argument("--eval-seeds", type=int, default=5)
    r.add_argument("--episodes", type=int, default=128)
    p = sub.add_parser("report", help="summary.json, curves.png and the markdown tables from finished runs")
    p.add_argument("--out", required=True)
    p.add_argument("--docs", default="docs/baselines")
    args = ap.parse_args(argv)
    if args.cmd == "run" and args.budget <= 0:
        ap.error(f"--budget must be > 0 env steps, got {args.budget}")
    run(args) if args.cmd == "run" else report(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
