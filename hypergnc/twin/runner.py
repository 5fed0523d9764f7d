"""``hypergnc twin run``: fly an exported bundle on the MuJoCo twin, with ``hypergnc eval``'s tasks and metrics.

Task mode: a ``MultiTaskEnv`` with one task draws the episodes (starts, goals, obstacles, randomization) and
computes the observations, rewards and metrics exactly as in ``hypergnc eval``, but its physics step is replaced by
one MuJoCo twin per episode (the env's state tensors are overwritten with the twin's state after every step, and
every reset is copied into the twins). The policy is the bundle through ``hypergnc.runtime.Policy`` (NumPy).
Mission mode: the phases of a mission file, flown on one twin (``hypergnc.demo``'s bookkeeping).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def baked_task_embedding(policy, task: str) -> tuple[float, ...] | None:
    """The embedding a compact or int8 bundle flies ``task`` at (the task's range mean, baked at export); None for a
    full bundle (it flies any embedding of the range). ValueError when the bundle did not bake the task."""
    net = policy.network
    if not getattr(net, "compact", False):
        return None
    spec_task = next((t for t in policy.spec.tasks if t.name == task), None)
    emb = None if spec_task is None else tuple(float(x) for x in spec_task.embedding_mean())
    if emb is None or not any(np.allclose(row, emb, atol=1e-6) for row in np.asarray(net.embeddings)):
        raise ValueError(f"this {'int8' if policy.quantized else 'compact'} bundle did not bake task {task!r} (it "
                         f"flies: {', '.join(t.name for t in policy.spec.tasks)})")
    return emb


def _env_for_bundle(bundle: Path, task: str, episodes: int, seed: int, embedding=None):
    """``hypergnc eval``'s env for one task of the bundle's policy, rebuilt from its spec (``env_cfg_from_spec``;
    with the evaluation settings of ``evaluation_cfg``), uncompiled: the twin replaces its physics. ``embedding``:
    every episode at this one (a compact or int8 bundle's baked one) instead of draws from the task's range."""
    import dataclasses

    from hypergnc.envs import MultiTaskEnv
    from hypergnc.envs.config import env_cfg_from_spec, evaluation_cfg
    from hypergnc.runtime import Policy

    env_cfg = evaluation_cfg(env_cfg_from_spec(Policy.load(bundle).spec), task, episodes, seed,
                             embedding_override=embedding)
    return MultiTaskEnv(dataclasses.replace(env_cfg, sim=dataclasses.replace(env_cfg.sim, compile=False)))


class _TwinBackedSim:
    """Replaces env.sim.step: MuJoCo twins integrate, the torch tensors are overwritten with their state."""

    def __init__(self, env) -> None:
        from hypergnc.twin.sim import Twin

        self.env = env
        self.sim = env.sim
        self.Twin = Twin
        self.twins: list = [None] * env.num_envs
        self.sim.step = self.step
        self.contacts = np.zeros(env.num_envs, dtype=np.int64)
        self.sync_all()

    def _obstacles(self, i):
        task = self.env.tasks[0]
        if not hasattr(task, "field"):
            return None
        f = task.field
        act = f.active[i].cpu().numpy()
        return [(p, float(r)) for p, r, a in zip(f.pos_w[i].cpu().numpy(), f.radius[i].cpu().numpy(), act) if a]

    def sync(self, i: int) -> None:
        s = self.sim
        twin = self.Twin(s.robot, mass=float(s.mass[i, 0]), com_b=s.com_offset_b[i].cpu().numpy(),
                         thrust_scale=s.thrust_scale[i].cpu().numpy(), ext_force_w=s.ext_force_w[i].cpu().numpy(),
                         ext_torque_b=s.ext_torque_b[i].cpu().numpy(), obstacles=self._obstacles(i), walls=False)
        att = s.quat_w[i].cpu().numpy() if s.dof == 6 else float(s.yaw[i])
        twin.set_state(s.pos_w[i].cpu().numpy(), att, s.lin_vel_w[i].cpu().numpy(), s.ang_vel_b[i].cpu().numpy())
        self.twins[i] = twin

    def sync_all(self) -> None:
        for i in range(self.env.num_envs):
            self.sync(i)

    def step(self, actions) -> None:
        import torch

        s = self.sim
        thrust = s.thrust_from_actions(actions.to(s.dtype))  # counts non-finite rows, sets s.thrust for rewards
        s.thrust.copy_(thrust)
        cmd = actions.detach().cpu().numpy()
        for i, twin in enumerate(self.twins):
            twin.step(np.nan_to_num(cmd[i], nan=0.0), s.cfg.control_dt)
            pos, att, vel, rate = twin.state()
            self.contacts[i] += twin.contacts() > 0
            s.pos_w[i] = torch.as_tensor(pos, dtype=s.dtype)
            if s.dof == 6:
                s.quat_w[i] = torch.as_tensor(att, dtype=s.dtype)
            else:
                s.yaw[i] = float(att)
            s.lin_vel_w[i] = torch.as_tensor(vel, dtype=s.dtype)
            s.ang_vel_b[i] = torch.as_tensor(rate, dtype=s.dtype)


def run_task(bundle: str | Path, task: str, episodes: int = 4, seed: int = 0, record: bool = False,
             progress=None, physics: str = "twin") -> dict:
    """``physics="twin"``: MuJoCo integrates; ``"sim"``: the env's own torch simulator (the bundle through the
    NumPy runtime in the training physics: the shipped models' regression check)."""
    import torch

    from hypergnc.runtime import Policy

    bundle = Path(bundle)
    baked = baked_task_embedding(Policy.load(bundle), task)  # a compact/int8 bundle: its one embedding per task
    env = _env_for_bundle(bundle, task, episodes, seed, baked)
    policies = [Policy.load(bundle) for _ in range(env.num_envs)]
    if baked is not None:
        for p in policies:
            p.set_embedding(baked)
    obs = env.reset()
    if physics not in ("twin", "sim"):
        raise ValueError(f"physics must be 'twin' or 'sim', got {physics!r}")
    backed = _TwinBackedSim(env) if physics == "twin" else None
    traj = {"pos": [], "actions": []}  # every episode: (T, episodes, ...), NaN after an episode ended
    goal = None
    t = env.tasks[0]
    for name in ("goal_pos_w", "goals_pos_w"):
        if hasattr(t, name):
            goal = getattr(t, name).cpu().numpy().copy()  # (episodes, [goals,] dims)
    obstacles = [backed._obstacles(i) for i in range(env.num_envs)] if backed else None
    alive = np.ones(env.num_envs, dtype=bool)
    for step in range(env.max_episode_length):
        o = obs["policy"].cpu().numpy().astype(np.float64)
        e = obs["embedding"].cpu().numpy().astype(np.float64)
        actions = np.zeros((env.num_envs, env.num_actions))
        for i, p in enumerate(policies):
            if baked is None:
                p.set_embedding(np.clip(e[i], 0.0, 1.0))
            actions[i] = p.act(o[i])
        if record and alive.any():
            pos = env.sim.pos_w.cpu().numpy().astype(np.float64)
            pos[~alive] = np.nan
            acts = actions.copy()
            acts[~alive] = np.nan
            traj["pos"].append(pos)
            traj["actions"].append(acts)
            if backed and alive[0]:
                traj.setdefault("states", []).append(backed.twins[0].state())  # the video: the first episode
        obs, _, dones, _ = env.step(torch.as_tensor(actions, dtype=torch.float32))
        done = dones.cpu().numpy().astype(bool)
        alive &= ~done
        for i in np.flatnonzero(done if backed else []):
            backed.sync(i)  # the env reset this episode: copy its new start into the twin
        if progress:
            progress(step, env.max_episode_length)
        if not alive.any():
            break
    metrics = {k: v.cpu().numpy() for k, v in env.first_episode_metrics[task].items()}
    out = {"task": task, "episodes": env.num_envs,
           "metrics": {k: float(v.mean()) for k, v in metrics.items()}
           | {f"{k}_std": float(v.std()) for k, v in metrics.items()},
           "return": float(env.first_episode_return.mean()),
           "contacts": int(backed.contacts.sum()) if backed else None, "physics": physics}
    if record:
        out["trajectory"] = {"pos": np.array(traj["pos"]), "actions": np.array(traj["actions"]), "goal": goal,
                             "states": traj.get("states", []),
                             "obstacles": obstacles}
    return out


def run_mission(bundle: str | Path, phases_raw: list[dict] | None, seed: int = 0, randomize: bool = True,
                record: bool = False, echo=print) -> dict:
    """A mission on one twin: per-phase final errors, as ``hypergnc demo`` reports them (the same loop:
    ``runtime.mission.fly_phases``)."""
    from hypergnc.randomization import bundle_randomization
    from hypergnc.runtime import Policy
    from hypergnc.runtime.mission import MissionRunner, default_mission, fly_phases, parse_phases
    from hypergnc.twin.plant import TwinPlant

    policy = Policy.load(bundle)
    spec = policy.spec
    runner = MissionRunner(spec, parse_phases(phases_raw or default_mission(spec), spec))
    plant = TwinPlant(spec.robot, seed, bundle_randomization(bundle) if randomize else False, dt=spec.control_dt)

    def report(k, phase, r):
        echo(f"phase {k + 1} {r['task']:18s} " + ", ".join(f"{key} {r[key]:.3f}" for key in ("e_p", "e_o", "e_v")
                                                              if key in r)
             + (f", goals {r['goals_reached']}/{r['goals']}" if "goals" in r else ""))

    results, traj = fly_phases(policy, runner, plant, record, report)
    out = {"phases": results, "bundle": str(bundle), "randomization": {k: np.asarray(v).tolist() for k, v in
                                                                       plant.params.items()}}
    if record:
        out["trajectory"] = {"pos": np.array(traj["pos"]), "actions": np.array(traj["actions"]),
                             "goal": np.array(traj["goals"]) if traj["goals"] else None, "obstacles": None,
                             "states": traj["states"]}
    return out


def plot_trajectory(traj: dict, title: str, path: str | Path, dt: float) -> Path:
    """Every episode's path (one colour each; the platform in x-y, Int-Ball2 in top, front and side views) with its
    goals and obstacles, and each episode's thruster commands in its own strip below, on one time axis.

    ``traj``: ``pos`` (T, dims) or (T, episodes, dims), ``actions`` likewise, NaN after an episode ended; ``goal``
    (episodes, [goals,] dims) or one goal; ``obstacles`` one [(centre, radius), ...] list per episode (or one)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hypergnc.plots import draw_obstacles, draw_path, thruster_image, trajectory_axes

    pos, acts = np.asarray(traj["pos"], dtype=float), np.asarray(traj["actions"], dtype=float)
    if pos.ndim == 2:
        pos, acts = pos[:, None], acts[:, None]
    episodes, dims = pos.shape[1], pos.shape[2]
    goal = traj.get("goal")
    goals = None if goal is None else np.asarray(goal, dtype=float).reshape(-1, dims) if episodes == 1 \
        else np.asarray(goal, dtype=float).reshape(episodes, -1, dims)
    obstacles = traj.get("obstacles")
    if obstacles is not None and episodes == 1 and (not obstacles or not isinstance(obstacles[0], list)):
        obstacles = [obstacles]
    colors = plt.get_cmap("tab10")
    width = 6.5 if dims == 2 else 14.0
    fig = plt.figure(figsize=(width, 5.0 + 0.55 * episodes))
    grid = fig.add_gridspec(2, 1, height_ratios=[5.0, 0.55 * episodes + 0.4], hspace=0.3)
    views = trajectory_axes(fig, grid[0, 0], dims)
    for i in range(episodes):
        p = pos[:, i][~np.isnan(pos[:, i, 0])]
        if not len(p):
            continue
        c = colors(i % 10)
        draw_path(views, p, lw=1.2, color=c, label=f"episode {i + 1}")
        draw_path(views, p[:1], "o", ms=4, color=c)
        if goals is not None:
            g = goals if episodes == 1 else goals[i]
            draw_path(views, np.atleast_2d(g), "*", ms=11, color=c, markeredgecolor="k", markeredgewidth=0.5)
        if obstacles is not None and i < len(obstacles):
            draw_obstacles(views, obstacles[i], plt, color=c if episodes > 1 else None)
    views[0][0].plot([], [], "ko", ms=4, label="start")
    if goals is not None:
        views[0][0].plot([], [], "k*", ms=9, label="goal(s)")
    views[0][0].legend(loc="best", fontsize=7, ncol=2 if episodes > 4 else 1)
    fig.suptitle(title)
    strips = grid[1, 0].subgridspec(episodes, 1, hspace=0.08)
    t_end = max(len(acts) * dt, dt)
    for i in range(episodes):
        ax = fig.add_subplot(strips[i, 0])
        a = acts[:, i][~np.isnan(acts[:, i, 0])]
        if len(a):
            thruster_image(ax, a, 0.0, len(a) * dt, colorbar=False)
        ax.set_xlim(0.0, t_end)
        ax.set_yticks([])
        ax.set_ylabel(f"ep {i + 1}", fontsize=7, rotation=0, ha="right", va="center")
        if i == 0:
            ax.set_title("thruster commands (one row per thruster; dark 0, bright 1)", fontsize=9)
        if i < episodes - 1:
            ax.set_xticklabels([])
        else:
            ax.set_xlabel("time [s]")
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def render_video(bundle: str | Path, traj_states: list, robot_name: str, path: str | Path, fps: int = 5):
    """Offscreen video of recorded states; returns None with a reason when no GL context can be made."""
    import os
    import warnings

    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco

        from hypergnc.robots import load_robot
        from hypergnc.twin.sim import Twin

        twin = Twin(load_robot(robot_name))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            renderer = mujoco.Renderer(twin.model, 480, 640)
    except Exception as exc:  # noqa: BLE001 - no EGL/OSMesa/GLFW: skip with a message
        return None, (f"video skipped: no OpenGL context ({type(exc).__name__}: {exc}). Set MUJOCO_GL to a "
                      "backend this machine has: egl (a GPU), osmesa (CPU only: apt install libosmesa6) or glfw "
                      "(a display)")
    frames = []
    for pos, att, vel, rate in traj_states:
        twin.set_state(pos, att, vel, rate)
        renderer.update_scene(twin.data)
        frames.append(renderer.render())
    try:
        import imageio.v2 as imageio

        imageio.mimsave(str(path), frames, fps=fps)
    except Exception as exc:  # noqa: BLE001
        return None, f"video skipped: cannot write {path} ({exc}; pip install imageio[ffmpeg])"
    return Path(path), None
