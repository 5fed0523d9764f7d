"""Named training recipes, one per robot, in code (as IsaacLab's agent configs and mujoco_playground's per-env
configs keep theirs): ``hypergnc train --recipe intball2`` trains the shipped model's recipe from scratch, and the
recipe's name is recorded in the run's ``config.yaml``. A plain ``hypergnc train --robot R`` uses recipe ``R``.

Every recipe keeps **zero-shot hygiene** (``hygiene_violations``; ``tests/train/test_recipes.py`` checks each):
(a) no zero-shot task's embedding box lies within L∞ ``MIN_ZERO_SHOT_DISTANCE`` of any training draw range (the
paper's table keeps 0.8); (b) no training episode variant (a task with its training-only augmentations) fills exactly
the observation slots of a zero-shot task, so none of them is trained with a training task's reward; (c) the shipped
checkpoint is the last one of the recipe's fixed budget (``Recipe.checkpoint = "final"``): no checkpoint, stop or
option is chosen on a zero-shot metric. The probe may log the compositions; nothing reads it.

The shipped models of earlier versions were trained with augmentations that break (a) and (b) (navigation's `att`
drawn over U(0, 1), attitude-goal decoys, obstacle-free episodes, `embedding_active_low` 0.3); their figures are
reported as history, not as zero-shot (docs/results.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from hypergnc.errors import ConfigError
from hypergnc.spec import EMBEDDING_DIMS
from hypergnc.tasks import TASKS, ZERO_SHOT_TASKS

if TYPE_CHECKING:  # the recipes read without torch: the command line lists them in its --help
    from hypergnc.envs.augment import AugmentCfg

MIN_ZERO_SHOT_DISTANCE = 0.5
"""Smallest L∞ distance allowed between a zero-shot embedding box and any training draw range."""


@dataclass(frozen=True)
class Recipe:
    """A named, fixed way to train one robot's policy."""

    name: str
    robot: str
    description: str
    iterations: int
    """The budget per seed (4,096 envs × 16 steps = 65,536 env steps per iteration)."""
    overrides: tuple[str, ...] = ()
    """``-o``-style assignments applied to the method preset (type-checked like the command line)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """The training seeds the recipe's results are reported over (mean ± std); seed 0's final checkpoint ships."""
    checkpoint: str = "final"
    """Which checkpoint ships and is evaluated: the last of the budget (never one picked on an evaluation)."""
    method: str = "hypergnc"

    def config(self, seed: int = 0):
        """The recipe's TrainCfg for one training seed."""
        from hypergnc.train.config import apply_override, preset

        cfg = preset(self.method, self.robot)
        cfg.iterations = self.iterations
        for assignment in self.overrides:
            apply_override(cfg, assignment)
        cfg.seed = seed
        cfg.env.seed = seed
        cfg.recipe = self.name
        return cfg


# The authors' PPO [paper appendix] (4 × 1,024 envs × 16 steps an iteration); the budget is ours, from measurements
# (docs/learning.md, "Recipe budget"): the paper's 4,000 iterations (262 M env steps) take ~17 h a seed on a 2-core
# AVX2 CPU (4.3 k steps/s) and ~2.2 h on a 2-core Xeon with AMX; the earlier runs of this project reached their
# trained-task figures by 100 M steps on Int-Ball2 (1,526 iterations) and 49 M steps on the platform (750), the
# budgets fixed here before any seed of these recipes ran. The obstacle curriculum runs over the whole budget
# [paper appendix: n(x) with x the normalized training step]; networks compiled and precision chosen per CPU
# (train/precision.py). Priority rewards (docs/learning.md, "Priority rewards") make the embedding's values mean
# something inside each task; they reproduce no zero-shot task.
_COMMON = ("compile_models=true", "precision=auto", "save_interval=50", "curriculum_iterations=0",
           "env.augment.priority_rewards=true")

RECIPES: dict[str, Recipe] = {
    "intball2": Recipe(
        name="intball2", robot="intball2", iterations=1526, overrides=_COMMON,
        description="Int-Ball2 (6-DOF): the four training tasks under the authors' task settings, the paper's "
                    "PPO and embedding table, 100 M env steps a seed; no training-only option that reproduces a "
                    "zero-shot task."),
    "floating_platform": Recipe(
        name="floating_platform", robot="floating_platform", iterations=750, overrides=_COMMON,
        description="Floating Platform (3-DOF, binary thrusters, Gaussian head): the four training tasks under the "
                    "authors' task settings, the robot file's domain randomization (the deployed policy's), the "
                    "paper's PPO and embedding table, 49 M env steps a seed."),
}


def recipe(name: str) -> Recipe:
    if name not in RECIPES:
        raise ConfigError(f"unknown recipe {name!r}; choose from {', '.join(RECIPES)}")
    return RECIPES[name]


# ----------------------------------------------------------------------------- zero-shot hygiene
def box(task: str) -> tuple[list[float], list[float]]:
    """A task's embedding box from the paper's table: (low, high) per dimension, 0 where inactive."""
    emb = TASKS[task].embedding
    return ([emb.get(d, (0.0, 0.0))[0] for d in EMBEDDING_DIMS], [emb.get(d, (0.0, 0.0))[1] for d in EMBEDDING_DIMS])


def linf_distance(a: tuple[list[float], list[float]], b: tuple[list[float], list[float]]) -> float:
    """L∞ distance between two axis-aligned boxes (0 where they overlap)."""
    return max(max(0.0, a[0][d] - b[1][d], b[0][d] - a[1][d]) for d in range(len(a[0])))


def episode_variants(tasks, augment: AugmentCfg) -> list[tuple[str, frozenset[str]]]:
    """Every (training task, observation slots its episodes fill) the augmentations produce: each task as it is,
    with a decoy slot added where a decoy shows, and without obstacles where obstacle-free episodes clear them."""
    from hypergnc.envs.augment import parse_decoys, parse_obstacle_free

    out = [(t, frozenset(TASKS[t].slots)) for t in tasks]
    for t, slot, _ in parse_decoys(augment.observation_decoys, tasks, lambda t, s: s in TASKS[t].slots):
        out.append((t, frozenset(TASKS[t].slots) | {slot}))
    for t in parse_obstacle_free(augment.obstacle_free_episodes, tasks, lambda t: "obstacles" in TASKS[t].slots):
        out.append((t, frozenset(TASKS[t].slots) - {"obstacles", "collision"}))
    return out


def hygiene_violations(tasks, augment: AugmentCfg, zero_shot=ZERO_SHOT_TASKS,
                       min_distance: float = MIN_ZERO_SHOT_DISTANCE) -> list[str]:
    """What in a training setup trains a zero-shot task (rules (a) and (b) of this module), one line each; empty
    when the setup is clean."""
    from hypergnc.envs.augment import training_ranges

    tasks = tuple(tasks)
    table = {t: box(t) for t in tasks}
    drawn = training_ranges(augment, tasks, table)
    out = []
    for z in zero_shot:
        zbox = box(z)
        for t, ranges in drawn.items():
            d = linf_distance(zbox, ranges)
            if d < min_distance:
                out.append(f"(a) {z}: its embedding lies at L∞ {d:.2f} from {t}'s training draws "
                           f"(at least {min_distance} needed)")
        zslots = frozenset(TASKS[z].slots)
        for t, slots in episode_variants(tasks, augment):
            if slots == zslots:
                out.append(f"(b) {z}: {t} episodes fill exactly its observation slots ({', '.join(sorted(slots))}) "
                           f"and pay {t}'s reward")
    return out


def cfg_violations(cfg) -> list[str]:
    """``hygiene_violations`` of a TrainCfg (a recipe's or a run's config.yaml)."""
    return hygiene_violations(cfg.env.tasks, cfg.env.augment)
