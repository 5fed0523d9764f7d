"""``hypergnc eval``: the paper's evaluation protocol on a checkpoint.

For every training task and every zero-shot task: ``seeds`` × ``episodes`` episodes (paper: 5 × 128) from random
initial conditions, deterministic actions (Beta mean; Gaussian mean clipped), embeddings drawn per episode from the
paper's table (a zero-shot task gets its new embedding, never trained on), all obstacles present, the training run's
domain randomization. Metrics as the authors' code (snt-spacer/Hyper-GNC) computes them: final-step errors for
docking and navigation, trajectory means for track velocities and inspection's attitude error, success rate in
percent. Reported: mean and std over all episodes.

Several checkpoints (one per training seed of a recipe, ``hypergnc eval A B C``): each is evaluated as above on the
same held-out evaluation seeds (10,000 + s; training uses the recipe's seeds 0, 1, 2), then ``across_seeds`` gives,
per metric, the mean over the checkpoints' means and their sample standard deviation (ddof 1): the spread between
training seeds, which is what a reader of the paper's tables compares against.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from hypergnc.envs import MultiTaskEnv
from hypergnc.errors import UserError
from hypergnc.tasks import TASKS, TRAINING_TASKS, ZERO_SHOT_TASKS
from hypergnc.train.checkpoint import LoadedPolicy, TrainError, checkpoint_spec  # noqa: F401 - re-exported

# The paper's two results tables: each task's own columns (TaskInfo.table) and the Hyper-GNC row (TaskInfo.paper)
TABLE_TRAIN = tuple((t, TASKS[t].table) for t in TRAINING_TASKS)
TABLE_ZERO_SHOT = tuple((t, TASKS[t].table) for t in ZERO_SHOT_TASKS)
PAPER_HYPERGNC = {t: dict(info.paper) for t, info in TASKS.items()}


class EvalError(UserError, ValueError):
    """An evaluation that cannot be run or aggregated as asked (an unknown task, checkpoints of different robots)."""


@torch.inference_mode()
def rollout(policy: LoadedPolicy, env: MultiTaskEnv, record: bool = False) -> dict:
    """One episode in every env; returns first-episode metrics, the embedding each env held for it (evaluation draws
    once per episode), and trajectories when ``record``."""
    obs = env.reset()
    embedding = obs["embedding"].clone()
    traj = {"pos": [], "actions": []} if record else None
    if record:  # goals and obstacles of the first episode (an auto-reset would replace them)
        task = env.tasks[0]
        for name in ("goal_pos_w", "goals_pos_w"):
            if hasattr(task, name):
                traj["goal"] = getattr(task, name)[:4].cpu().clone()
        if hasattr(task, "field"):
            traj["obstacles"] = (task.field.pos_w[:4].cpu().clone(), task.field.radius[:4].cpu().clone(),
                                 task.field.active[:4].cpu().clone())
    alive = torch.ones(min(4, env.num_envs), 1, dtype=torch.bool, device=env.device)
    for _ in range(env.max_episode_length):
        actions = policy.act(obs)
        if record:
            nan = torch.full_like(env.sim.pos_w[:4], float("nan"))
            traj["pos"].append(torch.where(alive, env.sim.pos_w[:4], nan))
            traj["actions"].append(torch.where(alive, actions[:4].clamp(0, 1), float("nan")))
        obs, _, dones, _ = env.step(actions)
        alive &= ~dones[:4].unsqueeze(-1)
    out = {"metrics": {k: v.clone() for k, v in env.first_episode_metrics[env.task_names[0]].items()},
           "return": env.first_episode_return.clone(), "embedding": embedding}
    if record:
        out["trajectory"] = {"pos": torch.stack(traj["pos"]).cpu(), "actions": torch.stack(traj["actions"]).cpu()}
        for key in ("goal", "obstacles"):
            if key in traj:
                out["trajectory"][key] = traj[key]
    return out


def _shown_path(path) -> str:
    """The checkpoint as the eval JSON records it: relative to the working directory when inside it, so a result
    committed with a project carries no machine's absolute path."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def evaluate(path: str | Path, seeds: int = 5, episodes: int = 128, tasks: tuple[str, ...] | None = None,
             device: str = "cpu", randomization=None, progress=None, record: bool = False) -> dict:
    policy = LoadedPolicy(path, device)
    tasks = tasks or (TRAINING_TASKS + ZERO_SHOT_TASKS)
    results: dict = {}
    examples: dict = {}
    for task in tasks:
        if task not in TASKS:
            raise EvalError(f"unknown task {task!r}; known: {', '.join(TASKS)}")
        per_metric: dict[str, list[torch.Tensor]] = {}
        returns = []
        for s in range(seeds):
            env = policy.make_env(task, episodes, seed=10_000 + s, randomization=randomization)
            out = rollout(policy, env, record=record and s == 0)
            if "trajectory" in out:
                examples[task] = out["trajectory"]
            for m, v in out["metrics"].items():
                per_metric.setdefault(m, []).append(v)
            returns.append(out["return"])
            if progress:
                progress(task, s)
        entry = {}
        for m, vals in per_metric.items():
            v = torch.cat(vals)
            entry[m] = float(v.mean())
            entry[f"{m}_std"] = float(v.std()) if v.numel() > 1 else 0.0
        r = torch.cat(returns)
        entry["return"] = float(r.mean())
        entry["episodes"] = int(r.numel())
        results[task] = entry
    meta = {"checkpoint": _shown_path(path), "robot": policy.cfg.robot, "method": policy.cfg.method,
            "iteration": policy.ckpt["iteration"], "seeds": seeds, "episodes_per_seed": episodes}
    return {"results": results, "meta": meta, "examples": examples, "history": policy.ckpt.get("history", [])}


def across_seeds(reports: list[dict]) -> dict:
    """Per task and metric: mean over the checkpoints' means, sample std between them (ddof 1), and the values.

    The checkpoints must be one robot's, trained with one method (else the spread means nothing)."""
    if not reports:
        raise EvalError("no checkpoint to aggregate")
    kinds = {(r["meta"]["robot"], r["meta"]["method"]) for r in reports}
    if len(kinds) > 1:
        raise EvalError("checkpoints of different robots or methods cannot be aggregated: "
                        + ", ".join(f"{r['meta']['checkpoint']} ({r['meta']['robot']}, {r['meta']['method']})"
                                    for r in reports))
    out: dict = {}
    for task in reports[0]["results"]:
        metrics = [k for k in reports[0]["results"][task] if not k.endswith("_std") and k != "episodes"]
        entry = {}
        for m in metrics:
            vals = [float(r["results"][task][m]) for r in reports if m in r["results"].get(task, {})]
            mean = sum(vals) / len(vals)
            std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (len(vals) - 1)) if len(vals) > 1 else 0.0
            entry[m], entry[f"{m}_std"], entry[f"{m}_per_seed"] = mean, std, vals
        out[task] = entry
    return out


def format_seed_tables(reports: list[dict], paper: bool = True) -> str:
    """The paper's layouts with one row per checkpoint (its episodes' mean) and the mean ± std across them."""
    agg = across_seeds(reports)
    lines = []
    for title, layout in (("Training tasks", TABLE_TRAIN), ("Zero-shot composition", TABLE_ZERO_SHOT)):
        cols = [(t, m) for t, ms in layout for m in ms if t in agg]
        if not cols:
            continue
        header = [f"{t}/{m}" for t, m in cols]
        widths = [max(len(h), 17) for h in header]
        lines.append(title)
        lines.append(" " * 12 + "  ".join(h.rjust(w) for h, w in zip(header, widths)))
        for i, r in enumerate(reports):
            row = [f"{r['results'][t][m]:.1f}" if m == "sr" else f"{r['results'][t][m]:.3f}" for t, m in cols]
            lines.append(f"{'ckpt ' + str(i + 1):12s}" + "  ".join(c.rjust(w) for c, w in zip(row, widths)))
        row = [_cell(agg.get(t), m) for t, m in cols]
        lines.append(f"{'mean ± std':12s}" + "  ".join(c.rjust(w) for c, w in zip(row, widths)))
        if paper:
            prow = [str(PAPER_HYPERGNC.get(t, {}).get(m, "-")) for t, m in cols]
            lines.append(f"{'paper IB2':12s}" + "  ".join(c.rjust(w) for c, w in zip(prow, widths)))
        lines.append("")
    lines.append(f"mean ± std: across {len(reports)} checkpoints (training seeds), sample std; each checkpoint's "
                 "value is the mean over its episodes")
    return "\n".join(lines)


def _cell(entry: dict | None, metric: str) -> str:
    if entry is None or metric not in entry:
        return "-"
    if metric == "sr":
        return f"{entry[metric]:.1f} ± {entry[metric + '_std']:.1f}"
    return f"{entry[metric]:.3f} ± {entry[metric + '_std']:.3f}"


def format_tables(results: dict, paper: bool = True) -> str:
    """The paper's two layouts: the four training tasks, then the zero-shot tasks."""
    lines = []
    for title, layout in (("Training tasks", TABLE_TRAIN), ("Zero-shot composition", TABLE_ZERO_SHOT)):
        cols = [(t, m) for t, ms in layout for m in ms if t in results]
        if not cols:
            continue
        header = [f"{t}/{m}" for t, m in cols]
        widths = [max(len(h), 17) for h in header]
        lines.append(title)
        lines.append("  ".join(f"{'':10s}" if i < 0 else h.rjust(w) for i, (h, w) in
                               enumerate([("", 10)] + list(zip(header, widths)))).rstrip())
        row = [_cell(results.get(t), m) for t, m in cols]
        lines.append("ours      " + "  ".join(c.rjust(w) for c, w in zip(row, widths)))
        if paper:
            prow = [str(PAPER_HYPERGNC.get(t, {}).get(m, "-")) for t, m in cols]
            lines.append("paper IB2 " + "  ".join(c.rjust(w) for c, w in zip(prow, widths)))
        lines.append("")
    return "\n".join(lines)


def to_json(report: dict) -> dict:
    out = {task: {k: v for k, v in entry.items() if k not in ("episodes",)} for task, entry in
           report["results"].items()}
    out["meta"] = report["meta"]
    return out


def write_plots(report: dict, out_dir: str | Path, checkpoint: str | Path) -> list[Path]:
    """Return curves per task, example trajectories per task, thruster activations over an episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hypergnc.plots import thruster_image

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    curves = _return_curves(Path(checkpoint), report.get("history", []))
    if curves:
        fig, ax = plt.subplots(figsize=(7, 4))
        for task, (steps, values) in curves.items():
            ax.plot(steps, values, label=task)
        ax.set_xlabel("iteration")
        ax.set_ylabel("mean episode return")
        ax.set_title(f"{report['meta']['method']} on {report['meta']['robot']}")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        written.append(out / "returns.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    ex = report.get("examples", {})
    if ex:
        n = len(ex)
        cols = min(n, 4)
        rows = math.ceil(n / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
        for ax, (task, tr) in zip(axes.flat, ex.items()):
            pos = tr["pos"]  # (T, 4, dim)
            for i in range(pos.shape[1]):
                ax.plot(pos[:, i, 0], pos[:, i, 1], lw=1)
                ax.plot(pos[0, i, 0], pos[0, i, 1], "o", ms=3, color="gray")
            goal = tr.get("goal")
            if goal is not None:
                g = goal.reshape(goal.shape[0], -1, goal.shape[-1])
                ax.plot(g[:, :, 0].T, g[:, :, 1].T, "k*", ms=6)
            if "obstacles" in tr:
                opos, orad, oact = tr["obstacles"]
                for i in range(opos.shape[0]):
                    for j in range(opos.shape[1]):
                        if oact[i, j]:
                            ax.add_patch(plt.Circle(opos[i, j, :2].tolist(), float(orad[i, j]), color="r",
                                                    alpha=0.3))
            ax.set_title(task)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
        for ax in list(axes.flat)[n:]:
            ax.axis("off")
        fig.tight_layout()
        written.append(out / "trajectories.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
        task = next((t for t in ex if TASKS[t].trained and "obstacles" in TASKS[t].slots), next(iter(ex)))
        acts = ex[task]["actions"][:, 0]  # (T, num_thrusters)
        fig, ax = plt.subplots(figsize=(8, 3))
        thruster_image(ax, acts, 0.0, acts.shape[0] * 0.2, fig)
        ax.set_xlabel("time [s]")
        ax.set_title(f"thruster commands, {task}")
        fig.tight_layout()
        written.append(out / "thrusters.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    return written


def _return_curves(checkpoint: Path, history: list[dict]) -> dict:
    """Per-task return curves from the run's TensorBoard log (or the checkpoint's history if there is none)."""
    tb = checkpoint.parent.parent / "tensorboard"
    if tb.is_dir():
        try:
            from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

            acc = EventAccumulator(str(tb))
            acc.Reload()
            curves = {}
            for tag in acc.Tags().get("scalars", []):
                if tag.startswith("return/"):
                    ev = acc.Scalars(tag)
                    curves[tag.split("/", 1)[1]] = ([e.step for e in ev], [e.value for e in ev])
            if curves:
                return curves
        except Exception:  # noqa: BLE001 - fall back to the history stored in the checkpoint
            pass
    curves = {}
    for rec in history:
        for task, v in rec.get("returns", {}).items():
            if not math.isnan(v):
                curves.setdefault(task, ([], []))
                curves[task][0].append(rec["iteration"])
                curves[task][1].append(v)
    return curves
