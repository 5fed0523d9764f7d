"""MJCF from a robot file. Floating Platform: slide x, slide y, hinge z on a flat table, no gravity (the air
bearing). Int-Ball2: a free joint in an ISS-module-sized box. Thrusters are site actuators: force along the site's
z axis (the thruster direction) and, where the robot file has one, the rotor reaction torque about the same axis
(``gear = [0 0 1 0 0 ±c]``). Goals are visual markers; obstacles are cylinders/spheres that collide.
"""

from __future__ import annotations

import numpy as np

from hypergnc.robots.base import RobotCfg

MODULE_HALF = (2.0, 2.0, 2.0)  # [m] an ISS module is about 4 m across inside
TABLE_HALF = 3.0  # [m] the platform's granite table
TIMESTEP = 1.0 / 240.0  # [s] 4 MuJoCo steps per 1/60 s physics step of the torch simulator (RK4)


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(v))


def _zaxis_quat(d: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) rotating +z onto unit vector d."""
    d = d / np.linalg.norm(d)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ d)
    if c < -1 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = np.cross(z, d)
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


def build_mjcf(robot: RobotCfg, mass: float | None = None, com_b=None, thrust_scale=None,
               goals: list | None = None, obstacles: list | None = None, walls: bool = True,
               ext_torque_b=None) -> str:
    """MJCF text. ``mass``/``com_b``/``thrust_scale``: domain randomization of one episode (nominal if None);
    ``goals``: positions (with optional yaw/quaternion) drawn as markers; ``obstacles``: (centre, radius).
    ``ext_torque_b``: a constant body-frame disturbance torque [N·m], as the last actuator (``disturbance``, held at
    ctrl = 1). A body-fixed torque must be an actuator: ``xfrc_applied`` is a world-frame wrench held over each RK4
    step, so a body torque written there once per step turns first order in rate × dt (0.09 m after 60 s of the
    randomized Int-Ball2 open-loop case against a fine-step reference)."""
    m = robot.mass if mass is None else float(mass)
    scale = m / robot.mass  # the simulator scales the inertia with the mass
    inertia = np.asarray(robot.inertia, dtype=np.float64) * scale
    planar = robot.dof == 3
    d = 2 if planar else 3
    com = np.zeros(3)
    if com_b is not None:
        com[:d] = np.asarray(com_b, dtype=np.float64)[:d]
    ts = np.ones(robot.num_thrusters) if thrust_scale is None else np.asarray(thrust_scale, dtype=np.float64)
    if planar:
        # The hinge sees only Izz; the other two only need to be valid (the joints lock those axes).
        diag = np.array([inertia[0], inertia[0], inertia[0]])
    else:
        diag = inertia
    z0 = 0.1 if planar else 0.0
    lines = [f'<mujoco model="{robot.name}">',
             f'  <option timestep="{TIMESTEP:.9g}" gravity="0 0 0" integrator="RK4" density="0" viscosity="0"/>',
             '  <compiler angle="radian" autolimits="true"/>',
             '  <visual><global offwidth="640" offheight="480"/></visual>',
             '  <asset><texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1=".25 .26 .3"'
             ' rgb2=".3 .31 .36"/><material name="grid" texture="grid" texrepeat="6 6"/></asset>',
             '  <worldbody>',
             '    <light pos="0 0 4" dir="0 0 -1" directional="true"/>']
    if planar:
        lines.append(f'    <geom name="table" type="plane" size="{TABLE_HALF} {TABLE_HALF} 0.1" material="grid"/>')
    elif walls:
        hx, hy, hz = MODULE_HALF
        for name, pos, size in (("wall_x+", (hx, 0, 0), (0.01, hy, hz)), ("wall_x-", (-hx, 0, 0), (0.01, hy, hz)),
                                ("wall_y+", (0, hy, 0), (hx, 0.01, hz)), ("wall_y-", (0, -hy, 0), (hx, 0.01, hz)),
                                ("wall_z+", (0, 0, hz), (hx, hy, 0.01)), ("wall_z-", (0, 0, -hz), (hx, hy, 0.01))):
            lines.append(f'    <geom name="{name}" type="box" pos="{_fmt(pos)}" size="{_fmt(size)}" '
                         f'rgba=".6 .6 .65 .15"/>')
    for k, g in enumerate(goals or []):
        p = np.zeros(3)
        p[:d] = np.asarray(g, dtype=np.float64)[:d]
        p[2] = p[2] if not planar else z0
        lines.append(f'    <site name="goal{k}" type="sphere" size="0.03" pos="{_fmt(p)}" rgba="0 .8 0 .6"/>')
    for k, (c, r) in enumerate(obstacles or []):
        p = np.zeros(3)
        p[:d] = np.asarray(c, dtype=np.float64)[:d]
        if planar:
            lines.append(f'    <geom name="obstacle{k}" type="cylinder" size="{float(r):.6g} 0.2" '
                         f'pos="{p[0]:.6g} {p[1]:.6g} 0.2" rgba=".8 .2 .2 .8"/>')
        else:
            lines.append(f'    <geom name="obstacle{k}" type="sphere" size="{float(r):.6g}" pos="{_fmt(p)}" '
                         f'rgba=".8 .2 .2 .8"/>')
    lines.append(f'    <body name="robot" pos="0 0 {z0}">')
    if planar:
        lines += ['      <joint name="x" type="slide" axis="1 0 0" damping="0"/>',
                  '      <joint name="y" type="slide" axis="0 1 0" damping="0"/>',
                  '      <joint name="yaw" type="hinge" axis="0 0 1" damping="0"/>']
    else:
        lines.append('      <freejoint name="root"/>')
    lines.append(f'      <inertial pos="{_fmt(com)}" mass="{m:.9g}" diaginertia="{_fmt(diag)}"/>')
    if planar:
        lines.append(f'      <geom name="hull" type="cylinder" size="{robot.radius:.6g} 0.08" rgba=".85 .85 .9 1" '
                     'contype="1" conaffinity="1"/>')
    else:
        lines.append(f'      <geom name="hull" type="sphere" size="{robot.radius:.6g}" rgba=".9 .9 .95 1"/>')
    pos_b = np.asarray(robot.thruster_pos_b, dtype=np.float64)
    dir_b = np.asarray(robot.thruster_dir_b, dtype=np.float64)
    for i in range(robot.num_thrusters):
        p = np.zeros(3)
        dv = np.zeros(3)
        p[:d], dv[:d] = pos_b[i][:d], dir_b[i][:d]
        lines.append(f'      <site name="t{i}" pos="{_fmt(p)}" quat="{_fmt(_zaxis_quat(dv))}" size="0.01" '
                     'type="sphere" rgba="1 .5 0 1"/>')
    lines.append(f'      <site name="disturbance" pos="{_fmt(com)}" size="0.005" type="sphere" rgba="0 0 0 0"/>')
    lines.append('    </body>')
    lines.append('  </worldbody>')
    lines.append('  <actuator>')
    pol = robot.reaction_polarity or (0.0,) * robot.num_thrusters
    for i in range(robot.num_thrusters):
        c = robot.reaction_coef * pol[i] if robot.dof == 6 else 0.0
        gain = robot.max_thrust * ts[i]
        lines.append(f'    <general name="thruster{i}" site="t{i}" gear="0 0 1 0 0 {c:.9g}" ctrlrange="0 1" '
                     f'gainprm="{gain:.9g}" biasprm="0 0 0"/>')
    tq = np.zeros(3)
    if ext_torque_b is not None:
        t = np.asarray(ext_torque_b, dtype=np.float64).reshape(-1)
        tq[2 if planar else slice(0, 3)] = t[0] if planar else t[:3]
    lines.append(f'    <general name="disturbance" site="disturbance" gear="0 0 0 {_fmt(tq)}" ctrlrange="0 1" '
                 'gainprm="1" biasprm="0 0 0"/>')
    lines.append('  </actuator>')
    lines.append('</mujoco>')
    return "\n".join(lines) + "\n"
