"""One odometry record from every link, and its one projection onto the robot's degrees of freedom (numpy only).

A link decodes its wire format into an ``Odometry`` (6-DOF: position, attitude, linear velocity, body rates, the frame
they are given in, the source's stamp and the arrival time) and hands it to ``to_state``. That is the only place that
converts a frame, checks the record (finite, unit quaternion) and projects it onto a planar robot, with one set of
limits (``PLANAR_LIMITS``) for every link. Links keep their own wire rules (what a field means, signatures, stamp
order); nothing about the robot's DOF is decided in a link.

Frames:

- ``FRAME_WORLD``: the robot's own frames, taken as they are: the world frame the policy flies in (z up; the
  platform's plane is x-y) and a body frame x forward, y left, z up. nav_msgs/Odometry (REP 105), the CAN state
  frames and MAVLink ``MAV_FRAME_LOCAL_FRD`` (this project's convention since its first MAVLink link: the rig and
  mocap bridges send the world frame under that id) arrive in it.
- ``FRAME_NED``: PX4's: world North-East-Down, body Forward-Right-Down (MAVLink ``MAV_FRAME_LOCAL_NED``, px4_msgs
  ``VehicleOdometry`` with ``POSE_FRAME_NED``). Converted as PX4's ROS 2 tools do: world (x, y, z) = (East, North,
  Up), body (Forward, Left, Up); ``from_ned`` and its inverse ``to_ned`` (for the rig's plant ends).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hypergnc.rotation import quat_mul, quat_rotate, quat_yaw
from hypergnc.runtime.transport import StateSample

FRAME_WORLD = "world"
FRAME_NED = "ned"
FRAMES = (FRAME_WORLD, FRAME_NED)
PLANAR_LIMITS = {"z": 10.0, "vz": 5.0, "tilt": 0.2, "roll_pitch_rate": 5.0}  # [m, m/s, rad, rad/s] 3-DOF sanity
QUAT_NORM_TOL = 0.05  # |‖q‖ - 1| beyond this is not an attitude

# NED world -> our world (East, North, Up): the rotation by pi about (1, 1, 0)/sqrt(2); FRD body -> FLU body: by pi
# about x. Both are their own inverse.
_S = math.sqrt(0.5)
_Q_WORLD_NED = np.array([0.0, _S, _S, 0.0])
_Q_FRD_FLU = np.array([0.0, 1.0, 0.0, 0.0])
_SWAP_XY = np.array([1, 0, 2])  # (x, y, z)_world = (y, x, -z)_ned, and back
_FLIP_Z = np.array([1.0, 1.0, -1.0])
_FLIP_B = np.array([1.0, -1.0, -1.0])  # FRD <-> FLU


class OdometryError(ValueError):
    """A record that must not be flown (non-finite, not a rotation, unknown frame, off the robot's plane)."""


@dataclass
class Odometry:
    """What a link received, before anything about the robot is assumed. Shape: pos (3,), quat (4,) w, x, y, z body
    → world, lin_vel (3,) in the world frame (in the body frame when ``vel_in_body``), ang_vel_b (3,) body rates."""

    pos: np.ndarray  # [m]
    quat: np.ndarray
    lin_vel: np.ndarray  # [m/s]
    ang_vel_b: np.ndarray  # [rad/s]
    frame: str = FRAME_WORLD
    vel_in_body: bool = False
    stamp: float = 0.0  # the source's own stamp or sequence number
    t_rx: float = 0.0  # time.monotonic() when it arrived
    t_src: float | None = None  # when it was measured, on time.monotonic() (only with a synchronized source)
    quality: int = 0  # the source's own (MAVLink ODOMETRY's, which PX4 copies): -1 failed, 0 unknown, 1-100 a quality


def _swap(pos, quat, vel_world, rate_body):
    """The change between NED / FRD and our frames: the same both ways (each rotation is its own inverse)."""
    pos = np.asarray(pos, dtype=np.float64)[_SWAP_XY] * _FLIP_Z
    quat = quat_mul(quat_mul(_Q_WORLD_NED, np.asarray(quat, dtype=np.float64)), _Q_FRD_FLU)
    vel = np.asarray(vel_world, dtype=np.float64)[_SWAP_XY] * _FLIP_Z
    return pos, quat, vel, np.asarray(rate_body, dtype=np.float64) * _FLIP_B


def from_ned(pos_ned, quat_ned_frd, vel_ned, rate_frd):
    """(pos_w, quat_w, vel_w, rate_b) in our frames from NED world / FRD body values (velocity in the NED world);
    the quaternion with w >= 0."""
    pos, quat, vel, rate = _swap(pos_ned, quat_ned_frd, vel_ned, rate_frd)
    return pos, (-quat if quat[0] < 0 else quat), vel, rate


def to_ned(pos_w, quat_w, vel_w, rate_b):
    """The inverse of ``from_ned``: (pos, quat, vel, rate) in NED world / FRD body of a state in our frames."""
    return _swap(pos_w, quat_w, vel_w, rate_b)


def to_state(odom: Odometry, dof: int) -> StateSample:
    """The state the daemon flies: the record checked, put in our frames, and projected onto ``dof`` (3: x, y, yaw,
    their rates; 6: everything). OdometryError says why a record is refused."""
    if odom.frame not in FRAMES:
        raise OdometryError(f"odometry frame {odom.frame!r}: expected one of {', '.join(FRAMES)}")
    if odom.quality < 0:
        raise OdometryError(f"odometry quality {odom.quality}: the source says its odometry has failed")
    pos, quat, vel, rate = (np.asarray(v, dtype=np.float64).reshape(-1)
                            for v in (odom.pos, odom.quat, odom.lin_vel, odom.ang_vel_b))
    if pos.shape != (3,) or quat.shape != (4,) or vel.shape != (3,) or rate.shape != (3,):
        raise OdometryError("odometry of the wrong size")
    if not (np.isfinite(pos).all() and np.isfinite(quat).all() and np.isfinite(vel).all()
            and np.isfinite(rate).all()):
        raise OdometryError("non-finite odometry")
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise OdometryError("attitude quaternion not unit")
    quat = quat / norm
    if odom.frame == FRAME_NED:
        body_vel = vel * _FLIP_B  # FRD -> FLU, when the velocity is in the body frame
        pos, quat, vel, rate = from_ned(pos, quat, vel, rate)
        if odom.vel_in_body:
            vel = body_vel
    if odom.vel_in_body:
        vel = quat_rotate(quat, vel)
    if dof == 3:
        # The planar robot ignores z, vz, roll and pitch: a source that reports them wildly is broken.
        lim = PLANAR_LIMITS
        tilt = 2.0 * math.asin(min(1.0, math.hypot(quat[1], quat[2])))
        roll_pitch_rate = max(abs(rate[0]), abs(rate[1]))
        if abs(pos[2]) > lim["z"] or abs(vel[2]) > lim["vz"] or tilt > lim["tilt"] \
                or roll_pitch_rate > lim["roll_pitch_rate"]:
            raise OdometryError(f"3-DOF state out of plane (z {pos[2]:.3g} m, vz {vel[2]:.3g} m/s, tilt "
                                f"{tilt:.3g} rad, roll/pitch rate {roll_pitch_rate:.3g} rad/s)")
        return StateSample(pos[:2], quat_yaw(quat), vel[:2], rate[2:3], odom.stamp, odom.t_rx, odom.t_src)
    return StateSample(pos, quat, vel, rate, odom.stamp, odom.t_rx, odom.t_src)


class MocapDifferentiator:
    """Velocities of a pose-only source (MAVLink ATT_POS_MOCAP) from successive samples (first-order low-pass on the
    differences), over the samples' arrival times. None until two samples less than ``max_gap_s`` apart have arrived
    (after a gap the velocity is unknown, not zero). The angular velocity is in the body frame (q0* ⊗ q)."""

    def __init__(self, alpha: float = 0.5, max_gap_s: float = 0.5) -> None:
        self.alpha = alpha
        self.max_gap_s = max_gap_s
        self.prev: tuple[float, np.ndarray, np.ndarray] | None = None  # the last sample: (time, position, attitude)
        self.v: np.ndarray | None = None
        self.w: np.ndarray | None = None

    def update(self, t: float, pos: np.ndarray, q: np.ndarray):
        out = (None, None)
        if self.prev is not None:
            t0, p0, q0 = self.prev
            dt = t - t0
            if dt > self.max_gap_s or dt <= 1e-4:
                self.v = self.w = None  # a gap (or two samples at once): start over
            else:
                v = (pos - p0) / dt
                dq = np.array([q0[0] * q[0] + q0[1:] @ q[1:],
                               *(q0[0] * q[1:] - q[0] * q0[1:] - np.cross(q0[1:], q[1:]))])  # q0* ⊗ q
                if dq[0] < 0:
                    dq = -dq
                w = 2.0 * dq[1:] / dt
                self.v = v if self.v is None else self.alpha * v + (1 - self.alpha) * self.v
                self.w = w if self.w is None else self.alpha * w + (1 - self.alpha) * self.w
                out = (self.v.copy(), self.w.copy())
        self.prev = (t, pos, q)
        return out
