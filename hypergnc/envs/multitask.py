"""The multitask vectorized environment (rsl_rl ``VecEnv``).

One ``RigidBodySim`` holds every environment; tasks own contiguous blocks (4 × 1024 by default, any split, a single
task allowed). Each step: thruster commands → physics → each task's reward, termination and metrics → episode
bookkeeping → auto-reset of the finished envs → embeddings → observations.

Resets gather the finished envs by index (``nonzero``): on the CPU that is free, on CUDA it is one small host sync
per step; the rest of ``step`` never syncs.

Observation groups (TensorDict): ``policy`` and ``critic`` (the aligned observation, PolicySpec layout),
``embedding`` (N, 5) semantic embedding, ``task_id`` (N, num_tasks) one-hot.
"""

from __future__ import annotations

from typing import Any

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from hypergnc.envs.augment import STATE as AUGMENT_STATE
from hypergnc.envs.augment import Augmentations
from hypergnc.envs.config import EnvCfg, RobotRewardCfg, build_spec
from hypergnc.errors import ConfigError
from hypergnc.robots import load_robot
from hypergnc.sim import RigidBodySim
from hypergnc.spec import EMBEDDING_DIMS
from hypergnc.tasks import MEAN, SUCCESS, TASKS
from hypergnc.tasks.base import TaskContext, load_tensor_state, tensor_state
from hypergnc.tasks.geometry import Geometry

ENV_COUNTERS = ("common_step_counter", "_next_embedding_id")  # plain ints the exact resume keeps
# Tensors the env builds from its config (the training draw ranges, the priority references, the task layout):
# never saved, and skipped in older checkpoints that hold them, so that a run resumed with a changed config (a
# fine-tune switching on embedding_active_low or embedding_train_ranges) trains with the new config, not the old one.
ENV_CONFIG_TENSORS = ("emb_low", "emb_high", "priority_ref", "task_index", "task_one_hot", "_reaction_axes",
                      "_embedding_held", "priority")


class MultiTaskEnv(VecEnv):
    def __init__(self, cfg: EnvCfg, device: str | torch.device = "cpu") -> None:
        if not cfg.tasks:
            raise ConfigError("env.tasks: at least one task is needed")
        for t in cfg.tasks:
            if t not in TASKS:
                raise ConfigError(f"env.tasks: unknown task {t!r}; known: {', '.join(TASKS)}")
        if len(set(cfg.tasks)) != len(cfg.tasks):
            raise ConfigError("env.tasks: a task is listed twice")
        if cfg.envs_per_task < 1:
            raise ConfigError(f"env.envs_per_task must be >= 1, got {cfg.envs_per_task}")
        if cfg.embedding_sampling not in ("step", "episode"):
            raise ConfigError(f"env.embedding_sampling must be 'step' or 'episode', got {cfg.embedding_sampling!r}")
        self.cfg = cfg
        self.device = torch.device(device)
        self.robot = load_robot(cfg.robot)
        self.spec = build_spec(cfg)
        self.task_names = tuple(cfg.tasks)
        self.num_tasks = len(self.task_names)
        self.num_envs = cfg.envs_per_task * self.num_tasks
        self.num_actions = self.robot.num_thrusters
        self.max_episode_length = round(cfg.episode_length_s / cfg.sim.control_dt)
        self.sim = RigidBodySim(self.robot, self.num_envs, cfg.sim, cfg.randomization, self.device, seed=cfg.seed)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(cfg.seed + 1)
        self.geo = Geometry(self.robot.dof, self.generator, self.device)
        self.robot_reward = cfg.robot_reward or RobotRewardCfg.for_robot(cfg.robot)
        # Signed rotor axes: thrust (N, n) @ this = net rotor reaction torque direction sum (N, 3).
        pol = torch.tensor(self.robot.reaction_polarity or [0.0] * self.robot.num_thrusters, device=self.device)
        self._reaction_axes = pol.unsqueeze(-1) * torch.tensor(self.robot.thruster_dir_b, device=self.device)
        slots = {s.name: s for s in self.spec.obs_slots}
        self.obs_dim = self.spec.obs_dim
        kw = dict(device=self.device)
        n = self.num_envs
        # Tasks and their blocks.
        self.tasks = []
        self.blocks: list[slice] = []
        self.task_index = torch.empty(n, dtype=torch.long, **kw)
        emb_low = torch.empty(n, len(EMBEDDING_DIMS), **kw)
        emb_high = torch.empty(n, len(EMBEDDING_DIMS), **kw)
        for i, name in enumerate(self.task_names):
            start, stop = i * cfg.envs_per_task, (i + 1) * cfg.envs_per_task
            ctx = TaskContext(self.sim, start, stop, self.geo, slots, self.robot.radius, cfg.num_next_goals,
                              cfg.num_obstacles_observed, cfg.obstacle_range)
            task_cls, cfg_cls = TASKS[name].task_cls, TASKS[name].cfg_cls
            self.tasks.append(task_cls(cfg.task_cfgs.get(name) or cfg_cls(), ctx))
            self.blocks.append(slice(start, stop))
            self.task_index[start:stop] = i
            ts = self.spec.task(name)
            emb_low[start:stop] = torch.tensor(ts.embedding_low, **kw)
            emb_high[start:stop] = torch.tensor(ts.embedding_high, **kw)
        # Buffers.
        self.obs_buf = torch.zeros(n, self.obs_dim, **kw)
        self.reward_buf = torch.zeros(n, **kw)
        self.terminated = torch.zeros(n, dtype=torch.bool, **kw)
        self.truncated = torch.zeros(n, dtype=torch.bool, **kw)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, **kw)
        self.prev_actions = torch.zeros(n, self.num_actions, **kw)
        self.embedding = torch.zeros(n, len(EMBEDDING_DIMS), **kw)
        self.augment = Augmentations(cfg.augment, self)
        self.emb_low, self.emb_high = self.augment.draw_ranges(emb_low, emb_high)
        # A distinct integer per distinct embedding draw (only exposed when embeddings are held per episode, so a
        # hypernet can evaluate its generators once per distinct embedding in a minibatch).
        self.embedding_id = torch.zeros(n, 1, dtype=torch.long, **kw)
        self._next_embedding_id = 0
        id_tasks = tuple(cfg.task_id_tasks) if cfg.task_id_tasks is not None else self.task_names
        self.task_one_hot = torch.zeros(n, len(id_tasks), **kw)
        for name, block in zip(self.task_names, self.blocks):
            if name in id_tasks:
                self.task_one_hot[block, id_tasks.index(name)] = 1.0
        self.episode_return = torch.zeros(n, **kw)
        # Per-task statistics of finished episodes (sums and counts, read by the trainer at log time).
        self.finished_return_sum = torch.zeros(self.num_tasks, **kw)
        self.finished_count = torch.zeros(self.num_tasks, **kw)
        # Metrics: running sums for MEAN metrics, the value of the first finished episode per env (evaluation).
        self.metric_names = {t.name: tuple(t.metric_kinds) for t in self.tasks}
        self._metric_running = {t.name: {m: torch.zeros(t.n, **kw) for m in t.metric_kinds} for t in self.tasks}
        self.first_episode_metrics = {t.name: {m: torch.full((t.n,), float("nan"), **kw) for m in t.metric_kinds}
                                      for t in self.tasks}
        self.first_episode_return = torch.full((n,), float("nan"), **kw)
        self.episodes_completed = torch.zeros(n, dtype=torch.long, **kw)
        self.common_step_counter = 0
        self.extras: dict[str, Any] = {}
        self._set_curriculum()
        self._reset_envs(torch.ones(n, dtype=torch.bool, **kw))
        self._sample_embedding(torch.ones(n, dtype=torch.bool, **kw))
        self._compute_observations()

    # ------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        # Fresh tensors: rsl_rl keeps the observation of step t until after step t+1, so handing out the internal
        # buffers (overwritten in place) would pair each action with the next state.
        obs = self.obs_buf.clone()
        groups = {"policy": obs, "critic": obs, "embedding": self.embedding.clone(), "task_id": self.task_one_hot}
        if self.cfg.embedding_sampling == "episode" or self.cfg.embedding_override is not None:
            groups["embedding_id"] = self.embedding_id.clone()
        return TensorDict(groups, batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Apply thruster commands (num_envs, num_thrusters); values outside [0, 1] are clipped."""
        actions = actions.to(self.device)
        finite = torch.isfinite(actions).all(dim=-1, keepdim=True)
        commands = torch.where(finite, actions, torch.zeros_like(actions)).clamp(0.0, 1.0)
        self.sim.step(torch.where(finite, commands, actions))  # the sim counts and zeroes non-finite rows
        log: dict[str, torch.Tensor] = {}
        self.augment.before_rewards()
        completed = None
        for task, block in zip(self.tasks, self.blocks):
            reward, terminated, terms = task.step()
            self.reward_buf[block] = reward
            self.terminated[block] = terminated
            if task.completed is not None:
                if completed is None:
                    completed = torch.zeros_like(self.terminated)
                completed[block] = task.completed
            for term, value in terms.items():
                log[f"reward/{task.name}/{term}"] = value.mean()
            running = self._metric_running[task.name]
            for m, value in task.metric_values().items():
                kind = task.metric_kinds[m]
                running[m].copy_(running[m] + value if kind == MEAN else value)
        self.reward_buf += self._robot_reward(commands, log)
        self.prev_actions.copy_(commands)
        self.episode_length_buf += 1
        self.common_step_counter += 1
        time_out = self.episode_length_buf >= self.max_episode_length
        self.truncated.copy_((time_out if completed is None else time_out | completed) & ~self.terminated)
        done = self.terminated | self.truncated
        self.episode_return += self.reward_buf
        self._record_finished(done, log)
        self._set_curriculum()
        self._reset_envs(done)
        self._sample_embedding(done)
        self._compute_observations()
        self.extras = {"time_outs": self.truncated.clone(), "log": log}
        return self.get_observations(), self.reward_buf.clone(), done, self.extras

    # ------------------------------------------------------------------ internals
    def _robot_reward(self, commands: torch.Tensor, log: dict) -> torch.Tensor:
        rc = self.robot_reward
        total = torch.zeros(self.num_envs, device=self.device)
        if rc.action_rate:
            term = rc.action_rate * ((commands - self.prev_actions) ** 2).sum(-1)
            log["reward/robot/action_rate"] = term.mean()
            total = total + term
        if self.robot.reaction_polarity and (rc.thruster_torque or rc.net_reaction_torque):
            coef = self.robot.reaction_coef
            per_rotor = coef * self.sim.thrust  # [N·m] magnitude of each rotor's reaction torque
            if rc.thruster_torque:
                term = rc.thruster_torque * per_rotor.abs().sum(-1)
                log["reward/robot/thruster_torque"] = term.mean()
                total = total + term
            if rc.net_reaction_torque:
                net = per_rotor @ self._reaction_axes
                term = rc.net_reaction_torque * torch.linalg.vector_norm(net, dim=-1)
                log["reward/robot/net_reaction_torque"] = term.mean()
                total = total + term
        return total

    def _record_finished(self, done: torch.Tensor, log: dict) -> None:
        done_f = done.float()
        self.finished_return_sum.index_add_(0, self.task_index, self.episode_return * done_f)
        self.finished_count.index_add_(0, self.task_index, done_f)
        first = done & (self.episodes_completed == 0)
        self.first_episode_return.copy_(torch.where(first, self.episode_return, self.first_episode_return))
        length = self.episode_length_buf.clamp_min(1).float()
        for task, block in zip(self.tasks, self.blocks):
            first_b = first[block]
            for m, kind in task.metric_kinds.items():
                value = self._metric_running[task.name][m]
                if kind == MEAN:
                    value = value / length[block]
                elif kind == SUCCESS:
                    value = value * 100.0
                store = self.first_episode_metrics[task.name][m]
                store.copy_(torch.where(first_b, value, store))
                # Finished episodes only (a variable-length tensor: rsl_rl's logger averages the concatenation).
                log[f"episode/{task.name}/{m}"] = value[done[block]]
            log[f"episode/{task.name}/return"] = self.episode_return[block][done[block]]
        self.episodes_completed += done.long()

    def _reset_envs(self, mask: torch.Tensor) -> None:
        # The finished envs are gathered with nonzero: free on the CPU (one host sync per step on CUDA), and
        # sampling k rows instead of a full-width masked resample takes the reset cost from ~5 ms to ~1 ms per step
        # at 4096 envs on 2 cores.
        ids = mask.nonzero().squeeze(-1)
        if ids.numel() == 0:
            return
        self.sim.randomize(ids)
        for i, (task, block) in enumerate(zip(self.tasks, self.blocks)):
            local = mask[block].nonzero().squeeze(-1)
            if local.numel() == 0:
                continue
            task.reset(local)
            self.augment.on_reset(i, local)
            for running in self._metric_running[task.name].values():
                running[local] = 0.0
        self.episode_length_buf[ids] = 0
        self.episode_return[ids] = 0.0
        self.prev_actions[ids] = 0.0

    def _sample_embedding(self, reset_mask: torch.Tensor) -> None:
        if self.cfg.embedding_override is not None:
            self.embedding.copy_(torch.tensor(self.cfg.embedding_override, device=self.device).expand_as(
                self.embedding))
            return
        u = torch.rand(self.embedding.shape, generator=self.generator, device=self.device)
        sample = self.emb_low + u * (self.emb_high - self.emb_low)
        if self.cfg.embedding_sampling == "step":
            self.embedding.copy_(sample)
        else:
            self.embedding.copy_(torch.where(reset_mask.unsqueeze(-1), sample, self.embedding))
            ids = reset_mask.nonzero().squeeze(-1)
            k = ids.numel()
            if k:
                self.embedding_id[ids, 0] = torch.arange(self._next_embedding_id, self._next_embedding_id + k,
                                                         device=self.device)
                self._next_embedding_id += k

    def set_embedding(self, embedding, task: str | None = None) -> None:
        """Override the embedding of every env (or of one task's block) from now on; None restores sampling."""
        if embedding is None:
            self.cfg.embedding_override = None
            return
        e = tuple(float(x) for x in embedding)
        if len(e) != len(EMBEDDING_DIMS) or not all(0.0 <= x <= 1.0 for x in e):
            raise ConfigError(f"embedding must be {len(EMBEDDING_DIMS)} values in [0, 1], got {embedding}")
        if task is None:
            self.cfg.embedding_override = e
            self._sample_embedding(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        else:
            block = self.blocks[self.task_names.index(task)]
            self.emb_low[block] = torch.tensor(e, device=self.device)
            self.emb_high[block] = torch.tensor(e, device=self.device)
            self.embedding[block] = torch.tensor(e, device=self.device)
        self._compute_observations()

    def _set_curriculum(self) -> None:
        steps = self.cfg.curriculum_steps
        progress = 1.0 if steps <= 0 else min(self.common_step_counter / steps, 1.0)
        for task in self.tasks:
            task.set_curriculum(progress)

    def _compute_observations(self) -> None:
        obs = self.obs_buf
        obs.zero_()
        slots = self.spec
        vel = slots.slot("vel")
        lin_vel_b = self.geo.to_body(self.sim.quat_w if self.robot.dof == 6 else self.sim.yaw, self.sim.lin_vel_w)
        obs[:, vel.offset : vel.offset + vel.size] = torch.cat((lin_vel_b, self.sim.ang_vel_b), dim=-1)
        pa = slots.slot("prev_actions")
        obs[:, pa.offset : pa.offset + pa.size] = self.prev_actions
        for task, block in zip(self.tasks, self.blocks):
            task.observe(obs[block])
        self.augment.observe(obs)

    # ------------------------------------------------------------------ helpers for trainers and evaluation
    def reset(self) -> TensorDict:
        """Reset every env (new episodes, statistics cleared)."""
        all_envs = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._reset_envs(all_envs)
        self._sample_embedding(all_envs)
        self.episodes_completed.zero_()
        self.first_episode_return.fill_(float("nan"))
        for per_task in self.first_episode_metrics.values():
            for t in per_task.values():
                t.fill_(float("nan"))
        self._compute_observations()
        return self.get_observations()

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Every tensor, generator state and counter of the env, sim and tasks (resume gives identical runs)."""
        out = {f"env.{k}": v for k, v in tensor_state(self, ENV_COUNTERS, ENV_CONFIG_TENSORS).items()}
        out.update({f"env.{k}": v for k, v in self.augment.state_dict().items()})
        out.update({f"sim.{k}": v for k, v in tensor_state(self.sim).items()})
        for task in self.tasks:
            for k, v in task.state_dict().items():  # "field.x": the task's obstacle field
                out[f"field.{task.name}.{k[6:]}" if k.startswith("field.") else f"task.{task.name}.{k}"] = v
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        groups: dict[str, dict[str, Any]] = {}
        for name, value in state.items():
            prefix, key = name.rsplit(".", 1)
            groups.setdefault(prefix, {})[key] = value
        tasks = {t.name: t for t in self.tasks}
        per_task: dict[str, dict[str, Any]] = {}
        for prefix, values in groups.items():
            kind, _, task = prefix.partition(".")
            if prefix == "env":
                load_tensor_state(self, {k: v for k, v in values.items() if k not in AUGMENT_STATE}, "env",
                                  ENV_COUNTERS, ENV_CONFIG_TENSORS)
                self.augment.load_state_dict({k: v for k, v in values.items() if k in AUGMENT_STATE})
            elif prefix == "sim":
                load_tensor_state(self.sim, values, "sim")
            elif kind in ("task", "field") and task in tasks:
                per_task.setdefault(task, {}).update(
                    {(f"field.{k}" if kind == "field" else k): v for k, v in values.items()})
            else:
                raise ConfigError(f"env state: {prefix!r} does not belong to this env (different tasks or robot?)")
        for task, values in per_task.items():
            tasks[task].load_state_dict(values)

    def pop_episode_stats(self) -> dict[str, float]:
        """Mean return of the episodes finished per task since the last call (host sync; call at log time)."""
        sums = self.finished_return_sum.tolist()
        counts = self.finished_count.tolist()
        self.finished_return_sum.zero_()
        self.finished_count.zero_()
        return {name: (s / c if c else float("nan")) for name, s, c in zip(self.task_names, sums, counts)}
