"""The NumPy observation builder equals the torch tasks on random states, for every (robot, task)."""

import numpy as np
import pytest
import torch
from conftest import FP

from hypergnc.envs import EnvCfg, MultiTaskEnv
from hypergnc.runtime.observation import Mission, ObservationBuilder, RobotState
from hypergnc.tasks import TASKS


def mission_of(task, i: int) -> Mission:
    name = task.name
    m = Mission(task=name)
    if hasattr(task, "goal_pos_w"):
        m.goal_pos_w = task.goal_pos_w[i].double().numpy()
    if hasattr(task, "goal_att"):
        a = task.goal_att[i]
        m.goal_att = a.double().numpy() if a.dim() else float(a)
    if name == "inspection":
        n = int(task.num_goals[i])
        m.goals = [(task.goals_pos_w[i, k].double().numpy(),
                    task.goals_att[i, k].double().numpy() if task.goals_att.dim() == 3 else
                    float(task.goals_att[i, k])) for k in range(n)]
        m.goal_index = int(task.goal_index[i])
    if hasattr(task, "target_lin_b"):
        m.target_lin_vel_b = task.target_lin_b[i].double().numpy()
        m.target_ang_vel_b = task.target_ang_b[i].double().numpy()
    if hasattr(task, "field"):
        f = task.field
        m.obstacles = [(f.pos_w[i, k].double().numpy(), float(f.radius[i, k]))
                       for k in range(f.pos_w.shape[1]) if f.active[i, k]]
    return m


@pytest.mark.parametrize("robot", ["intball2", "floating_platform"])
@pytest.mark.parametrize("task_name", list(TASKS))
def test_builder_matches_torch_tasks(robot, task_name):
    env = MultiTaskEnv(EnvCfg(robot=robot, tasks=(task_name,), envs_per_task=12, seed=4))
    gen = torch.Generator().manual_seed(1)
    for _ in range(7):
        env.step(torch.rand(12, 8, generator=gen))
    builder = ObservationBuilder(env.spec)
    task, sim = env.tasks[0], env.sim
    for i in range(12):
        att = sim.quat_w[i].double().numpy() if sim.dof == 6 else float(sim.yaw[i])
        state = RobotState(sim.pos_w[i].double().numpy(), att, sim.lin_vel_w[i].double().numpy(),
                           sim.ang_vel_b[i].double().numpy())
        obs = builder.build(state, mission_of(task, i), env.prev_actions[i].double().numpy())
        np.testing.assert_allclose(obs, env.obs_buf[i].double().numpy(), atol=1e-5, rtol=0)


def test_builder_errors_are_clear():
    env = MultiTaskEnv(EnvCfg(robot="intball2", tasks=("docking",), envs_per_task=1))
    b = ObservationBuilder(env.spec)
    state = RobotState(np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="needs goal_pos_w"):
        b.build(state, Mission("docking"), np.zeros(8))
    with pytest.raises(ValueError, match="not one of this policy's tasks"):
        b.build(state, Mission("juggling"), np.zeros(8))


def test_unvalidated_tasks_are_refused_unless_forced():
    """A bundle exported with an evaluation marks each task validated or not; the flight side refuses the others."""
    import dataclasses

    from hypergnc.runtime import Policy
    from hypergnc.runtime.mission import MissionError, parse_phases, unvalidated_reason
    from hypergnc.tasks import validated_tasks

    spec = Policy.load(FP).spec
    flags = validated_tasks({"docking": {"e_p": 0.01, "e_o": 0.02}, "point_navigation": {"e_p": 0.5}})
    assert flags == {"docking": True, "point_navigation": False}
    # docking with obstacles that reaches the position but not the attitude (navigation's behaviour) has not docked
    reached = {"e_p": 0.09, "collided": 0.0}
    assert validated_tasks({"docking_obstacles": {**reached, "e_o": 0.67}}) == {"docking_obstacles": False}
    assert validated_tasks({"docking_obstacles": {**reached, "e_o": 0.15}}) == {"docking_obstacles": True}
    spec = dataclasses.replace(spec, tasks=tuple(dataclasses.replace(t, validated=flags.get(t.name))
                                                 for t in spec.tasks))
    goal = [0.5, 0.3]
    assert parse_phases([{"task": "docking", "goal": goal, "duration_s": 5}], spec)
    with pytest.raises(MissionError, match="did not pass evaluation"):
        parse_phases([{"task": "point_navigation", "goal": goal, "duration_s": 5}], spec)
    assert parse_phases([{"task": "point_navigation", "goal": goal, "duration_s": 5}], spec, allow_unvalidated=True)
    # flying it with a validated task's embedding (docking's range) is what was shown to work
    dock = spec.task("docking").embedding_mean()
    assert unvalidated_reason(spec, "point_navigation", dock) is None
    assert "never evaluated" in unvalidated_reason(spec, "stabilization")  # null: refused as well
    # a validated task with an embedding no evaluation drew (docking's values, safe 0.7) is refused too
    off = [*dock[:4], 0.7]
    assert "outside every validated task's range" in unvalidated_reason(spec, "docking", off)
    with pytest.raises(MissionError, match="outside every validated"):
        parse_phases([{"task": "docking", "goal": goal, "embedding": off, "duration_s": 5}], spec)
    assert parse_phases([{"task": "docking", "goal": goal, "embedding": off, "duration_s": 5}], spec,
                        allow_unvalidated=True)
    assert parse_phases([{"task": "docking", "goal": goal, "embedding": list(dock), "duration_s": 5}], spec)


def _axis_angle(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate(([np.cos(angle / 2)], np.sin(angle / 2) * axis))


def test_heading_error_by_hand():
    from hypergnc.rotation import heading_error

    # 3-DOF: the wrapped yaw difference, both ways round
    assert heading_error(3, 3.0, -3.0) == pytest.approx(2 * np.pi - 6.0, abs=1e-12)
    assert heading_error(3, -3.0, 3.0) == pytest.approx(2 * np.pi - 6.0, abs=1e-12)
    assert heading_error(3, 0.25, -0.5) == pytest.approx(0.75, abs=1e-12)
    # 6-DOF: the rotation angle between attitude and goal, the same for q and -q (one rotation, two quaternions)
    ident = np.array([1.0, 0.0, 0.0, 0.0])
    for angle in (0.0, 0.7, 3.0):
        q = _axis_angle([0.3, -1.0, 0.5], angle)
        assert heading_error(6, q, ident) == pytest.approx(angle, abs=1e-9)
        assert heading_error(6, -q, ident) == pytest.approx(angle, abs=1e-9)
        assert heading_error(6, ident, q) == pytest.approx(angle, abs=1e-9)
    # relative: two attitudes about the same axis differ by the difference of their angles
    a, b = _axis_angle([0, 0, 1], 0.4), _axis_angle([0, 0, 1], 1.5)
    assert heading_error(6, a, b) == pytest.approx(1.1, abs=1e-9)
    # against the torch tasks' geometry on random attitudes
    from hypergnc.tasks.geometry import Geometry

    rng = np.random.default_rng(0)
    qs = rng.normal(size=(64, 2, 4))
    qs /= np.linalg.norm(qs, axis=-1, keepdims=True)
    geo = Geometry(6, torch.Generator(), torch.device("cpu"), torch.float64)
    ref = geo.heading_error(torch.from_numpy(qs[:, 0]), torch.from_numpy(qs[:, 1])).numpy()
    got = np.array([heading_error(6, q[0], q[1]) for q in qs])
    np.testing.assert_allclose(got, ref, atol=1e-9)


def test_advance_inspection_needs_position_and_heading():
    from hypergnc.tasks import TASKS

    INSPECTION_TOLERANCE_RAD = TASKS["inspection"].reach_rad

    def advance_inspection(m, dof, pos, att):  # the flight side's rule: the mission task's TaskInfo.advance
        return TASKS[m.task].advance(m, dof, pos, att)

    goals = [(np.array([1.0, 0.0]), 0.5), (np.array([2.0, 1.0]), -1.0)]
    m = Mission(task="inspection", goals=goals)
    assert not advance_inspection(m, 3, np.array([1.11, 0.0]), 0.5), "11 cm from the goal is not reached"
    assert not advance_inspection(m, 3, np.array([1.05, 0.0]), 0.5 + INSPECTION_TOLERANCE_RAD + 0.01), \
        "at the position with the wrong heading is not reached"
    assert m.goal_index == 0
    assert advance_inspection(m, 3, np.array([1.05, 0.05]), 0.5 - 0.1)
    assert m.goal_index == 1
    assert not advance_inspection(m, 3, np.array([1.0, 0.0]), 0.5), "the reached goal no longer counts"
    assert advance_inspection(m, 3, np.array([2.0, 1.0]), -1.0)
    assert m.goal_index == 2
    assert not advance_inspection(m, 3, np.array([2.0, 1.0]), -1.0), "past the last goal nothing advances"
    assert m.goal_index == 2
    # 6-DOF goals by quaternion; other tasks never advance
    q = _axis_angle([1, 0, 0], 0.3)
    m6 = Mission(task="inspection", goals=[(np.zeros(3), q)])
    assert not advance_inspection(m6, 6, np.zeros(3), np.array([1.0, 0, 0, 0]))  # 0.3 rad > pi/20
    assert advance_inspection(m6, 6, np.zeros(3), _axis_angle([1, 0, 0], 0.25))  # 0.05 rad off
    dock = Mission(task="docking", goals=goals)
    assert not advance_inspection(dock, 3, np.array([1.0, 0.0]), 0.5) and dock.goal_index == 0
