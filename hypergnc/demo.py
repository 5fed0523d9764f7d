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
    """Fly a mission with the runtime Policy on a torch-simulated robot (the sim plant, one control period a
    step; the loop ``runtime.mission.fly_phases``, as ``twin run``); per-phase final errors."""
    from hypergnc.randomization import RandomizationCfg, bundle_randomization
    from hypergnc.runtime import Policy
    from hypergnc.runtime.mission import MissionRunner, fly_phases, parse_phases
    from hypergnc.sim.plant import SimPlant

    policy = Policy.load(bundle)
    spec = policy.spec
    phases_raw = phases_raw or default_phases(spec, allow_unvalidated, echo)
    runner = MissionRunner(spec, parse_phases(phases_raw, spec, allow_unvalidated=allow_unvalidated))
    dr = bundle_randomization(bundle) if randomize else RandomizationCfg()  # as the policy was trained
    plant = SimPlant(spec.robot, seed, dr, dt=spec.control_dt)
    echo(policy.describe())

    def report(k, phase, r):
        r.pop("phase")
        detail = ", ".join(f"{key} {value:.3f}" for key, value in r.items() if key in
                           ("e_p", "e_o", "e_v", "e_w") or key == "goals_reached")
        echo(f"phase {k + 1} {r['task']:18s} {phase.duration_s:5.0f} s  embedding "
             f"{np.round(r['embedding'], 2).tolist()}  -> {detail}")

    results, _ = fly_phases(policy, runner, plant, on_phase=report)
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
