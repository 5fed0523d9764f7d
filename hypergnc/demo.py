"""``hypergnc demo``: the scripted pose controller docking each robot in the batched simulator."""

from __future__ import annotations

import math


def run_demo(robot: str, episodes: int = 8, seed: int = 0, echo=print) -> dict:
    from hypergnc.envs import EnvCfg, MultiTaskEnv
    from hypergnc.tasks.scripted import PoseController

    env = MultiTaskEnv(EnvCfg(robot=robot, tasks=("docking",), envs_per_task=episodes, seed=seed))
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
    m = env.first_episode_metrics["docking"]
    result = {"e_p": m["e_p"].mean().item(), "e_o": m["e_o"].mean().item(),
              "return": env.first_episode_return.mean().item()}
    echo(f"final: e_p {result['e_p']:.4f} m, e_o {math.degrees(result['e_o']):.2f} deg, "
         f"return {result['return']:.1f}")
    return result
