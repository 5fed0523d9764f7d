"""The ROS 2 link: CDR bytes against an independent ROS 2 serializer, topics, refused samples."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import FP, require

from hypergnc.links import ros2_msgs as m

require("cyclonedds")


rosbags = require("rosbags.typesys")


TS = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)


T = TS.types


def _ref(typename, **kw):
    return T[typename](**kw)


def _time(sec, nsec):
    return _ref("builtin_interfaces/msg/Time", sec=sec, nanosec=nsec)


def _header(sec, nsec, frame):
    return _ref("std_msgs/msg/Header", stamp=_time(sec, nsec), frame_id=frame)


def _vec(x, y, z):
    return _ref("geometry_msgs/msg/Vector3", x=x, y=y, z=z)


CASES = {
    "nav_msgs/msg/Odometry": (
        m.Odometry(m.Header(m.Time(5, 6), "world"), "base_link",
                   m.PoseWithCovariance(m.Pose(m.Point(1.0, -2.0, 0.5), m.Quaternion(x=0.1, y=0.2, z=0.3, w=0.927)),
                                        [float(i) for i in range(36)]),
                   m.TwistWithCovariance(m.Twist(m.Vector3(0.1, 0.2, 0.3), m.Vector3(-0.4, 0.5, 0.6)))),
        lambda: _ref("nav_msgs/msg/Odometry", header=_header(5, 6, "world"), child_frame_id="base_link",
                     pose=_ref("geometry_msgs/msg/PoseWithCovariance", pose=_ref(
                         "geometry_msgs/msg/Pose", position=_ref("geometry_msgs/msg/Point", x=1.0, y=-2.0, z=0.5),
                         orientation=_ref("geometry_msgs/msg/Quaternion", x=0.1, y=0.2, z=0.3, w=0.927)),
                         covariance=np.arange(36, dtype=np.float64)),
                     twist=_ref("geometry_msgs/msg/TwistWithCovariance", twist=_ref(
                         "geometry_msgs/msg/Twist", linear=_vec(0.1, 0.2, 0.3), angular=_vec(-0.4, 0.5, 0.6)),
                         covariance=np.zeros(36)))),
    "std_msgs/msg/Float32MultiArray": (
        m.Float32MultiArray(m.MultiArrayLayout([m.MultiArrayDimension("thrusters", 8, 8)], 0),
                            [0.0, 1.0, 0.25, 0.5, 0.75, 1.0, 0.0, 0.125]),
        lambda: _ref("std_msgs/msg/Float32MultiArray", layout=_ref(
            "std_msgs/msg/MultiArrayLayout", dim=[_ref("std_msgs/msg/MultiArrayDimension", label="thrusters", size=8,
                                                        stride=8)], data_offset=0),
            data=np.array([0.0, 1.0, 0.25, 0.5, 0.75, 1.0, 0.0, 0.125], dtype=np.float32))),
    "diagnostic_msgs/msg/DiagnosticArray": (
        m.DiagnosticArray(m.Header(m.Time(1, 2), ""), [m.DiagnosticStatus(1, "hypergnc", "no fresh state", "ns",
                                                                          [m.KeyValue("armed", "true")])]),
        lambda: _ref("diagnostic_msgs/msg/DiagnosticArray", header=_header(1, 2, ""), status=[_ref(
            "diagnostic_msgs/msg/DiagnosticStatus", level=1, name="hypergnc", message="no fresh state",
            hardware_id="ns", values=[_ref("diagnostic_msgs/msg/KeyValue", key="armed", value="true")])])),
    "std_msgs/msg/Bool": (m.Bool(True), lambda: _ref("std_msgs/msg/Bool", data=True)),
    "std_msgs/msg/Int32": (m.Int32(-3), lambda: _ref("std_msgs/msg/Int32", data=-3)),
    "std_msgs/msg/String": (m.String("phase 2/3: inspection"),
                            lambda: _ref("std_msgs/msg/String", data="phase 2/3: inspection")),
}


@pytest.mark.parametrize("typename", list(CASES))
def test_cdr_bytes_equal_the_ros2_serializer(typename):
    ours, ref = CASES[typename]
    theirs = bytes(TS.serialize_cdr(ref(), typename))
    assert ours.serialize() == theirs
    assert type(ours).deserialize(theirs) == ours
    pkg, _, name = typename.split("/")
    assert type(ours).__idl_typename__ == f"{pkg}::msg::dds_::{name}_"  # ROS 2's DDS type name


def _pair():
    from hypergnc.hil.rig import ros2_pair
    from hypergnc.runtime import Policy

    return ros2_pair(Policy.load(FP).spec)


def _poll_until(transport, plant, n=1, timeout=5.0):
    out, t0 = [], time.monotonic()
    while len(out) < n and time.monotonic() - t0 < timeout:
        out += transport.poll()
        plant.poll(time.monotonic())
        time.sleep(0.01)
    return out


def test_odometry_becomes_a_world_frame_state_and_bad_samples_are_refused():
    from hypergnc.rotation import yaw_quat
    from hypergnc.runtime.transport import ArmRequest, MissionRequest, StateSample

    transport, plant = _pair()
    try:
        yaw = 0.7
        plant.send_odometry([0.4, -0.3], yaw_quat(yaw), [0.2, -0.1], [0.05])
        st = [e for e in _poll_until(transport, plant) if isinstance(e, StateSample)]
        assert st, "no state over DDS"
        s = st[0]
        np.testing.assert_allclose(s.pos_w, [0.4, -0.3], atol=1e-9)
        np.testing.assert_allclose(s.lin_vel_w, [0.2, -0.1], atol=1e-9)  # body twist rotated back to the world
        assert s.att == pytest.approx(yaw) and s.ang_vel_b == pytest.approx([0.05])
        plant.send_odometry([np.nan, 0.0], yaw_quat(0.0), [0.0, 0.0], [0.0])
        plant.send_odometry([0.0, 0.0], [0.5, 0.5, 0.0, 0.0], [0.0, 0.0], [0.0])  # tilted 90 deg: not planar
        plant.send_odometry([0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [0.0, 0.0], [0.0])  # not unit
        t0 = time.monotonic()
        while transport.counters["frames_rejected"] < 3 and time.monotonic() - t0 < 5:
            assert not [e for e in transport.poll() if isinstance(e, StateSample)]
            time.sleep(0.01)
        assert transport.counters["frames_rejected"] == 3
        plant.arm()
        plant.io.writers["mission"].write(m.Float32MultiArray(data=[0.9, 0.9, 0.0, 0.9, 0.0, 1.0]))
        plant.io.writers["mission"].write(m.Float32MultiArray(data=[0.9, 0.9]))  # malformed: refused, counted
        plant.io.writers["phase"].write(m.Int32(2))
        ev = _poll_until(transport, plant, 3)
        assert any(isinstance(e, ArmRequest) and e.arm for e in ev)
        assert any(isinstance(e, MissionRequest) and e.task_index == 1 and e.embedding == pytest.approx(
            (0.9, 0.9, 0.0, 0.9, 0.0)) for e in ev)
        assert any(isinstance(e, MissionRequest) and e.phase_index == 2 for e in ev)
        assert transport.counters["requests_malformed"] == 1
        transport.send_command(np.array([1.0, 0, 0, 0, 0, 0, 0, 1.0]))
        t0 = time.monotonic()
        while not plant.commands_rx and time.monotonic() - t0 < 5:
            plant.poll(time.monotonic())
            time.sleep(0.01)
        np.testing.assert_array_equal(plant.outputs(), [1.0, 0, 0, 0, 0, 0, 0, 1.0])
    finally:
        transport.close()
        plant.close()
