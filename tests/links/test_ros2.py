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


# ---------------------------------------------------------------------------------------------- px4_msgs
PX4 = ("VehicleOdometry", "ActuatorMotors")


def _px4_typestore():
    """rosbags' typestore with px4_msgs read from the package's own .msg text (what a px4_msgs build compiles)."""
    store = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)
    for name in PX4:
        store.register(rosbags.get_types_from_msg((m.MSG_DIR / f"{name}.msg").read_text(), f"px4_msgs/msg/{name}"))
    return store


def test_px4_cdr_bytes_equal_rosbags_from_the_same_msg_text():
    store = _px4_typestore()
    odom = dict(timestamp=1_700_000_000_123_456, timestamp_sample=1_700_000_000_120_000, pose_frame=1,
                position=[1.5, -2.25, 0.125], q=[0.5, 0.5, -0.5, 0.5], velocity_frame=3, velocity=[0.1, 0.2, -0.3],
                angular_velocity=[0.01, -0.02, 0.03], position_variance=[1e-4, 2e-4, 3e-4],
                orientation_variance=[1e-3, 2e-3, 3e-3], velocity_variance=[1e-2, 2e-2, 3e-2], reset_counter=7,
                quality=-1)
    motors = dict(timestamp=42, timestamp_sample=41, reversible_flags=0x0005,
                  control=[0.0, 1.0, 0.25, 0.5, 0.75, 1.0, 0.0, 0.125] + [float("nan")] * 4)
    for name, values in (("VehicleOdometry", odom), ("ActuatorMotors", motors)):
        typename = f"px4_msgs/msg/{name}"
        ref = store.types[typename](**{k: np.array(v, dtype=np.float32) if isinstance(v, list) else v
                                       for k, v in values.items()})
        theirs = bytes(store.serialize_cdr(ref, typename))
        ours = getattr(m, name)(**values)
        assert ours.serialize() == theirs, name
        back = getattr(m, name).deserialize(theirs)
        for k, v in values.items():
            np.testing.assert_array_equal(np.asarray(getattr(back, k), dtype=np.float64),
                                          np.asarray(v, dtype=np.float32).astype(np.float64) if isinstance(v, list)
                                          else v)
        assert type(ours).__idl_typename__ == f"px4_msgs::msg::dds_::{name}_"
    assert m.VehicleOdometry.POSE_FRAME_NED == 1 and m.VehicleOdometry.VELOCITY_FRAME_BODY_FRD == 3
    assert m.ActuatorMotors.NUM_CONTROLS == 12


def test_a_msg_definition_the_reader_cannot_take_is_a_clear_error():
    with pytest.raises(ValueError, match="primitive fields only"):
        m.msg_struct("px4_msgs", "Bad", "uint64 timestamp\ngeometry_msgs/Point p\n")


def _px4_pair(clock_synced=True):
    from hypergnc.hil.rig import px4_pair
    from hypergnc.runtime import Policy

    return px4_pair(Policy.load(FP).spec, clock_synced=clock_synced)


def _states(transport, plant, n=1, timeout=5.0):
    from hypergnc.runtime.transport import StateSample

    return [e for e in _poll_until(transport, plant, n, timeout) if isinstance(e, StateSample)]


def test_px4_vehicle_odometry_is_converted_once_and_motors_go_out_normalized():
    """PX4's NED pose / FRD body arrives as the world state (East, North, Up): North 1.4, East -0.6 is (-0.6, 1.4);
    heading 0.5 rad from North is pi/2 - 0.5 about Up; a body-FRD forward velocity is forward; FRD yaw rate r is -r.
    ActuatorMotors carries the commands in [0, 1], NaN on the motors the robot does not have, the state's
    timestamp_sample echoed and a µs timestamp."""
    import math

    from hypergnc.rotation import yaw_quat

    transport, plant = _px4_pair()
    try:
        vo = m.VehicleOdometry
        plant.send_vehicle_odometry([1.4, -0.6, 0.0], yaw_quat(0.5), [0.2, 0.0, 0.0], [0.0, 0.0, 0.3],
                                    velocity_frame=vo.VELOCITY_FRAME_BODY_FRD)
        (s,) = _states(transport, plant)
        np.testing.assert_allclose(s.pos_w, [-0.6, 1.4], atol=1e-6)
        assert s.att == pytest.approx(math.pi / 2 - 0.5, abs=1e-6)
        np.testing.assert_allclose(s.lin_vel_w, 0.2 * np.array([math.cos(s.att), math.sin(s.att)]), atol=1e-6)
        assert s.ang_vel_b == pytest.approx([-0.3], abs=1e-6) and isinstance(s.stamp, int)
        transport.set_stamp(s.stamp)
        t0 = time.time()
        transport.send_command(np.array([1.0, 0, 0, 0, 0, 0, 0.5, 1.0]))
        got = []
        while not got and time.time() - t0 < 5:
            got = plant.io.take("thrusters")
            time.sleep(0.01)
        (msg,) = got
        c = np.asarray(msg.control)
        np.testing.assert_array_equal(c[:8], [1.0, 0, 0, 0, 0, 0, 0.5, 1.0])
        assert np.isnan(c[8:]).all()
        assert msg.timestamp_sample == s.stamp and abs(msg.timestamp * 1e-6 - t0) < 5.0 and msg.reversible_flags == 0
    finally:
        transport.close()
        plant.close()


PX4_BAD = {
    "nan_position": dict(position=[float("nan"), 0.0, 0.0]),
    "nan_attitude": dict(q=[float("nan"), 0.0, 0.0, 0.0]),  # PX4: attitude unknown
    "non_unit_quaternion": dict(q=[0.5, 0.0, 0.0, 0.5]),
    "tilted": dict(q=[0.7071068, 0.7071068, 0.0, 0.0]),  # rolled 90 deg: off the platform's plane
    "pose_frame_frd": dict(pose_frame=2),
    "pose_frame_unknown": dict(pose_frame=0),
    "velocity_frame_unknown": dict(velocity_frame=0),
    "velocity_frame_frd": dict(velocity_frame=2),
    "no_timestamp": dict(timestamp_sample=0, timestamp=0),
    "sampled_after_published": dict(timestamp_sample=10 ** 15 + 1, timestamp=10 ** 15),
}


@pytest.mark.parametrize("case", sorted(PX4_BAD))
def test_px4_malformed_vehicle_odometry_is_refused_and_counted(case):
    transport, plant = _px4_pair()
    try:
        plant.send_vehicle_odometry([0.1, 0.2, 0.0], [1.0, 0, 0, 0], [0, 0, 0], [0, 0, 0], **PX4_BAD[case])
        t0 = time.monotonic()
        while transport.counters["frames_rejected"] < 1 and time.monotonic() - t0 < 5:
            assert not _states(transport, plant, timeout=0.01)
        assert transport.counters["frames_rejected"] == 1 and transport.counters["states"] == 0, transport.last_error
    finally:
        transport.close()
        plant.close()


def _send_at(plant, sampled_wall_s, publish_delay_s=0.0):
    plant.send_vehicle_odometry([0.1, 0.2, 0.0], [1.0, 0, 0, 0], [0, 0, 0], [0, 0, 0], t_wall=sampled_wall_s,
                                publish_delay_s=publish_delay_s)


@pytest.mark.parametrize("clock_synced", [False, True])
def test_px4_a_sample_is_as_old_as_its_timestamps_say(clock_synced):
    """Sampled 2 s ago on the wall clock and published at once: 2 s old with clock_synced (a time-synchronized PX4
    client), as old as its reception without (PX4's clock is its own). Published 0.8 s after it was sampled
    (timestamp - timestamp_sample, both on PX4's clock): 0.8 s old on arrival either way. A timestamp_sample behind
    the newest accepted is dropped as old."""
    transport, plant = _px4_pair(clock_synced)
    try:
        t = time.time()
        _send_at(plant, t - 2.0)
        (s,) = _states(transport, plant)
        assert s.t_rx - s.t_src == pytest.approx(2.0 if clock_synced else 0.0, abs=0.2)
        _send_at(plant, t - 0.8, publish_delay_s=0.8)
        (s,) = _states(transport, plant)
        assert s.t_rx - s.t_src == pytest.approx(0.8, abs=0.2)
        _send_at(plant, t - 1.5)
        t0 = time.monotonic()
        while not transport.counters["old_states_dropped"] and time.monotonic() - t0 < 5:
            assert not _states(transport, plant, timeout=0.01)
        assert transport.counters["old_states_dropped"] == 1
    finally:
        transport.close()
        plant.close()


def test_px4_a_sample_published_late_makes_the_daemon_go_safe():
    from hypergnc.runtime import Policy
    from hypergnc.runtime.daemon import Daemon, DaemonCfg

    transport, plant = _px4_pair(clock_synced=False)
    try:
        d = Daemon(Policy.load(FP), transport, [{"task": "docking", "goal": [0.3, 0.2], "goal_att": 0.0,
                                                 "duration_s": 5.0}], DaemonCfg(arm_on_start=True))
        _send_at(plant, time.time() - 2.0, publish_delay_s=2.0)
        t0 = time.monotonic()
        while d.state is None and time.monotonic() - t0 < 5:
            d.cycle()
            time.sleep(0.01)
        assert d.state is not None and d.safe_reason.startswith("state ") and d.safe_reason.endswith("ms old")
    finally:
        transport.close()
        plant.close()


def test_run_px4_namespace_puts_the_px4_topics_under_the_vehicles_prefix():
    """`hypergnc run --px4 --px4-namespace px4_1` reads /px4_1/fmu/out/vehicle_odometry and writes
    /px4_1/fmu/in/actuator_motors (PX4's multi-vehicle names); a name ROS 2 would refuse, or the option without
    --px4, is a one-line user error."""
    from click.testing import CliRunner

    from hypergnc.cli import main
    from hypergnc.links import LinkConfigError
    from hypergnc.links.ros2 import open_px4, open_transport
    from hypergnc.runtime import Policy

    spec = Policy.load(FP).spec
    for prefix, expected in (("px4_1", "rt/px4_1/fmu/"), ("/px4_2/", "rt/px4_2/fmu/"), ("", "rt/fmu/")):
        t = open_px4(spec, True, {"domain": 171, "namespace": "hgnc_ns", "px4_namespace": prefix})
        try:
            assert t.io.readers["odom"].topic.name == expected + "out/vehicle_odometry"
            assert t.io.writers["thrusters"].topic.name == expected + "in/actuator_motors"
        finally:
            t.close()
    for bad in ("1px4", "px4-1", "a/b"):
        with pytest.raises(LinkConfigError, match="a ROS 2 name"):
            open_px4(spec, True, {"domain": 171, "px4_namespace": bad})
    with pytest.raises(LinkConfigError, match="for --px4 only"):
        open_transport(spec, True, {"domain": 171, "px4_namespace": "px4_1"})
    r = CliRunner().invoke(main, ["run", "--model", str(FP), "--px4", "--px4-namespace", "px4-1", "--domain", "171"])
    assert r.exit_code == 1 and "a ROS 2 name" in r.output and "Traceback" not in r.output, r.output
    assert "--px4-namespace" in CliRunner().invoke(main, ["run", "--help"]).output
