"""Which episodes of a task fail, and with which embedding?

A mean over 128 episodes hides whether a policy misses a little everywhere or fails badly in a few episodes; and
with the embedding drawn from the task's range per episode, a failure may sit in one corner of that range. This
flies the task as ``hypergnc eval`` does (the embedding drawn once per episode from the table's range,
deterministic actions) and prints every episode whose final metric is over a threshold, with its embedding.

    python benchmarks/failed_episodes.py CHECKPOINT [CHECKPOINT ...] --task docking --metric e_p --over 0.05

For a goal-sequence task (inspection), ``--goals`` says instead how far each failed episode got (goals reached of
its goals, the distance and heading error to the goal it was on at the end) and how long the successful episodes
took, by their number of goals: whether the policy fails by getting stuck or by running out of time.

    python benchmarks/failed_episodes.py CHECKPOINT --task inspection --goals
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import torch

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


def goal_sequence(path: str, task: str, seeds: list[int], episodes: int) -> dict:
    """Per failed episode: goals reached (before its last step) of its goals and the error to the goal it was on at
    the end; per goal count: successful episodes and the mean / longest time they took [s]."""
    policy = LoadedPolicy(path)
    failed, took = [], defaultdict(list)
    for seed in seeds:
        env = policy.make_env(task, episodes, seed=seed)
        t = env.tasks[0]
        if not hasattr(t, "goal_index"):
            raise SystemExit(f"{task} is not a goal-sequence task (--goals is for inspection)")
        obs = env.reset()
        goals = t.num_goals.cpu().clone()
        ended = torch.full((env.num_envs,), -1)
        for step in range(env.max_episode_length):
            before, d, h = t.goal_index.cpu().clone(), t.distance().cpu().clone(), t.heading_error().cpu().clone()
            obs, _, dones, _ = env.step(policy.act(obs))
            new = dones.cpu() & (ended < 0)
            success = new & (step < env.max_episode_length - 1)
            for i in new.nonzero().flatten().tolist():
                if success[i]:
                    took[int(goals[i])].append((step + 1) * env.cfg.sim.control_dt)
                else:
                    failed.append({"seed": seed, "episode": i, "goals": int(goals[i]), "reached": int(before[i]),
                                   "d_p": float(d[i]), "d_h": float(h[i])})
            ended[new] = step
    print(f"{path}: {len(failed)} of {len(seeds) * episodes} episodes failed")
    for row in failed:
        print(f"   seed {row['seed']} episode {row['episode']}: {row['reached']} of {row['goals']} goals, "
              f"at the end {row['d_p']:.3f} m / {row['d_h']:.3f} rad from goal {row['reached'] + 1}")
    by_count = {}
    for n in sorted(set(took) | {r["goals"] for r in failed}):
        ok, bad = took.get(n, []), sum(r["goals"] == n for r in failed)
        by_count[n] = {"succeeded": len(ok), "failed": bad, "mean_s": sum(ok) / len(ok) if ok else None,
                       "max_s": max(ok) if ok else None}
        times = f"took {by_count[n]['mean_s']:.1f} s on average, {by_count[n]['max_s']:.1f} s at most" if ok else ""
        print(f"   {n} goals: {len(ok)} succeeded, {bad} failed  {times}")
    return {"failed": failed, "by_goal_count": by_count}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--task", default="docking")
    ap.add_argument("--metric", default="e_p")
    ap.add_argument("--over", type=float, default=0.05, help="threshold on the metric (default 0.05)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--goals", action="store_true",
                    help="goal-sequence task: goals reached per failed episode, time taken per goal count")
    ap.add_argument("--json", help="write the failed episodes per checkpoint as JSON")
    args = ap.parse_args()
    if args.goals:
        out = {p: goal_sequence(p, args.task, args.seeds, args.episodes) for p in args.checkpoints}
    else:
        out = {p: failures(p, args.task, args.metric, args.over, args.seeds, args.episodes)
               for p in args.checkpoints}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
