"""Does a policy fly the same when its embedding is held for the episode as when it is resampled every step?

Training resamples each env's embedding every step (``env.embedding_sampling = step``, the reference code's choice);
the evaluation and the flight side hold one embedding for the whole episode. This flies one task under the four
combinations of {the paper's table range, a training range U(active_low, high)} × {held, resampled every step} and
prints the task's metrics (deterministic actions, as ``hypergnc eval``).

    python benchmarks/embedding_hold_probe.py CHECKPOINT [CHECKPOINT ...] --task inspection --episodes 128 --seeds 0 1
"""

from __future__ import annotations

import argparse
import json

from hypergnc.train.evaluate import LoadedPolicy, rollout


def fly(policy: LoadedPolicy, make_env, seeds: list[int], path: str, label: str, width: int) -> list[dict]:
    """The mean metrics of one rollout per seed in ``make_env(seed)``, printed as one row ``label``."""
    per_seed = []
    for seed in seeds:
        metrics = rollout(policy, make_env(seed))["metrics"]
        per_seed.append({k: float(v.float().nanmean()) for k, v in metrics.items()})
    cells = "  ".join(f"{k} " + " / ".join(f"{s[k]:.3g}" for s in per_seed) for k in per_seed[0])
    print(f"{path}  {label:{width}s} {cells}", flush=True)
    return per_seed


def probe(path: str, task: str, episodes: int, seeds: list[int], active_low: float) -> dict:
    policy = LoadedPolicy(path)
    conditions = {
        "table range, held (eval)": {},
        "table range, every step": {"embedding_sampling": "step"},
        f"U({active_low}, high), held": {"embedding_active_low": active_low},
        f"U({active_low}, high), every step": {"embedding_active_low": active_low, "embedding_sampling": "step"},
    }
    out = {}
    for label, kw in conditions.items():
        out[label] = fly(policy, lambda seed, kw=kw: policy.make_env(task, episodes, seed=seed, **kw), seeds, path,
                         label, 28)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--task", default="inspection")
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--active-low", type=float, default=0.3)
    ap.add_argument("--json", help="write the metrics here")
    args = ap.parse_args()
    result = {p: probe(p, args.task, args.episodes, args.seeds, args.active_low) for p in args.checkpoints}
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"task": args.task, "episodes": args.episodes, "seeds": args.seeds, "results": result}, f,
                      indent=1)


if __name__ == "__main__":
    main()
