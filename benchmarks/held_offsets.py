"""Where does a held embedding leave the robot? The steady offset of point navigation, measured.

A policy trained with the embedding resampled every step (the reference code's choice) is only asked to fly well
under the embedding *averaged* over each task's range; a held embedding — as ``hypergnc eval`` and the flight side
fly it — can have a steady offset of its own. This flies the obstacle-free point-navigation env (deterministic
actions, as ``hypergnc eval``) and prints, per condition, the final distance (mean, std, max) and the final speed
and angular speed:

- fixed embeddings: navigation's (0.9, 0, 0, 0.9, s) for a sweep of ``safe`` = s down to point navigation's s = 0,
  and ``pos`` at the two ends of navigation's range;
- navigation's table range held per episode against resampled every step (``safe`` over U(0.8, 1));
- point navigation's own table range, held against every step.

    python benchmarks/held_offsets.py CHECKPOINT [CHECKPOINT ...] --episodes 128 --seeds 0 1 --json out.json
"""

from __future__ import annotations

import argparse
import json

import torch

from hypergnc.train.evaluate import LoadedPolicy

SAFE_SWEEP = (1.0, 0.95, 0.9, 0.85, 0.8, 0.7, 0.5, 0.3, 0.2, 0.1, 0.0)
NAV_RANGE = ("point_navigation:safe:0.8:1.0",)


@torch.inference_mode()
def fly(policy: LoadedPolicy, episodes: int, seed: int, **kw) -> dict:
    """One episode per env; the final distance, speed and angular speed of each (the env's last step)."""
    env = policy.make_env("point_navigation", episodes, seed=seed, **kw)
    task = env.tasks[0]
    obs = env.reset()
    for _ in range(env.max_episode_length - 1):  # the last step would reset every env
        obs, *_ = env.step(policy.act(obs))
    d = torch.linalg.vector_norm(task.goal_pos_w - task.pos_w, dim=-1)
    v = torch.linalg.vector_norm(task.lin_vel_w, dim=-1)
    w = torch.linalg.vector_norm(task.ang_vel_b, dim=-1)
    return {"e_p": d.mean().item(), "e_p_std": d.std().item(), "e_p_max": d.max().item(),
            "speed": v.mean().item(), "ang_speed": w.mean().item()}


def conditions() -> list[tuple[str, dict]]:
    out = [(f"held ({0.9}, 0, 0, 0.9, {s})", {"embedding_override": (0.9, 0.0, 0.0, 0.9, s)}) for s in SAFE_SWEEP]
    out += [(f"held ({p}, 0, 0, 0.9, 0.9)", {"embedding_override": (p, 0.0, 0.0, 0.9, 0.9)}) for p in (0.8, 1.0)]
    out += [("navigation's range, held", {"embedding_train_ranges": NAV_RANGE}),
            ("navigation's range, every step", {"embedding_train_ranges": NAV_RANGE, "embedding_sampling": "step"}),
            ("point navigation's range, held (eval)", {}),
            ("point navigation's range, every step", {"embedding_sampling": "step"})]
    return out


def probe(path: str, episodes: int, seeds: list[int]) -> dict:
    policy = LoadedPolicy(path)
    out = {}
    for label, kw in conditions():
        per_seed = [fly(policy, episodes, seed, **kw) for seed in seeds]
        out[label] = per_seed
        cells = "  ".join(f"{k} " + " / ".join(f"{s[k]:.3g}" for s in per_seed) for k in per_seed[0])
        print(f"{path}  {label:40s} {cells}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    result = {p: probe(p, args.episodes, args.seeds) for p in args.checkpoints}
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"episodes": args.episodes, "seeds": args.seeds, "results": result}, f, indent=1)


if __name__ == "__main__":
    main()
