"""The MCAP flight log: a ROS 2 bag that ``rosbags`` reads back as flown, CDR equal to ROS 2's, old JSON logs
still read and plotted."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import make_daemon, random_states, require

from hypergnc.rotation import quat_rotate_inverse, yaw_quat
from hypergnc.runtime import ros2log
from hypergnc.runtime.flightlog import RECORDS, TOPICS, LogError, McapLog, read_mcap
from hypergnc.runtime.observation import RobotState
from hypergnc.runtime.transport import ArmRequest

OLD_LOG = Path(__file__).parent / "data" / "flight_json_v1.mcap"  # written by the JSON logger of earlier versions


def _rosbags():
    require("rosbags")
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    return AnyReader, get_typestore(Stores.ROS2_HUMBLE)


def _read_bag(path):
    """{topic: [(log time ns, message)]} and {topic: type} as rosbags sees the bag: the standard types decoded with
    rosbags' own copy of ROS 2's definitions (not the schemas in the file), ours with the file's."""
    AnyReader, humble = _rosbags()
    out, types = {}, {}
    with AnyReader([Path(path)]) as reader:
        for conn in reader.connections:
            types[conn.topic] = conn.msgtype
        for conn, t, raw in reader.messages():
            own = conn.msgtype.startswith("hypergnc_msgs/")
            msg = reader.deserialize(raw, conn.msgtype) if own else humble.deserialize_cdr(raw, conn.msgtype)
            out.setdefault(conn.topic, []).append((t, msg))
    return out, types


def _fly(policy, tmp_path, n=30):
    """A daemon flying DOCK from random states with an MCAP log: (daemon, path, [(t, state, command sent)])."""
    d, tr = make_daemon(policy, log_path=str(tmp_path / "flight.mcap"))
    d.open_log()
    tr.push(ArmRequest(True))
    flown = []
    t0 = time.monotonic() + 1.0  # the cycles' clock, ahead of the arming event's
    for k, s in enumerate(random_states(n, seed=3)):
        t = t0 + k * d.wall_period_s
        s.t_rx = t
        if k != 10:  # one cycle without a fresh state: flown from the last one, logged with it
            tr.push(s)
        sent = len(tr.sent)
        cmd = d.cycle(t + 1e-3)
        flown.append((t + 1e-3, d.state, cmd if len(tr.sent) > sent else None))
    d.close_log()
    return d, Path(d.log_path), flown


def test_rosbags_reads_every_topic_back_as_flown(policy, tmp_path):
    d, path, flown = _fly(policy, tmp_path)
    bag, types = _read_bag(path)
    # every topic but the loop timing, which run() writes (the HIL test reads it)
    assert types == TOPICS and all(bag.get(t) for t in TOPICS if t != "/hypergnc/timing"), {
        k: len(v) for k, v in bag.items()}
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        (meta,) = [m for m in make_reader(fh).iter_metadata() if m.name == "hypergnc"]
    offset = int(meta.metadata["wall_minus_monotonic_ns"])
    assert meta.metadata["robot"] == "floating_platform"
    # log times on the wall clock (this year, not 1970), header stamps the same
    assert abs(bag["/hypergnc/cycle"][0][0] * 1e-9 - time.time()) < 3600
    states, tfs, commands = bag["/hypergnc/state"], bag["/tf"], bag["/hypergnc/command"]
    cycles, goals = bag["/hypergnc/cycle"], bag["/hypergnc/goal"]
    assert len(states) == len(tfs) == len(commands) == len(cycles) == len(goals) == len(flown)
    for (t, st, cmd), (ts, odo), (_, tf), (tc, c), (_, arr), (_, goal) in zip(flown, states, tfs, cycles,
                                                                               commands, goals):
        mono_ns = round(t * 1e9)
        assert c.t_monotonic_ns == mono_ns and ts == tc == mono_ns + offset
        assert odo.header.stamp.sec * 10**9 + odo.header.stamp.nanosec == ts and odo.header.frame_id == "world"
        p, q = odo.pose.pose.position, odo.pose.pose.orientation
        assert [p.x, p.y, p.z] == [*st.pos_w, 0.0]
        assert np.allclose([q.w, q.x, q.y, q.z], yaw_quat(st.att), rtol=0, atol=1e-15)
        v_b = quat_rotate_inverse(np.asarray(yaw_quat(st.att)), np.array([*st.lin_vel_w, 0.0]))
        lin, ang = odo.twist.twist.linear, odo.twist.twist.angular
        assert np.allclose([lin.x, lin.y, lin.z], v_b, rtol=0, atol=1e-15) and odo.child_frame_id == "base_link"
        assert [ang.x, ang.y, ang.z] == [0.0, 0.0, st.ang_vel_b[0]]
        tt = tf.transforms[0].transform
        assert tf.transforms[0].child_frame_id == "base_link" and tt.translation.x == p.x and tt.rotation.w == q.w
        assert cmd is not None and np.array_equal(arr.data, cmd.astype(np.float32)) and arr.layout.dim[0].size == 8
        assert c.armed and c.safe == "" and c.dims == 2 and c.task == "docking"
        assert np.array_equal(c.embedding, d.embedding) and list(c.goal) == [0.5, 0.3]
        g = goal.pose
        assert [g.position.x, g.position.y] == [0.5, 0.3]
        assert np.allclose([g.orientation.w, g.orientation.z], [math.cos(0.25), math.sin(0.25)], atol=1e-15)
    lat = [c.latency_us for _, c in cycles]
    assert [x for x in lat if not math.isnan(x)] == list(d.latency_us) and len(d.latency_us) >= len(flown) - 1
    assert all(c.fresh for _, c in cycles)  # one missing state is within the stale limit: still flying
    assert states[10][1].pose.pose.position.x == states[9][1].pose.pose.position.x  # the last state, again
    events = [(m.level, m.msg, m.name) for _, m in bag["/rosout"]]
    assert [e for _, e, _ in events] == [e for _, e in d.events] and {n for *_, n in events} == {"hypergnc"}
    assert events[0][:2] == (20, "armed")


def test_safe_cycles_log_their_reason_and_warn(policy, tmp_path):
    d, tr = make_daemon(policy, log_path=str(tmp_path / "f.mcap"))
    d.open_log()
    tr.push(ArmRequest(True))
    t = time.monotonic()
    (s,) = random_states(1)
    s.t_rx = t
    tr.push(s)
    d.cycle(t)
    for k in range(1, 6):  # no state: stale after 3 periods
        d.cycle(t + k * d.wall_period_s)
    d.close_log()
    bag, _ = _read_bag(d.log_path)
    safe = [c.safe for _, c in bag["/hypergnc/cycle"]]
    assert safe[:4] == ["", "", "", ""] and safe[4:] == ["no fresh state"] * 2
    assert all(not np.any(a.data) for _, a in bag["/hypergnc/command"][4:])
    warn = [m.msg for _, m in bag["/rosout"] if m.level == 30]
    assert warn == ["SAFE: no fresh state, all thrusters off"]
    rec = read_mcap(d.log_path)
    assert [c["safe"] for c in rec["/hypergnc/command"]][4:] == ["no fresh state"] * 2


def test_cdr_bytes_equal_ros2s_for_every_standard_type(policy, tmp_path):
    """Every message in the log decodes with ROS 2's own definitions (rosbags' Humble typestore, not the schemas in
    the file) and re-encodes to the very bytes written; the custom types round-trip through their schemas."""
    _, typestore = _rosbags()
    from mcap.reader import make_reader

    _, path, _ = _fly(policy, tmp_path, n=5)
    d, _ = make_daemon(policy, log_path=str(tmp_path / "run.mcap"))
    d.run(cycles=3)  # the loop itself: its timing records and shutdown event
    seen = set()
    for p in (path, tmp_path / "run.mcap"):
        with open(p, "rb") as fh:
            messages = list(make_reader(fh).iter_messages())
        for schema, channel, message in messages:
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            if schema.name.startswith("hypergnc_msgs/"):
                decoded = ros2log.deserialize(schema.name, message.data)
                assert ros2log.serialize(schema.name, decoded) == message.data
            else:
                msg = typestore.deserialize_cdr(message.data, schema.name)
                assert typestore.serialize_cdr(msg, schema.name) == message.data, schema.name
            seen.add(schema.name)
    assert seen == set(TOPICS.values())


def test_schemas_are_ros2s_own_definitions():
    """Each standard type's embedded schema is the text rosbag2 writes for it (rosbags generates it from its copy
    of ROS 2's definitions): a field dropped, renamed or reordered here fails."""
    _, typestore = _rosbags()
    for name in TOPICS.values():
        if not name.startswith("hypergnc_msgs/"):
            assert ros2log.schema_text(name) == typestore.generate_msgdef(name, ros_version=2)[0], name


def test_schema_names_are_what_foxglove_panels_draw():
    """Foxglove's 3D panel draws Odometry, PoseStamped and a /tf tree of TFMessage; its Log panel reads
    rcl_interfaces/msg/Log; all are embedded as ros2msg, so neither Foxglove nor rosbags needs ROS installed."""
    assert TOPICS["/hypergnc/state"] == "nav_msgs/msg/Odometry"
    assert TOPICS["/hypergnc/goal"] == "geometry_msgs/msg/PoseStamped"
    assert TOPICS["/tf"] == "tf2_msgs/msg/TFMessage" and TOPICS["/rosout"] == "rcl_interfaces/msg/Log"
    text = ros2log.schema_text("nav_msgs/msg/Odometry")
    assert text.count("\nMSG: ") == 9 and "MSG: geometry_msgs/Quaternion\nfloat64 x\n" in text


def test_six_dof_states_keep_the_quaternion_and_body_rates(tmp_path):
    log = McapLog(tmp_path / "six.mcap", dims=3)
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    st = RobotState(np.array([0.1, 0.2, 0.3]), q, np.array([0.01, -0.02, 0.03]), np.array([0.1, 0.2, -0.3]))
    log.cycle({"t_monotonic": 5.0, "mission_time_s": 1.0, "phase": 0, "task": "docking", "armed": True, "safe": None,
               "latency_us": None, "command": np.zeros(8), "state": st, "embedding": [1, 1, 0, 1, 0],
               "goal": [0.0, 0.0, 0.5], "goal_att": q, "obstacles": [(np.array([1.0, 1.0, 1.0]), 0.2)]})
    log.close()
    rec = read_mcap(log.path)
    (s,) = rec["/hypergnc/state"]
    assert np.allclose(s["att"], q, atol=1e-15) and np.allclose(s["lin_vel_w"], st.lin_vel_w, atol=1e-15)
    assert s["pos"] == [0.1, 0.2, 0.3] and s["ang_vel_b"] == [0.1, 0.2, -0.3]
    (m,) = rec["/hypergnc/mission"]
    assert m["obstacles"] == [[1.0, 1.0, 1.0, 0.2]] and m["goal"] == [0.0, 0.0, 0.5]
    assert rec["/hypergnc/command"][0]["latency_us"] is None and rec["/hypergnc/command"][0]["safe"] is None


def test_plot_reads_the_new_and_the_old_logs(policy, tmp_path):
    require("matplotlib")
    from hypergnc.logplot import plot_log

    old = read_mcap(OLD_LOG)
    assert set(RECORDS) <= set(old) and len(old["/hypergnc/command"]) == 25 and len(old["/hypergnc/timing"]) == 25
    assert old["/hypergnc/state"][3]["pos"] == pytest.approx([0.036, 0.024])
    assert [e["event"] for e in old["/hypergnc/events"]] == ["armed", "phase 2/2: point_navigation"]
    _, path, flown = _fly(policy, tmp_path, n=12)
    new = read_mcap(path)
    assert set(RECORDS) <= set(new) and len(new["/hypergnc/state"]) == len(new["/hypergnc/command"]) == 12
    for rec, (_, st, _) in zip(new["/hypergnc/state"], flown):  # the JSON record's fields, as flown
        assert rec["pos"] == list(st.pos_w) and rec["att"] == pytest.approx([st.att], abs=1e-12)
        assert rec["lin_vel_w"] == pytest.approx(list(st.lin_vel_w), abs=1e-15)
    assert [c["command"] for c in new["/hypergnc/command"]] == [list(c.astype(np.float32)) for *_, c in flown]
    for log, out in ((OLD_LOG, "old"), (path, "new")):
        pngs = plot_log(log, tmp_path / out)
        assert [p.name for p in pngs] == ["trajectory.png", "errors.png", "thrusters.png", "timing.png"]
        assert all(p.stat().st_size > 5000 for p in pngs)


def test_bad_logs_are_clear_errors(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError, match="not a readable MCAP log"):
        read_mcap(junk)
    with pytest.raises(LogError, match="does not exist"):
        read_mcap(tmp_path / "none.mcap")
    good = ros2log.serialize("rcl_interfaces/msg/Log", {"msg": "armed"})
    with pytest.raises(ros2log.CdrError, match="cut short|bad CDR string"):
        ros2log.deserialize("rcl_interfaces/msg/Log", good[:-6])
    with pytest.raises(ros2log.CdrError, match="encapsulation"):
        ros2log.deserialize("rcl_interfaces/msg/Log", b"\x01" + good[1:])
    with pytest.raises(ros2log.CdrError, match="36 values"):
        ros2log.serialize("geometry_msgs/msg/PoseWithCovariance", {"covariance": [0.0]})
    log = McapLog(tmp_path / "x.mcap")
    with pytest.raises(LogError, match="yaw or a quaternion"):
        log.cycle({"t_monotonic": 1.0, "mission_time_s": 0.0, "phase": 0, "task": "docking", "armed": False,
                   "safe": None, "command": None, "embedding": [], "state": RobotState([0, 0], [1.0, 0.0], [0, 0],
                                                                                         [0.0])})
    log.close()
