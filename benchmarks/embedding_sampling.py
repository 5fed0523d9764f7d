"""Does holding the embedding per episode train as well as resampling it every step (the reference code)?

Trains `hypergnc` twice with the same seed and budget, once per sampling mode, and prints each run's speed and the
mean finished-episode return per task over the last 10 iterations. Writes JSON with --json.

    python benchmarks/embedding_sampling.py --robot floating_platform --num-envs 512 --iterations 60
"""

from __future__ import annotations

import argparse
import json
import math
import time

import torch

from hypergnc.train.config import preset
from hypergnc.train.runner import Runner


def run(robot: str, num_envs: int, iterations: int, sampling: str, seed: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    cfg = preset("hypergnc", robot)
    cfg.env.envs_per_task = num_envs // len(cfg.env.tasks)
    cfg.env.embedding_sampling = sampling
    cfg.seed = seed
    runner = Runner(cfg)
    t0 = time.perf_counter()
    history = runner.learn(iterations)
    wall = time.perf_counter() - t0
    tail = history[-10:]
    returns = {}
    for task in runner.env.task_names:
        values = [h["returns"][task] for h in tail if not math.isnan(h["returns"][task])]
        returns[task] = sum(values) / len(values) if values else float("nan")
    return {"sampling": sampling, "wall_s": wall, "update_s": sum(h["update_s"] for h in history) / len(history),
            "env_steps_per_s": sum(h["env_steps_per_s"] for h in history[1:]) / max(len(history) - 1, 1),
            "final_returns": returns}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="floating_platform")
    ap.add_argument("--num-envs", type=int, default=512)
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json")
    args = ap.parse_args()
    results = [run(args.robot, args.num_envs, args.iterations, s, args.seed, args.threads) for s in ("step", "episode")]
    for r in results:
        rets = ", ".join(f"{k} {v:.1f}" for k, v in r["final_returns"].items())
        print(f"{r['sampling']:8s} {r['env_steps_per_s']:8,.0f} steps/s  update {r['update_s']:.2f} s  "
              f"wall {r['wall_s']:.0f} s  last-10 returns: {rets}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"robot": args.robot, "num_envs": args.num_envs, "iterations": args.iterations,
                       "seed": args.seed, "runs": results}, fh, indent=2)


if __name__ == "__main__":
    main()
