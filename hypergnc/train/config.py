"""Training configuration: typed dataclasses, method presets, ``-o key=value`` overrides, YAML round trip."""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field

import yaml

from hypergnc.envs import EnvCfg
from hypergnc.errors import ConfigError
from hypergnc.robots import DEFAULT_ROBOT, ROBOTS
from hypergnc.sim import RandomizationCfg, SimCfg
from hypergnc.tasks import POSE_TASK, TRAINING_TASKS
from hypergnc.train.methods import METHODS


@dataclass
class PPOCfg:
    """PPO hyper-parameters [paper appendix; the authors' agent configs in snt-spacer/Hyper-GNC]."""

    learning_rate: float = 2e-3
    """Initial Adam learning rate; adapted by the KL schedule."""
    schedule: str = "adaptive"
    """'adaptive' (lr ÷1.5 above 2×desired_kl, ×1.5 below ½) or 'fixed'."""
    desired_kl: float = 0.01
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    use_clipped_value_loss: bool = True
    entropy_coef: float = 0.005
    """Entropy bonus (paper 0.005; some reference configs 0.01)."""
    max_grad_norm: float = 1.0
    advantage_normalization: str = "task"
    """'task': normalize advantages within each task's envs (balance across reward scales); 'batch': over the whole
    batch (rsl_rl's default). See hypergnc/train/balance.py and docs/learning.md."""


@dataclass
class ModelCfg:
    """Network sizes and the hypernetwork's options [paper §Context-Aware Weight Modulation; snt-spacer/Hyper-GNC]."""

    actor_hidden: tuple[int, ...] = (32, 32)
    critic_hidden: tuple[int, ...] = (256, 256)
    actor_activation: str = "tanh"
    critic_activation: str = "elu"
    generator_hidden: tuple[int, ...] = (64, 64)
    """Hidden sizes of each adaptive layer's own generator MLP."""
    generator_activation: str = "elu"
    obs_normalization: bool = True
    gaussian_init_std: float = 0.5
    """Initial std of the Gaussian head (Floating Platform)."""


@dataclass
class TrainCfg:
    recipe: str = ""
    """The named recipe this config was built from (hypergnc/train/recipes.py); '' for a method preset."""
    method: str = "hypergnc"
    """One of METHODS."""
    robot: str = DEFAULT_ROBOT
    num_steps_per_env: int = 16
    """Rollout length per iteration."""
    iterations: int = 4000
    save_interval: int = 50
    """Checkpoint every this many iterations (and at the end, and on Ctrl-C)."""
    seed: int = 0
    curriculum_iterations: int = 0
    """Iterations over which the obstacle curriculum ramps (0: the whole run)."""
    random_episode_start: bool = True
    """Start training with random episode lengths (as rsl_rl's init_at_random_ep_len) so that the envs' episodes do
    not all end on the same step."""
    probe_interval: int = 0
    """Every this many iterations, fly ``probe_tasks`` as ``hypergnc eval`` does (``probe_episodes`` episodes
    each, deterministic actions, the same starts every time) and log their metrics as ``probe/<task>/<metric>``;
    0: off. The zero-shot compositions are never trained, so nothing else in the log shows them, and they drift
    between checkpoints while the trained tasks improve (docs/learning.md, "the decoy in a quarter"). The probe
    uses its own envs and random streams: the training itself is unchanged by it. Cost: about 5 s a probe for the
    three zero-shot tasks at 32 episodes on 2 CPU cores (4 % of Int-Ball2's training time at an interval of 50)."""
    probe_episodes: int = 32
    probe_tasks: tuple[str, ...] = ()
    """Tasks the probe flies (default: the zero-shot tasks)."""
    compile_models: bool = False
    """torch.compile the actor's and critic's networks (see hypergnc/train/precision.py; ~30 s of compiling)."""
    precision: str = "auto"
    """'fp32', 'bf16' (hidden layers and generators under bf16 autocast; output layers, distributions, losses,
    normalizers and optimizer in fp32) or 'auto' (bf16 where the CPU/GPU has native bf16 matrix units)."""
    logger: str = "tensorboard"
    """Where the training scalars go, through rsl_rl's writers: 'tensorboard' (the run's tensorboard/ folder),
    'wandb' or 'neptune' (rsl_rl's WandbLogWriter / NeptuneLogWriter: the same TensorBoard folder and a W&B or
    Neptune run named after the run folder, project ``logger_project``). Without a network: ``WANDB_MODE=offline``
    writes the W&B run under the run folder (``wandb sync`` uploads it later). Tags follow rsl_rl's
    (``Loss/*``, ``Perf/*``, ``Train/mean_reward``; the env's keys that hold a '/' as they are)."""
    logger_project: str = "hypergnc"
    env: EnvCfg = field(default_factory=EnvCfg)
    ppo: PPOCfg = field(default_factory=PPOCfg)
    model: ModelCfg = field(default_factory=ModelCfg)


LOGGERS = ("tensorboard", "wandb", "neptune")
PAPER_PARAMETERS = {"hypergnc": 128_737, "mtrl": 79_473, "multicritic": 309_876, "single": 74_289}


def preset(method: str, robot: str = DEFAULT_ROBOT, task: str | None = None) -> TrainCfg:
    """The configuration of a method on a robot (single: one task, ``POSE_TASK`` by default)."""
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    if robot not in ROBOTS:
        raise ConfigError(f"unknown robot {robot!r}; choose {' or '.join(ROBOTS)}")
    tasks = TRAINING_TASKS
    if method == "single" or task is not None:
        tasks = (task or POSE_TASK,)
    env = EnvCfg(robot=robot, tasks=tasks, envs_per_task=4096 // len(tasks) if len(tasks) <= 4 else 1024)
    # The robot file's default randomization (the platform: the paper's deployed policy's).
    env.randomization = RandomizationCfg(**ROBOTS[robot]().training_randomization)
    return TrainCfg(method=method, robot=robot, env=env)


def rsl_rl_cfg(cfg: TrainCfg, continuous: bool, multi_gpu: dict | None = None) -> dict:
    """The rsl_rl train config dict of a hypergnc TrainCfg."""
    m, mc = METHODS[cfg.method], cfg.model
    if continuous:
        dist = {"class_name": "hypergnc.train.models:ClosedFormBeta", "action_range": (0.0, 1.0)}
    else:
        dist = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": mc.gaussian_init_std}
    hyper_kw = dict(generator_hidden=list(mc.generator_hidden), generator_activation=mc.generator_activation)
    if m["actor"] == "hyper":
        actor = dict(class_name="hypergnc.train.models:HyperModel", **hyper_kw)
    else:
        actor = dict(class_name="rsl_rl.models:MLPModel")
    actor.update(hidden_dims=list(mc.actor_hidden), activation=mc.actor_activation,
                 obs_normalization=mc.obs_normalization, distribution_cfg=dist)
    critic_class = {"mlp": "rsl_rl.models:MLPModel", "multi": "hypergnc.train.models:MultiCriticModel",
                    "hyper": "hypergnc.train.models:HyperModel"}[m["critic"]]
    critic = dict(class_name=critic_class, hidden_dims=list(mc.critic_hidden), activation=mc.critic_activation,
                  obs_normalization=mc.obs_normalization)
    if m["critic"] == "hyper":
        critic.update(hyper_kw)
    alg_class = "hypergnc.train.pcgrad:PCGradPPO" if m["alg"] == "pcgrad" else "hypergnc.train.balance:BalancedPPO"
    p = cfg.ppo
    algorithm = dict(class_name=alg_class, learning_rate=p.learning_rate, schedule=p.schedule,
                     desired_kl=p.desired_kl, num_learning_epochs=p.num_learning_epochs,
                     num_mini_batches=p.num_mini_batches, clip_param=p.clip_param, gamma=p.gamma, lam=p.lam,
                     value_loss_coef=p.value_loss_coef, use_clipped_value_loss=p.use_clipped_value_loss,
                     entropy_coef=p.entropy_coef, max_grad_norm=p.max_grad_norm,
                     advantage_normalization=p.advantage_normalization)
    return {
        "algorithm": algorithm,
        "actor": actor,
        "critic": critic,
        "obs_groups": {"actor": ["policy", *m["actor_obs"]], "critic": ["policy", *m["critic_obs"]]},
        "num_steps_per_env": cfg.num_steps_per_env,
        "multi_gpu": multi_gpu,
    }


# ----------------------------------------------------------------------------- overrides
def _field_types(obj) -> dict[str, typing.Any]:
    return typing.get_type_hints(type(obj))


def _convert(text: str, kind, key: str):
    origin = typing.get_origin(kind)
    args = typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        if text.lower() in ("none", "null") and type(None) in args:
            return None
        kinds = [a for a in args if a is not type(None)]
        return _convert(text, kinds[0], key)
    try:
        if kind is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if kind is int:
            return int(text)
        if kind is float:
            return float(text)
        if kind is str:
            return text
        if origin is tuple:
            inner = args[0] if args else str
            parts = [p for p in text.strip("()[] ").split(",") if p.strip()]
            # YAML-style quoted items ('a', "b") read as the strings inside the quotes
            return tuple(_convert(p.strip().strip("'\""), inner, key) for p in parts)
    except ValueError:
        raise ConfigError(f"-o {key}: cannot read {text!r} as {getattr(kind, '__name__', kind)}") from None
    raise ConfigError(f"-o {key}: this field cannot be set from the command line")


def apply_override(cfg: TrainCfg, assignment: str) -> None:
    """Apply 'a.b.c=value' to cfg, type-checked; unknown keys are an error naming the key."""
    if "=" not in assignment:
        raise ConfigError(f"-o {assignment!r}: expected key=value")
    key, value = assignment.split("=", 1)
    parts = key.strip().split(".")
    if parts == ["env", "curriculum_steps"]:  # derived by the runner: an override would be silently replaced
        raise ConfigError(f"-o {key.strip()}: the runner sets it from curriculum_iterations (per-env steps = "
                          "num_steps_per_env x curriculum_iterations); set -o curriculum_iterations=N instead")
    obj = cfg
    for i, name in enumerate(parts):
        if isinstance(obj, dict) and parts[i - 1] == "task_cfgs":  # env.task_cfgs.TASK.field: the task's config
            from hypergnc.tasks import TASKS

            if name not in TASKS:
                raise ConfigError(f"-o {key}: unknown task {name!r} (tasks: {', '.join(TASKS)})")
            if obj.get(name) is None:
                obj[name] = TASKS[name].cfg_cls()
            if i == len(parts) - 1:
                raise ConfigError(f"-o {key}: is a section; set one of its fields")
            obj = obj[name]
            continue
        if not dataclasses.is_dataclass(obj):
            raise ConfigError(f"-o {key}: {'.'.join(parts[:i])} is not a config section")
        hints = _field_types(obj)
        if name not in hints:
            known = ", ".join(f.name for f in dataclasses.fields(obj))
            where = ".".join(parts[:i]) or "top level"
            raise ConfigError(f"-o {key}: unknown key {name!r} in {where} (known: {known})")
        if i == len(parts) - 1:
            if dataclasses.is_dataclass(getattr(obj, name)) or name == "task_cfgs":
                raise ConfigError(f"-o {key}: is a section; set one of its fields")
            setattr(obj, name, _convert(value.strip(), hints[name], key))
        else:
            obj = getattr(obj, name)


# ----------------------------------------------------------------------------- YAML
def to_dict(cfg) -> dict:
    """The config as plain data; ``env.task_cfgs`` as each set task's full parameters (tasks not set: defaults)."""
    def clean(v):
        if dataclasses.is_dataclass(v):
            return {f.name: clean(getattr(v, f.name)) for f in dataclasses.fields(v)
                    if not (f.name == "task_cfgs" and not getattr(v, f.name))}
        if isinstance(v, (tuple, list)):
            return [clean(x) for x in v]
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        return v

    return clean(cfg)


def to_yaml(cfg) -> str:
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)


def from_dict(cls, data: dict):
    """Rebuild a dataclass tree from ``to_dict`` output; unknown keys are an error."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    names = {f.name for f in dataclasses.fields(cls)}
    for k, v in (data or {}).items():
        if k not in names:
            raise ConfigError(f"config: unknown key {k!r} in {cls.__name__}")
        kind = hints[k]
        if k == "task_cfgs" and cls.__name__ == "EnvCfg":
            from hypergnc.tasks import TASKS

            unknown = set(v or {}) - set(TASKS)
            if unknown:
                raise ConfigError(f"config: env.task_cfgs names unknown task(s) {', '.join(sorted(unknown))}")
            try:
                kwargs[k] = {name: TASKS[name].cfg_from_params(params) for name, params in (v or {}).items()}
            except ValueError as exc:
                raise ConfigError(f"config: env.task_cfgs: {exc}") from None
        elif dataclasses.is_dataclass(kind):
            kwargs[k] = from_dict(kind, v)
        elif typing.get_origin(kind) in (typing.Union, types.UnionType) and v is not None:
            inner = [a for a in typing.get_args(kind) if a is not type(None)][0]
            kwargs[k] = from_dict(inner, v) if dataclasses.is_dataclass(inner) else (
                tuple(v) if isinstance(v, list) else v)
        elif isinstance(v, list):
            kwargs[k] = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        else:
            kwargs[k] = v
    return cls(**kwargs)


# Keys of configs written before the training-only options moved into ``env.augment`` (and before four options that
# were never on in a shipped model were removed; their records are in docs/learning.md): old keys move, removed ones
# are accepted at their old defaults (off) only.
_MOVED_TO_AUGMENT = ("priority_rewards", "embedding_active_low", "embedding_train_ranges", "observation_decoys",
                     "obstacle_free_episodes")
_REMOVED = {"env": {"embedding_held_share": 0.0, "embedding_noise": 0.0},
            "model": {"modulation_penalty": 0.0, "head_scaling": "none"}}


def migrate(data: dict) -> dict:
    """A config dict of an older hypergnc in today's layout, or a ConfigError naming an option that was on and no
    longer exists."""
    data = dict(data or {})
    env = dict(data.get("env") or {})
    augment = dict(env.get("augment") or {})
    for key in _MOVED_TO_AUGMENT:
        if key in env:
            augment[key] = env.pop(key)
    if augment:
        env["augment"] = augment
    for section, removed in _REMOVED.items():
        values = env if section == "env" else dict(data.get(section) or {})
        for key, off in removed.items():
            if key in values:
                value = values.pop(key)
                if value != off:
                    raise ConfigError(f"config: {section}.{key} = {value!r} was removed (it was only ever an "
                                      "experiment; see docs/learning.md); this hypergnc cannot train or rebuild it")
        if section == "model" and "model" in data:
            data["model"] = values
    if "env" in data:
        data["env"] = env
    return data


def load_yaml(text: str) -> TrainCfg:
    return from_dict(TrainCfg, migrate(yaml.safe_load(text)))


__all__ = ["METHODS", "PAPER_PARAMETERS", "ConfigError", "ModelCfg", "PPOCfg", "SimCfg", "TrainCfg",
           "apply_override", "from_dict", "load_yaml", "preset", "rsl_rl_cfg", "to_yaml"]
