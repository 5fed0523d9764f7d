"""Training-only options of the multitask env: one typed section (``EnvCfg.augment``) and one hook object.

Every option here changes what a training episode shows or pays and nothing a policy is evaluated on: evaluation
replaces the whole section with ``AugmentCfg()`` (all off, ``evaluation_cfg``). The env calls four hooks —
``draw_ranges`` once when it is built, ``before_rewards`` before the tasks' rewards, ``on_reset`` for the envs a task
resets and ``observe`` after the tasks filled their slots — and never branches on an option itself. A new option is a
field here and its code in these hooks.

What each option was measured to do (and why the shipped recipes no longer use most of them) is in
``docs/learning.md``; the zero-shot hygiene rules that every recipe must keep are in ``hypergnc/train/recipes.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from hypergnc.errors import ConfigError
from hypergnc.spec import EMBEDDING_DIMS
from hypergnc.tasks import TASKS
from hypergnc.tasks.base import load_tensor_state, tensor_state
from hypergnc.tasks.geometry import Geometry


@dataclass
class AugmentCfg:
    """Training-only options (all off by default; evaluation always runs with the defaults)."""

    priority_rewards: bool = False
    """Weight every reward term tied to an embedding dimension the task uses by that dimension's value over the
    task's table mean (``Task.w``): pos scales the position and progress terms, att the attitude error inside the pose
    term, vel the velocity-tracking reward, brake the velocity penalties, safe the collision penalty. At the table
    mean the reward is unchanged; the generators get a per-dimension signal instead of four isolated clusters."""
    embedding_active_low: float | None = None
    """Draw each dimension a task uses from U(this, the table's high) instead of the table's range (e.g. 0.3 instead
    of 0.8). The spec keeps the paper's ranges."""
    embedding_train_ranges: tuple[str, ...] = ()
    """Set the draw range of named dimensions of named tasks, each entry 'task:dim:low:high' (e.g.
    'docking:safe:0:1'). Applied after ``embedding_active_low``; the priority reference stays the table's."""
    observation_decoys: tuple[str, ...] = ()
    """Fill a slot a task does not use with a plausible value its reward ignores, each entry 'task:slot' or
    'task:slot:p' (in a share p of the episodes, drawn per episode; default 1). Supported: 'TASK:goal_att' — the
    attitude-goal slot shows the error to a random attitude drawn per episode."""
    obstacle_free_episodes: tuple[str, ...] = ()
    """In a share of a task's episodes, no obstacles at all, each entry 'task:p' (e.g. 'navigation_obstacles:0.25';
    drawn per episode)."""


def _task_entry(entry, option: str, lengths: tuple[int, ...], form: str, tasks) -> tuple[str, list[str]]:
    """A 'task:...' entry of a list option split into its stripped fields, its length and its task checked:
    (where, fields) — ``where`` names the entry for the caller's own errors."""
    parts = [p.strip() for p in str(entry).split(":")]
    where = f"env.augment.{option} entry {entry!r}"
    if len(parts) not in lengths:
        raise ConfigError(f"{where}: expected {form}")
    if parts[0] not in tasks:
        raise ConfigError(f"{where}: task {parts[0]!r} is not trained here (tasks: {', '.join(tasks)})")
    return where, parts


def parse_train_ranges(entries, tasks) -> list[tuple[str, str, float, float]]:
    """``AugmentCfg.embedding_train_ranges`` checked: (task, dim, low, high) each, or a ValueError naming the entry."""
    out = []
    for entry in entries:
        where, parts = _task_entry(entry, "embedding_train_ranges", (4,),
                                   "'task:dim:low:high', e.g. 'docking:safe:0:1'", tasks)
        task, dim = parts[0], parts[1]
        if dim not in EMBEDDING_DIMS:
            raise ConfigError(f"{where}: unknown dimension {dim!r} (dimensions: {', '.join(EMBEDDING_DIMS)})")
        try:
            low, high = float(parts[2]), float(parts[3])
        except ValueError:
            raise ConfigError(f"{where}: low and high must be numbers") from None
        if not 0.0 <= low <= high <= 1.0:
            raise ConfigError(f"{where}: need 0 <= low <= high <= 1, got {low}, {high}")
        out.append((task, dim, low, high))
    return out


DECOY_SLOTS = ("goal_att",)


def _episode_share(where: str, text: str) -> float:
    """The share-of-episodes field of an option entry, a number in (0, 1], or a ValueError naming the entry."""
    try:
        share = float(text)
    except ValueError:
        raise ConfigError(f"{where}: the share of episodes must be a number in (0, 1]") from None
    if not 0.0 < share <= 1.0:
        raise ConfigError(f"{where}: the share of episodes must be in (0, 1], got {share}")
    return share


def parse_decoys(entries, tasks, uses_slot) -> list[tuple[str, str, float]]:
    """``AugmentCfg.observation_decoys`` checked: (task, slot, share of episodes) each, or a ValueError naming the
    entry. ``uses_slot(task, slot)`` says whether the task fills the slot itself (a decoy would overwrite it)."""
    out = []
    for entry in entries:
        where, parts = _task_entry(entry, "observation_decoys", (2, 3),
                                   "'task:slot' or 'task:slot:p', e.g. 'navigation_obstacles:goal_att'", tasks)
        share = _episode_share(where, parts[2]) if len(parts) == 3 else 1.0
        task, slot = parts[0], parts[1]
        if slot not in DECOY_SLOTS:
            raise ConfigError(f"{where}: no decoy for slot {slot!r} (supported: {', '.join(DECOY_SLOTS)})")
        if uses_slot(task, slot):
            raise ConfigError(f"{where}: {task} observes {slot} itself")
        if any(t == task and s == slot for t, s, _ in out):
            raise ConfigError(f"{where}: {task}:{slot} is given twice")
        out.append((task, slot, share))
    return out


def parse_obstacle_free(entries, tasks, has_obstacles) -> dict[str, float]:
    """``AugmentCfg.obstacle_free_episodes`` checked: task → share of obstacle-free episodes, or a ValueError naming
    the entry. ``has_obstacles(task)`` says whether the task places obstacles."""
    out: dict[str, float] = {}
    for entry in entries:
        where, parts = _task_entry(entry, "obstacle_free_episodes", (2,),
                                   "'task:p', e.g. 'navigation_obstacles:0.25'", tasks)
        share = _episode_share(where, parts[1])
        if not has_obstacles(parts[0]):
            raise ConfigError(f"{where}: {parts[0]} has no obstacles")
        if parts[0] in out:
            raise ConfigError(f"{where}: {parts[0]} is given twice")
        out[parts[0]] = share
    return out


def training_ranges(cfg: AugmentCfg, tasks, table: dict[str, tuple[tuple[float, ...], tuple[float, ...]]]
                    ) -> dict[str, tuple[list[float], list[float]]]:
    """Per trained task, the (low, high) its training episodes draw each embedding dimension from: the table's
    ``(low, high)`` as widened by ``embedding_active_low`` and set by ``embedding_train_ranges``. What the zero-shot
    hygiene check measures distances against (torch-free)."""
    out = {t: (list(table[t][0]), list(table[t][1])) for t in tasks}
    for t in tasks:
        low, high = out[t]
        if cfg.embedding_active_low is not None:
            for d in range(len(low)):
                if high[d] > 0.0:
                    low[d] = min(low[d], cfg.embedding_active_low)
    for task, dim, low, high in parse_train_ranges(cfg.embedding_train_ranges, tasks):
        out[task][0][EMBEDDING_DIMS.index(dim)] = low
        out[task][1][EMBEDDING_DIMS.index(dim)] = high
    return out


# Attributes of ``Augmentations`` an exact resume keeps. They are saved under the env's own prefix ("env.<name>"),
# where checkpoints written before this module existed keep them too.
STATE = ("decoy_generator", "decoy_goal_att", "decoy_on", "free_generator")


class Augmentations:
    """The hooks of ``AugmentCfg`` for one ``MultiTaskEnv`` (which calls them; they write into its buffers)."""

    def __init__(self, cfg: AugmentCfg, env) -> None:
        if cfg.embedding_active_low is not None and not 0.0 <= cfg.embedding_active_low <= 1.0:
            raise ConfigError(f"env.augment.embedding_active_low must be in [0, 1], got {cfg.embedding_active_low}")
        self.cfg, self.env = cfg, env
        n, device, names = env.num_envs, env.device, env.task_names
        self.train_ranges = parse_train_ranges(cfg.embedding_train_ranges, names)
        decoys = parse_decoys(cfg.observation_decoys, names, lambda t, slot: slot in TASKS[t].slots)
        self.decoy_share = {names.index(t): share for t, _, share in decoys}  # task index → share
        # The decoy attitude goals, drawn per episode in decoy blocks: state (an exact resume keeps them), always
        # allocated so that checkpoints with and without decoys load into each other; no draws without decoys.
        # Their own generator: the other draws (goals, starts, embeddings) stay those of the same run without decoys.
        self.decoy_generator = torch.Generator(device=device)
        self.decoy_generator.manual_seed(env.cfg.seed + 7919)
        self._decoy_geo = Geometry(env.robot.dof, self.decoy_generator, device)
        self.decoy_goal_att = torch.zeros(n, 4, device=device) if env.robot.dof == 6 else torch.zeros(n, device=device)
        self.decoy_on = torch.ones(n, dtype=torch.bool, device=device)  # episodes that show their decoy (share < 1)
        free = parse_obstacle_free(cfg.obstacle_free_episodes, names, lambda t: "obstacles" in TASKS[t].slots)
        self.free_share = {names.index(t): share for t, share in free.items()}  # task index → share
        # Own generator (state, like the decoys'): the other draws stay those of the same run without the option.
        self.free_generator = torch.Generator(device=device)
        self.free_generator.manual_seed(env.cfg.seed + 104729)
        self.priority = torch.ones(n, len(EMBEDDING_DIMS), device=device)
        self.priority_ref: torch.Tensor | None = None
        if cfg.priority_rewards:
            for task, block in zip(env.tasks, env.blocks):
                task.priority = self.priority[block]  # a view: refreshed in place before every task.step()
        self.draw_missing_decoys()

    # ------------------------------------------------------------------ hooks
    def draw_ranges(self, emb_low: torch.Tensor, emb_high: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The training draw ranges (N, 5) from the table's; the priority references are the table's means."""
        # Priority references: the table mean of each dimension a task uses, 0 where it does not.
        self.priority_ref = torch.where(emb_high > 0.0, 0.5 * (emb_low + emb_high), torch.zeros_like(emb_low))
        if self.cfg.embedding_active_low is not None:
            active = emb_high > 0.0
            emb_low = torch.where(active, emb_low.clamp_max(self.cfg.embedding_active_low), emb_low)
        for task_name, dim, low, high in self.train_ranges:
            block = self.env.blocks[self.env.task_names.index(task_name)]
            emb_low[block, EMBEDDING_DIMS.index(dim)] = low
            emb_high[block, EMBEDDING_DIMS.index(dim)] = high
        return emb_low, emb_high

    def before_rewards(self) -> None:
        """Priority weights from the embedding the action was computed with (resampled after the rewards)."""
        if self.cfg.priority_rewards:
            ref = self.priority_ref
            self.priority.copy_(torch.where(ref > 0.0, self.env.embedding / ref.clamp_min(1e-6), torch.ones_like(ref)))

    def on_reset(self, i: int, local: torch.Tensor) -> None:
        """New episodes for the envs ``local`` of task ``i`` (after the task's own reset)."""
        if i in self.decoy_share:
            self._draw_decoys(i, local)
        if i in self.free_share:
            draw = torch.rand(local.numel(), generator=self.free_generator, device=self.env.device)
            self.env.tasks[i].field.clear(local[draw < self.free_share[i]])

    def observe(self, obs: torch.Tensor) -> None:
        """Write the decoys into the observation (after the tasks filled their slots)."""
        if not self.decoy_share:
            return
        env = self.env
        ga = env.spec.slot("goal_att")
        for i, share in self.decoy_share.items():
            block = env.blocks[i]
            seen = env.geo.att_obs(env.tasks[i].att, self.decoy_goal_att[block])
            if share < 1.0:
                seen = seen * self.decoy_on[block].unsqueeze(-1)
            obs[block, ga.offset : ga.offset + ga.size] = seen

    # ------------------------------------------------------------------ internals and state
    def _draw_decoys(self, i: int, local: torch.Tensor) -> None:
        block, share = self.env.blocks[i], self.decoy_share[i]
        self.decoy_goal_att[block][local] = self._decoy_geo.random_attitude(local.numel())
        if share < 1.0:  # no draw at share 1: its random stream is that of a plain 'task:slot' entry
            self.decoy_on[block][local] = self._decoy_geo.uniform(local.numel()) < share

    def draw_missing_decoys(self) -> None:
        """Draw the decoy goals of decoy blocks that have none (a new env, or one loaded from a checkpoint saved
        without decoys: all zeros)."""
        for i in self.decoy_share:
            if not self.decoy_goal_att[self.env.blocks[i]].any():
                self._draw_decoys(i, torch.arange(self.env.tasks[i].n, device=self.env.device))

    def state_dict(self) -> dict:
        return {k: v for k, v in tensor_state(self).items() if k in STATE}

    def load_state_dict(self, values: dict) -> None:
        load_tensor_state(self, values, "env")
        self.draw_missing_decoys()
