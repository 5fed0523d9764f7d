"""``hypergnc demo``: a shipped policy flies a mission through the NumPy runtime, in the torch simulator.

Without a shipped model (or with --scripted) the scripted PD controller docks each robot instead.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"


def shipped_bundle(robot: str) -> Path | None:
    path = MODELS_DIR / robot / "bundle"
    return path if (path / "manifest.json").exists() else None


def default_phases(spec, allow_unvalidated: bool = False, echo=print) -> list[dict]:
    """The default mission (docking -> inspection -> stabilization) for a bundle of ``spec``. Without
    ``allow_unvalidated`` the phases whose task the bundle does not mark validated are left out, and ``echo`` names
    them and how to fly them: a phase is never dropped silently."""
    from hypergnc.runtime.mission import default_mission

    full = default_mission(spec)
    if allow_unvalidated:
        return full
    kept = default_mission(spec, validated_only=True)
    left = [p["task"] for p in full if p not in kept]
    if left:
        echo(f"default mission: {' -> '.join(p['task'] for p in kept)}; left out: {', '.join(left)} (not "
             "validated in this bundle; --allow-unvalidated flies the whole mission)")
    return kept


def fly_mission(bundle: str | Path, phases_raw: list[dict] | None = None, seed: int = 0, echo=print,
                randomize: bool = True, allow_unvalidated: bool = False) -> dict:
    """Fly a mission with the runtime Policy on a torch-simulated robot; per-phase final errors."""
    import torch

    from hypergnc.randomization import bundle_randomization
    from hypergnc.robots import load_robot
    from hypergnc.runtime import Policy
    from hypergnc.runtime.mission import MissionRunner, parse_phases
    from hypergnc.runtime.observation import RobotState
    from hypergnc.sim import RandomizationCfg, RigidBodySim, SimCfg

    policy = Policy.load(bundle)
    spec = policy.spec
    phases_raw = phases_raw or default_phases(spec, allow_unvalidated, echo)
    runner = MissionRunner(spec, parse_phases(phases_raw, spec, allow_unvalidated=allow_unvalidated))
    robot = load_robot(spec.robot)
    dr = bundle_randomization(bundle) if randomize else RandomizationCfg()  # as the policy was trained
    sim = RigidBodySim(robot, 1, SimCfg(control_dt=spec.control_dt), dr, seed=seed, dtype=torch.float64)
    sim.randomize(sim.all_envs)
    prev = np.zeros(spec.action.num_thrusters)
    echo(policy.describe())

    def state():
        att = sim.quat_w[0].numpy() if spec.dof == 6 else float(sim.yaw[0])
        return RobotState(sim.pos_w[0].numpy(), att, sim.lin_vel_w[0].numpy(), sim.ang_vel_b[0].numpy())

    results = []
    for k, phase in enumerate(runner.phases):
        emb = runner.start(k)
        policy.set_embedding(emb)
        steps = runner.phase_steps()
        fired = 0.0
        for _ in range(steps):
            obs, _ = runner.observe(state(), prev)
            cmd = policy.act(obs)
            fired += float(cmd.sum())
            sim.step(torch.as_tensor(cmd).unsqueeze(0))
            prev = cmd
        st = state()
        r = runner.result((st.pos_w, st.att, st.lin_vel_w, st.ang_vel_b))
        r.pop("phase")
        r.update(duration_s=phase.duration_s, embedding=list(emb), mean_active_thrusters=fired / steps)
        results.append(r)
        detail = ", ".join(f"{key} {value:.3f}" for key, value in r.items() if key in
                           ("e_p", "e_o", "e_v", "e_w") or key == "goals_reached")
        echo(f"phase {k + 1} {r['task']:18s} {phase.duration_s:5.0f} s  embedding {np.round(emb, 2).tolist()}  "
             f"-> {detail}")
    return {"phases": results, "bundle": str(bundle)}


def run_demo(robot: str, episodes: int = 8, seed: int = 0, echo=print) -> dict:
    """The scripted PD controller docking ``episodes`` robots at once in the batched simulator."""
    from hypergnc.envs import EnvCfg, MultiTaskEnv
    from hypergnc.tasks import POSE_TASK as dock
    from hypergnc.tasks.scripted import PoseController
    env = MultiTaskEnv(EnvCfg(robot=robot, tasks=(dock,), envs_per_task=episodes, seed=seed))
    task = env.tasks[0]
    ctl = PoseController(env.robot, env.num_envs)
    echo(f"{robot}: scripted PD docking, {episodes} episodes of {env.max_episode_length} steps "
         f"({env.cfg.episode_length_s:.0f} s at {1 / env.cfg.sim.control_dt:.0f} Hz)")
    echo(f"{'t [s]':>7} {'mean e_p [m]':>13} {'max e_p [m]':>12} {'mean e_o [deg]':>15}")
    for step in range(env.max_episode_length):
        if step % 50 == 0:
            d, h = task.distance(), task.heading_error()
            t = step * env.cfg.sim.control_dt
            echo(f"{t:7.1f} {d.mean():13.4f} {d.max():12.4f} {math.degrees(h.mean()):15.2f}")
        actions = ctl(task.pos_w, task.att, task.lin_vel_w, task.ang_vel_b, task.goal_pos_w, task.goal_att)
        env.step(actions)
    m = env.first_episode_metrics[dock]
    result = {"e_p": m["e_p"].mean().item(), "e_o": m["e_o"].mean().item(),
              "return": env.first_episode_return.mean().item()}
    echo(f"final: e_p {result['e_p']:.4f} m, e_o {math.degrees(result['e_o']):.2f} deg, "
         f"return {result['return']:.1f}")
    return result
