"""The authors' task settings (rans/tasks_cfg, rans/tasks of the HYPER-GNC code), each checked on the draws it makes
and, where it is a protocol setting, in the evaluation env of a policy whose spec says otherwise."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from hypergnc.envs import EnvCfg, MultiTaskEnv
from hypergnc.envs.config import build_spec, env_cfg_from_spec, evaluation_cfg
from hypergnc.sim import SimCfg
from hypergnc.tasks import TASKS, TRAINING_TASKS


def make_env(robot, task, n, **kw):
    return MultiTaskEnv(EnvCfg(robot=robot, tasks=(task,), envs_per_task=n, **kw))


@pytest.mark.parametrize("robot, lin, ang", [("intball2", 1.0, 0.4), ("floating_platform", 0.45, 0.45)])
def test_velocity_targets_are_drawn_per_axis_with_a_random_sign(robot, lin, ang):
    task = make_env(robot, "track_velocities", 2048).tasks[0]
    v, w = task.target_lin_b, task.target_ang_b
    assert v.abs().max() <= lin and w.abs().max() <= ang
    # per axis: each component fills its whole range (a vector draw with |v| <= max would rarely put one near max
    # while the others are large too)
    assert (v.abs().amax(0) > 0.98 * lin).all() and (w.abs().amax(0) > 0.98 * ang).all()
    assert ((v > 0).float().mean(0) - 0.5).abs().max() < 0.05, "a random sign per axis"
    big = (v.abs() > 0.7 * lin).all(-1).float().mean()
    assert big > 0.01, "all axes large at once happens with independent axes (0.3^dim of the episodes)"
    vector = make_env(robot, "track_velocities", 2048,
                      task_cfgs={"track_velocities": TASKS["track_velocities"].cfg_cls(target_sampling="vector")})
    assert torch.linalg.vector_norm(vector.tasks[0].target_lin_b, dim=-1).max() <= 1.0 + 1e-6
    with pytest.raises(ValueError, match="target_sampling"):
        make_env(robot, "track_velocities", 4,
                 task_cfgs={"track_velocities": TASKS["track_velocities"].cfg_cls(target_sampling="norm")})


def test_velocity_tracking_starts_as_the_authors():
    ib2 = make_env("intball2", "track_velocities", 2048)
    sim = ib2.sim
    assert torch.equal(sim.quat_w[:, 0], torch.ones(2048)), "identity attitude"
    assert sim.ang_vel_b.abs().max() <= 1.5 and (sim.ang_vel_b.abs().amax(0) > 1.45).all(), "per axis ±U(0, 1.5)"
    assert torch.linalg.vector_norm(sim.lin_vel_w, dim=-1).max() <= 2.0
    fp = make_env("floating_platform", "track_velocities", 64)
    assert fp.sim.lin_vel_w.abs().max() == 0 and fp.sim.ang_vel_b.abs().max() == 0, "the platform starts at rest"


def test_stabilization_starts_fast_and_reports_the_trajectory_figures():
    env = make_env("intball2", "stabilization", 2048)
    speed = torch.linalg.vector_norm(env.sim.lin_vel_w, dim=-1)
    assert speed.max() <= 5.0 and speed.max() > 4.9, "|v| U(0, 5) m/s [ref velo_stabilization_6DoF_cfg]"
    assert env.sim.ang_vel_b.abs().max() <= 3.0 and (env.sim.ang_vel_b.abs().amax(0) > 2.9).all()
    task = env.tasks[0]
    values = task.metric_values()
    torch.testing.assert_close(values["e_v_traj"], task.lin_vel_b.abs().mean(-1))
    torch.testing.assert_close(values["e_w_traj"], env.sim.ang_vel_b.abs().mean(-1))
    fp = make_env("floating_platform", "stabilization", 2048)
    assert torch.linalg.vector_norm(fp.sim.lin_vel_w, dim=-1).max() <= 0.75
    assert fp.sim.ang_vel_b.abs().max() <= 0.45


@pytest.mark.parametrize("robot, low, high", [("intball2", 1, 7), ("floating_platform", 3, 4)])
def test_obstacle_count_is_drawn_per_episode_and_radius_is_the_authors(robot, low, high):
    task = make_env(robot, "navigation_obstacles", 1024).tasks[0]  # no curriculum: the evaluation's field
    counts = torch.bincount(task.field.active.sum(-1), minlength=high + 2)
    assert counts[:low].sum() == 0 and counts[high + 1:].sum() == 0
    assert (counts[low:high + 1] > 1024 / (high - low + 1) / 2).all(), counts.tolist()
    r = task.field.radius[task.field.active]
    assert torch.all(r == 0.2)


def test_navigation_ends_as_completed_after_a_hundred_steps_at_the_goal():
    env2 = make_env("intball2", "navigation_obstacles", 2, sim=SimCfg(compile=False))
    t2 = env2.tasks[0]
    t2.field.clear(torch.arange(2))
    seen = []
    for _ in range(101):
        t2.pos_w.copy_(t2.goal_pos_w)
        t2.lin_vel_w.zero_()
        t2.ang_vel_b.zero_()
        t2.pos_w[1, 0] += 0.02
        _, _, done, extras = env2.step(torch.zeros(2, 8))
        seen.append((bool(done[0]), bool(extras["time_outs"][0]), bool(env2.terminated[0]), bool(done[1])))
    # the 101st step in a row within 0.01 m completes the episode: a truncation (bootstrapped), not a termination
    assert seen[-1] == (True, True, False, False), seen[-1]
    assert not any(d for d, *_ in seen[:-1])
    fp = make_env("floating_platform", "navigation_obstacles", 2)
    assert fp.tasks[0].completed is None, "commented out in the authors' 3-DOF task"
    assert make_env("intball2", "point_navigation", 2).tasks[0].completed is None


def test_evaluation_uses_the_authors_settings_whatever_an_older_spec_says():
    old = {"track_velocities": TASKS["track_velocities"].cfg_cls(target_sampling="vector", target_lin_vel=1.0,
                                                                init_ang_vel=1.5, identity_start=False),
           "navigation_obstacles": dataclasses.replace(
               TASKS["navigation_obstacles"].cfg_cls(),
               obstacles=dataclasses.replace(TASKS["navigation_obstacles"].cfg_cls().obstacles, max_obstacles=8,
                                             radius_range=(0.1, 0.2)), success_steps=0)}
    spec = build_spec(EnvCfg(robot="intball2", tasks=tuple(TRAINING_TASKS), task_cfgs=old))
    train = env_cfg_from_spec(spec)
    tv = MultiTaskEnv(evaluation_cfg(train, "track_velocities", 512, seed=0)).tasks[0]
    assert tv.settings["identity_start"] and tv.cfg.target_sampling == "per_axis"
    nav = MultiTaskEnv(evaluation_cfg(train, "navigation_obstacles", 256, seed=0)).tasks[0]
    assert nav.field.cfg.max_obstacles == 7 and nav.completed is not None
    assert torch.all(nav.field.radius[nav.field.active] == 0.2)
    trained = MultiTaskEnv(dataclasses.replace(train, tasks=("navigation_obstacles",), envs_per_task=8)).tasks[0]
    assert trained.field.cfg.max_obstacles == 8, "training from that spec keeps its own settings"
