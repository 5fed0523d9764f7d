"""Which episodes of a task fail, and with which embedding?

A mean over 128 episodes hides whether a policy misses a little everywhere or fails badly in a few episodes; and
with the embedding drawn from the task's range per episode, a failure may sit in one corner of that range. This
flies the task as ``hypergnc eval`` does (the embedding drawn once per episode from the table's range,
deterministic actions) and prints every episode whose final metric is over a threshold, with its embedding.

    python benchmarks/failed_episodes.py CHECKPOINT [CHECKPOINT ...] --task docking --metric e_p --over 0.05
"""

from __future__ import annotations

import argparse
import json

from hypergnc.spec import EMBEDDING_DIMS
from hypergnc.train.evaluate import LoadedPolicy, rollout


def failures(path: str, task: str, metric: str, over: float, seeds: list[int], episodes: int) -> list[dict]:
    """The episodes with ``metric`` > ``over``: seed, index, every metric of the episode, and its embedding."""
    policy = LoadedPolicy(path)
    found = []
    for seed in seeds:
        flown = rollout(policy, policy.make_env(task, episodes, seed=seed))
        metrics, embedding = flown["metrics"], flown["embedding"]
        if metric not in metrics:
            raise SystemExit(f"{task} has no metric {metric!r} (metrics: {', '.join(metrics)})")
        bad = (metrics[metric] > over).nonzero().flatten().tolist()
        print(f"{path} seed {seed}: {len(bad)} of {episodes} episodes with {metric} > {over}; "
              f"mean {metric} {float(metrics[metric].mean()):.4f}")
        for i in bad:
            row = {"seed": seed, "episode": i, **{k: float(v[i]) for k, v in metrics.items()},
                   "embedding": dict(zip(EMBEDDING_DIMS, (round(float(x), 3) for x in embedding[i])))}
            print("   " + "  ".join(f"{k} {v:.3f}" for k, v in row.items() if isinstance(v, float))
                  + f"  embedding {row['embedding']}")
            found.append(row)
    return found


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--task", default="docking")
    ap.add_argument("--metric", default="e_p")
    ap.add_argument("--over", type=float, default=0.05, help="threshold on the metric (default 0.05)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--json", help="write the failed episodes per checkpoint as JSON")
    args = ap.parse_args()
    out = {p: failures(p, args.task, args.metric, args.over, args.seeds, args.episodes) for p in args.checkpoints}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
