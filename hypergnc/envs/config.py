"""The multitask environment's configuration (``EnvCfg``) and the evaluation protocol built from it: the env a
trained policy is evaluated in (``evaluation_cfg``), its PolicySpec (``build_spec``) and the training env rebuilt from
a spec alone (``env_cfg_from_spec``). ``hypergnc.envs.multitask`` holds the VecEnv that runs it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from hypergnc.envs.augment import AugmentCfg
from hypergnc.robots import DEFAULT_ROBOT, load_robot
from hypergnc.sim import RandomizationCfg, SimCfg
from hypergnc.spec import PolicySpec
from hypergnc.tasks import TASKS, TRAINING_TASKS, policy_spec


@dataclass
class RobotRewardCfg:
    """Robot-level reward terms added to every task [ref, Int-Ball2]."""

    action_rate: float = 0.0
    """Weight of Σ(a_t − a_{t−1})² (commands in [0, 1])."""
    thruster_torque: float = 0.0
    """Weight of Σ_i |rotor reaction torque_i| [N·m]."""
    net_reaction_torque: float = 0.0
    """Weight of |Σ_i rotor reaction torque vector| [N·m]."""

    @classmethod
    def for_robot(cls, robot: str) -> RobotRewardCfg:
        """The robot file's defaults (``RobotCfg.training_reward``)."""
        return cls(**load_robot(robot).training_reward)


@dataclass
class EnvCfg:
    """The multitask environment."""

    robot: str = DEFAULT_ROBOT
    """Robot file: a name in ``hypergnc.robots.ROBOTS``."""
    tasks: tuple[str, ...] = TRAINING_TASKS
    """Tasks, one contiguous block of envs each, in this order."""
    envs_per_task: int = 1024
    """Envs per task block (the paper: 1024 × 4)."""
    episode_length_s: float = 60.0
    """Episode length [s] (300 control steps at 5 Hz); reaching it truncates (bootstrapped)."""
    embedding_sampling: str = "step"
    """'step': resample each env's embedding every step (reference code); 'episode': once per episode."""
    embedding_override: tuple[float, ...] | None = None
    """Use this embedding for every env instead of sampling (zero-shot evaluation)."""
    num_next_goals: int = 2
    """Subsequent inspection goals in the observation."""
    num_obstacles_observed: int = 4
    """Nearest obstacles in the observation."""
    obstacle_range: float = 3.0
    """[m] clearance at which an obstacle's proximity reaches zero."""
    curriculum_steps: int = 0
    """Env steps (per env) over which the obstacle curriculum ramps; 0 = full difficulty from the start."""
    seed: int = 0
    sim: SimCfg = field(default_factory=SimCfg)
    randomization: RandomizationCfg = field(default_factory=RandomizationCfg)
    robot_reward: RobotRewardCfg | None = None
    """None: the robot's defaults (RobotRewardCfg.for_robot)."""
    task_id_tasks: tuple[str, ...] | None = None
    """Task list the one-hot task_id refers to (None: this env's tasks). Evaluation sets the training tasks, so a
    zero-shot task gets an all-zero id."""
    task_cfgs: dict[str, Any] = field(default_factory=dict)
    """Per-task config objects (task name → its Cfg dataclass) replacing the defaults."""
    augment: AugmentCfg = field(default_factory=AugmentCfg)
    """Training-only options (hypergnc/envs/augment.py); evaluation replaces the section with its defaults."""


def protocol_task_cfgs(task_cfgs: dict[str, Any]) -> dict[str, Any]:
    """``task_cfgs`` with every field a task names in ``TaskInfo.protocol_params`` set to its default (tasks absent
    stay absent: they use the defaults anyway)."""
    out = dict(task_cfgs)
    for name, cfg in task_cfgs.items():
        fields = TASKS[name].protocol_params if name in TASKS else ()
        if cfg is not None and fields:
            default = TASKS[name].cfg_cls()
            out[name] = dataclasses.replace(cfg, **{f: getattr(default, f) for f in fields})
    return out


def evaluation_cfg(train: EnvCfg, task: str, episodes: int, seed: int, **overrides) -> EnvCfg:
    """The env a trained policy is evaluated in: its training env (robot, observation layout, randomization, task
    configs, robot reward) with one task of ``episodes`` envs, embeddings drawn once per episode from the paper's
    table, the training-only section (``augment``) at its defaults and no obstacle curriculum. The one-hot task id
    refers to the training tasks (a zero-shot task gets all zeros). Protocol parameters are this hypergnc's
    (``TaskInfo.protocol_params``)."""
    fields = dict(tasks=(task,), task_cfgs=protocol_task_cfgs(train.task_cfgs), envs_per_task=episodes, seed=seed,
                  embedding_sampling="episode", embedding_override=None, augment=AugmentCfg(), curriculum_steps=0,
                  sim=SimCfg(control_dt=train.sim.control_dt, physics_dt=train.sim.physics_dt),
                  task_id_tasks=tuple(train.tasks))
    fields.update(overrides)
    return dataclasses.replace(train, **fields)


def build_spec(cfg: EnvCfg) -> PolicySpec:
    """The PolicySpec of policies trained on this env config (zero-shot tasks always listed)."""
    return policy_spec(cfg.robot, cfg.tasks, cfg.sim.control_dt, cfg.num_next_goals, cfg.num_obstacles_observed,
                       cfg.obstacle_range, cfg.randomization, cfg.episode_length_s, cfg.task_cfgs)


def env_cfg_from_spec(spec: PolicySpec) -> EnvCfg:
    """The training env of a policy rebuilt from its spec alone (robot, layout, control period, randomization,
    episode length, every task's parameters): what ``twin run`` evaluates a bundle in. ``config.yaml`` is not read."""
    return EnvCfg(robot=spec.robot, tasks=spec.trained_tasks, num_next_goals=spec.num_next_goals,
                  num_obstacles_observed=spec.num_obstacles_observed, obstacle_range=spec.obstacle_range,
                  episode_length_s=spec.episode_length_s or EnvCfg.episode_length_s,
                  sim=SimCfg(control_dt=spec.control_dt), randomization=spec.randomization or RandomizationCfg(),
                  task_cfgs={t.name: TASKS[t.name].cfg_from_params(t.params) for t in spec.tasks
                             if t.params and t.name in TASKS})
