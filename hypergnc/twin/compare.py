"""Sim-to-sim gap: the torch simulator and the MuJoCo twin driven by the same thrust sequences.

Open loop: piecewise-constant random thruster commands (a new one every control period), from rest, nominal robot
and one randomized robot (the same mass, CoM, wrench and thrust scale in both; both plants start with their centre
of mass at the same state). A third, independent plant — fine-step RK4 on the continuous equations
(``twin/reference.py``) — is driven by the same commands, and each plant's gap to it is reported, so the figures say
which plant is off. Closed loop: the scripted PD pose controller flies each plant from its own state. Gaps are the
norms of the differences after 10 s and 60 s.
"""

from __future__ import annotations

import math

import numpy as np

from hypergnc.twin.sim import Twin


def _att_gap(dof, a, b) -> float:
    if dof == 3:
        return abs(math.atan2(math.sin(a - b), math.cos(a - b)))
    dot = abs(float(np.dot(a, b)))
    return 2.0 * math.acos(min(1.0, dot))


def _sim_and_twin(robot_name: str, randomize: bool, seed: int):
    import torch

    from hypergnc.robots import load_robot
    from hypergnc.sim import RandomizationCfg, RigidBodySim, SimCfg

    robot = load_robot(robot_name)
    dr = RandomizationCfg.paper() if randomize else RandomizationCfg()
    sim = RigidBodySim(robot, 1, SimCfg(), dr, seed=seed, dtype=torch.float64)
    if randomize:
        sim.randomize(sim.all_envs)
    twin = Twin(robot, mass=float(sim.mass[0, 0]), com_b=sim.com_offset_b[0].numpy(),
                thrust_scale=sim.thrust_scale[0].numpy(), ext_force_w=sim.ext_force_w[0].numpy(),
                ext_torque_b=sim.ext_torque_b[0].numpy(), walls=False)  # the simulator has no walls
    twin.set_state(*_sim_state(sim))  # the same CoM state (the twin's body origin sits off the CoM by c)
    return robot, sim, twin


def _reference(robot, sim):
    from hypergnc.twin.reference import ReferencePlant

    ref = ReferencePlant(robot, mass=float(sim.mass[0, 0]), com_b=sim.com_offset_b[0].numpy(),
                         thrust_scale=sim.thrust_scale[0].numpy(), ext_force_w=sim.ext_force_w[0].numpy(),
                         ext_torque_b=sim.ext_torque_b[0].numpy())
    ref.set_state(*_sim_state(sim))
    return ref


def _sim_state(sim):
    att = sim.quat_w[0].numpy().copy() if sim.dof == 6 else float(sim.yaw[0])
    return sim.pos_w[0].numpy().copy(), att, sim.lin_vel_w[0].numpy().copy(), sim.ang_vel_b[0].numpy().copy()


def _gaps(dof, s, t) -> dict:
    return {"pos_gap_m": float(np.linalg.norm(s[0] - t[0])), "att_gap_rad": _att_gap(dof, s[1], t[1]),
            "vel_gap_mps": float(np.linalg.norm(s[2] - t[2])), "rate_gap_rps": float(np.linalg.norm(s[3] - t[3]))}


def open_loop(robot_name: str, seconds=(10.0, 60.0), randomize: bool = False, seed: int = 0,
              duty: float = 0.15, reference: bool = True) -> dict:
    """Random commands: each thruster on (binary) / at a random level (continuous) with probability ``duty``.
    With ``reference``, also the gaps of each plant to the fine-step reference (``sim_ref_*``, ``twin_ref_*``)."""
    import torch

    robot, sim, twin = _sim_and_twin(robot_name, randomize, seed)
    ref = _reference(robot, sim) if reference else None
    rng = np.random.default_rng(seed)
    dt = sim.cfg.control_dt
    out = {}
    steps = round(max(seconds) / dt)
    marks = {round(s / dt): s for s in seconds}
    for k in range(1, steps + 1):
        cmd = (rng.random(robot.num_thrusters) < duty).astype(np.float64)
        if robot.action_type == "continuous":
            cmd *= rng.random(robot.num_thrusters)
        sim.step(torch.as_tensor(cmd).unsqueeze(0))
        twin.step(cmd, dt)
        if ref is not None:
            ref.step(cmd, dt)
        if k in marks:
            g = _gaps(robot.dof, _sim_state(sim), twin.state())
            if ref is not None:
                r = ref.state()
                g.update({f"sim_ref_{key}": v for key, v in _gaps(robot.dof, _sim_state(sim), r).items()})
                g.update({f"twin_ref_{key}": v for key, v in _gaps(robot.dof, twin.state(), r).items()})
            out[marks[k]] = g
    return out


def closed_loop(robot_name: str, seconds=(10.0, 60.0), seed: int = 0) -> dict:
    """The scripted PD controller docks each plant from its own state (nominal robot, same start and goal)."""
    import torch

    from hypergnc.tasks.scripted import PoseController

    robot, sim, twin = _sim_and_twin(robot_name, False, seed)
    ctl_s = PoseController(robot, 1, dtype=torch.float64)
    ctl_t = PoseController(robot, 1, dtype=torch.float64)
    d = 3 if robot.dof == 6 else 2
    goal = torch.tensor([[0.8, -0.5, 0.3][:d]], dtype=torch.float64)
    goal_att = torch.tensor([[math.cos(0.4), 0.0, 0.0, math.sin(0.4)]], dtype=torch.float64) if robot.dof == 6 \
        else torch.tensor([1.0], dtype=torch.float64)
    dt = sim.cfg.control_dt
    out = {}
    marks = {round(s / dt): s for s in seconds}

    def tensors(state):
        pos, att, vel, rate = state
        to = lambda x: torch.as_tensor(np.atleast_1d(x), dtype=torch.float64).unsqueeze(0)  # noqa: E731
        return to(pos), (to(att) if robot.dof == 6 else torch.tensor([float(att)], dtype=torch.float64)), to(vel), \
            to(rate)

    for k in range(1, round(max(seconds) / dt) + 1):
        a_s = ctl_s(*tensors(_sim_state(sim)), goal, goal_att)
        a_t = ctl_t(*tensors(twin.state()), goal, goal_att)
        sim.step(a_s.to(torch.float64))
        twin.step(a_t[0].numpy(), dt)
        if k in marks:
            g = _gaps(robot.dof, _sim_state(sim), twin.state())
            g["sim_goal_error_m"] = float(np.linalg.norm(_sim_state(sim)[0] - goal[0].numpy()))
            g["twin_goal_error_m"] = float(np.linalg.norm(twin.state()[0] - goal[0].numpy()))
            out[marks[k]] = g
    return out


def compare(robot_name: str, seed: int = 0) -> dict:
    ol = open_loop(robot_name, seed=seed)
    olr = open_loop(robot_name, randomize=True, seed=seed)
    cl = closed_loop(robot_name, seed=seed)

    def keyed(d):
        return {k: {f"{int(s)}s": v[k] for s, v in d.items()} for k in next(iter(d.values()))}

    return {"robot": robot_name, "open_loop": keyed(ol), "open_loop_randomized": keyed(olr),
            "closed_loop": keyed(cl),
            "pos_gap_m": {f"{int(s)}s": v["pos_gap_m"] for s, v in ol.items()},
            "att_gap_rad": {f"{int(s)}s": v["att_gap_rad"] for s, v in ol.items()},
            "vel_gap_mps": {f"{int(s)}s": v["vel_gap_mps"] for s, v in ol.items()}}


def format_compare(r: dict) -> str:
    lines = [f"sim-to-sim gap, torch simulator vs MuJoCo twin: {r['robot']}",
             f"{'case':22s} {'t':>4s} {'pos [m]':>11s} {'att [rad]':>11s} {'vel [m/s]':>11s} {'rate [rad/s]':>12s}"
             f" {'sim-ref pos':>12s} {'twin-ref pos':>12s}"]
    for case in ("open_loop", "open_loop_randomized", "closed_loop"):
        for t in r[case]["pos_gap_m"]:
            line = (f"{case:22s} {t:>4s} {r[case]['pos_gap_m'][t]:11.2e} {r[case]['att_gap_rad'][t]:11.2e} "
                    f"{r[case]['vel_gap_mps'][t]:11.2e} {r[case]['rate_gap_rps'][t]:12.2e}")
            if "sim_ref_pos_gap_m" in r[case]:
                line += f" {r[case]['sim_ref_pos_gap_m'][t]:12.2e} {r[case]['twin_ref_pos_gap_m'][t]:12.2e}"
            lines.append(line)
    lines.append("ref: fine-step RK4 reference (1/2400 s); the plant with the larger gap to it is the inaccurate one")
    return "\n".join(lines)
