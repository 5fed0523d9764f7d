"""Why does docking with obstacles fail zero-shot? Separate the embedding from the observation.

Docking with obstacles observes what no training task observes together: an attitude goal (``goal_att``, only
docking fills it) *and* obstacles (only navigation fills them). This flies the docking-with-obstacles environment
and the navigation environment with the slot that the other task never sees either filled or zeroed, under each
task's own embedding, and prints e_p, e_o and the collision rate (deterministic actions, as ``hypergnc eval``):

- docking with obstacles, its own embedding / navigation's embedding, goal_att as observed / zeroed;
- navigation with obstacles, its embedding, goal_att zero (as trained) / filled with a random attitude goal.

``--group point`` asks the same of point navigation, which observes no obstacle at all (an empty obstacle slot that
navigation, after its obstacle curriculum, never shows) under an embedding without ``safe``:

- point navigation, its own embedding / navigation's embedding / navigation's, started 3.5-5 m out as navigation;
- navigation with obstacles, point navigation's embedding (``safe`` 0) / its own.

    python benchmarks/composition_probe.py CHECKPOINT [CHECKPOINT ...] --episodes 64 --seeds 0 --json out.json
    python benchmarks/composition_probe.py CHECKPOINT --group point --json point.json
"""

from __future__ import annotations

import argparse
import json

from embedding_hold_probe import fly  # benchmarks/ (the script's folder) is on the path

from hypergnc.tasks import TASKS
from hypergnc.tasks.point_navigation import PointNavigationCfg
from hypergnc.train.evaluate import LoadedPolicy


def table_embedding(task: str) -> tuple[float, ...]:
    """The middle of the task's table ranges (what ``hypergnc eval`` draws around)."""
    lo, hi = TASKS[task].embedding_range()
    return tuple(round((a + b) / 2, 6) for a, b in zip(lo, hi))


def _patch_goal_att(env, mode: str) -> None:
    """Zero the goal_att slot of every observation (``zero``), or fill it from a random attitude goal drawn per
    episode (``random``; the task's reward does not see it)."""
    task = env.tasks[0]
    slot = task.ctx.slots["goal_att"]
    observe, reset = task.observe, task.reset
    if mode == "random":
        task.probe_goal_att = task.geo.random_attitude(task.n)

        def reset_with_goal(ids):
            reset(ids)
            task.probe_goal_att[ids] = task.geo.random_attitude(ids.numel())

        task.reset = reset_with_goal

    def observe_patched(obs):
        observe(obs)
        if mode == "zero":
            obs[:, slot.offset: slot.offset + slot.size] = 0.0
        else:
            task.put(obs, "goal_att", task.geo.att_obs(task.att, task.probe_goal_att))

    task.observe = observe_patched


def point_conditions() -> list[tuple[str, str, tuple[float, ...], dict]]:
    own, nav = table_embedding("point_navigation"), table_embedding("navigation_obstacles")
    far = {"task_cfgs": {"point_navigation": PointNavigationCfg(start_distance=(3.5, 5.0))}}
    return [
        ("point_navigation", "own embedding (eval)", own, {}),
        ("point_navigation", "navigation's embedding", nav, {}),
        ("point_navigation", "navigation's embedding, start 3.5-5 m", nav, far),
        ("navigation_obstacles", "point navigation's embedding (safe 0)", own, {}),
        ("navigation_obstacles", "own embedding", nav, {}),
    ]


def probe(path: str, episodes: int, seeds: list[int], group: str = "docking") -> dict:
    policy = LoadedPolicy(path)
    if group == "point":
        out = {}
        for task, label, embedding, kw in point_conditions():
            key = f"{task}: {label}"
            out[key] = fly(policy, lambda seed, task=task, embedding=embedding, kw=kw: policy.make_env(
                task, episodes, seed=seed, embedding_override=embedding, **kw), seeds, path, key, 70)
        return out
    own, nav = table_embedding("docking_obstacles"), table_embedding("navigation_obstacles")
    conditions = [
        ("docking_obstacles", "own embedding, goal_att observed (eval)", own, None),
        ("docking_obstacles", "own embedding, goal_att zeroed", own, "zero"),
        ("docking_obstacles", "navigation's embedding, goal_att observed", nav, None),
        ("docking_obstacles", "navigation's embedding, goal_att zeroed", nav, "zero"),
        ("navigation_obstacles", "own embedding, goal_att zero (as trained)", nav, None),
        ("navigation_obstacles", "own embedding, random goal_att observed", nav, "random"),
    ]
    out = {}
    for task, label, embedding, patch in conditions:
        def make_env(seed, task=task, embedding=embedding, patch=patch):
            env = policy.make_env(task, episodes, seed=seed, embedding_override=embedding)
            if patch:
                _patch_goal_att(env, patch)
            return env

        key = f"{task}: {label}"
        out[key] = fly(policy, make_env, seeds, path, key, 70)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--group", choices=("docking", "point"), default="docking",
                    help="docking with obstacles (default) or point navigation")
    ap.add_argument("--json", help="write the metrics here")
    args = ap.parse_args()
    result = {p: probe(p, args.episodes, args.seeds, args.group) for p in args.checkpoints}
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"episodes": args.episodes, "seeds": args.seeds, "results": result}, f, indent=1)


if __name__ == "__main__":
    main()
