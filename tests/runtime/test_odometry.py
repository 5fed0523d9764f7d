"""The one odometry projection (runtime/odometry.py): frames against values worked out by hand, the checks every link
now shares, and the planar limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hypergnc.rotation import quat_rotate, quat_yaw, yaw_quat
from hypergnc.runtime.odometry import (
    FRAME_NED,
    FRAME_WORLD,
    PLANAR_LIMITS,
    Odometry,
    OdometryError,
    from_ned,
    to_ned,
    to_state,
)


def test_ned_to_our_frames_by_hand():
    """North 1, East 2, Down 3 is (x East, y North, z Up) = (2, 1, -3); a level robot facing North (q = 1) faces
    +90 deg about Up; FRD rates (p, q, r) are FLU (p, -q, -r); a NED velocity maps like a position."""
    pos, quat, vel, rate = from_ned([1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0], [0.1, 0.2, 0.3], [0.01, 0.02, 0.03])
    np.testing.assert_allclose(pos, [2.0, 1.0, -3.0])
    np.testing.assert_allclose(vel, [0.2, 0.1, -0.3])
    np.testing.assert_allclose(rate, [0.01, -0.02, -0.03])
    assert quat_yaw(quat) == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(quat_rotate(quat, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-12)  # forward = North
    np.testing.assert_allclose(quat_rotate(quat, [0.0, 1.0, 0.0]), [-1.0, 0.0, 0.0], atol=1e-12)  # left = West
    # heading 30 deg East of North about Down = 60 deg about Up; the round trip gives the same rotation back
    q_ned = yaw_quat(math.radians(30.0))
    _, q_w, _, _ = from_ned([0, 0, 0], q_ned, [0, 0, 0], [0, 0, 0])
    assert quat_yaw(q_w) == pytest.approx(math.radians(60.0))
    back = to_ned(*from_ned([1.0, 2.0, 3.0], q_ned, [0.1, 0.2, 0.3], [0.01, 0.02, 0.03]))
    for got, want in zip(back, ([1.0, 2.0, 3.0], q_ned, [0.1, 0.2, 0.3], [0.01, 0.02, 0.03])):
        assert np.allclose(got, want) or np.allclose(got, -np.asarray(want))  # ±q: the same rotation


def test_to_state_projects_and_rotates_body_velocities_once():
    q = yaw_quat(0.7)
    odom = Odometry(np.array([0.4, -0.3, 0.0]), np.array(q), np.array([0.2, 0.0, 0.0]), np.array([0, 0, 0.05]),
                    FRAME_WORLD, vel_in_body=True, stamp=7, t_rx=1.5)
    s = to_state(odom, 3)
    np.testing.assert_allclose(s.pos_w, [0.4, -0.3])
    np.testing.assert_allclose(s.lin_vel_w, [0.2 * math.cos(0.7), 0.2 * math.sin(0.7)])
    assert s.att == pytest.approx(0.7) and s.ang_vel_b == pytest.approx([0.05]) and (s.stamp, s.t_rx) == (7, 1.5)
    s6 = to_state(Odometry(odom.pos, 1.02 * odom.quat, odom.lin_vel, odom.ang_vel_b), 6)
    assert np.linalg.norm(s6.att) == pytest.approx(1.0) and s6.pos_w.shape == (3,)  # normalized
    ned = to_state(Odometry(np.array([1.4, -0.6, 0.0]), np.array([1.0, 0, 0, 0]), np.array([0.1, 0.0, 0.0]),
                            np.zeros(3), FRAME_NED, vel_in_body=True), 3)
    np.testing.assert_allclose(ned.pos_w, [-0.6, 1.4])
    np.testing.assert_allclose(ned.lin_vel_w, [0.0, 0.1], atol=1e-12)  # forward, facing North


@pytest.mark.parametrize("bad, why", [
    (dict(pos=[np.nan, 0, 0]), "non-finite"), (dict(quat=[np.inf, 0, 0, 0]), "non-finite"),
    (dict(quat=[0.0, 0, 0, 0]), "not unit"), (dict(quat=[2.0, 0, 0, 0]), "not unit"),
    (dict(lin_vel=[0, 0]), "wrong size"), (dict(frame="enu"), "frame"),
    (dict(pos=[0, 0, PLANAR_LIMITS["z"] + 1]), "out of plane"), (dict(lin_vel=[0, 0, PLANAR_LIMITS["vz"] + 1]),
                                                                 "out of plane"),
    (dict(quat=[math.cos(0.15), math.sin(0.15), 0, 0]), "out of plane"),  # tilt 0.3 rad > 0.2
    (dict(ang_vel_b=[0, PLANAR_LIMITS["roll_pitch_rate"] + 1, 0]), "out of plane")])
def test_refused_records_name_why(bad, why):
    fields = dict(pos=[0.1, 0.2, 0.0], quat=[1.0, 0, 0, 0], lin_vel=[0, 0, 0], ang_vel_b=[0, 0, 0])
    frame = bad.pop("frame", FRAME_WORLD)
    fields.update(bad)
    with pytest.raises(OdometryError, match=why):
        to_state(Odometry(**{k: np.asarray(v, dtype=float) for k, v in fields.items()}, frame=frame), 3)


def test_a_6dof_robot_takes_what_a_planar_one_refuses():
    tilted = Odometry(np.array([0.0, 0.0, 12.0]), np.array([math.cos(0.5), math.sin(0.5), 0, 0]), np.zeros(3),
                      np.array([3.0, 0.0, 0.0]))
    with pytest.raises(OdometryError):
        to_state(tilted, 3)
    s = to_state(tilted, 6)
    assert s.pos_w[2] == 12.0 and s.att.shape == (4,)
