"""The HIL harness: missions flown over each link against the plants, faults, the run command, flight logs."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from conftest import DOCK, FP, ROOT, require

# ---------------------------------------------------------------------------------------------- harness
# Measured (4 runs per link, time scale 4, shipped platform policy): time to all-off 0.30-0.35 s for a link drop (the
# board's TTL), 0.60-0.80 s for corrupted frames and 0.60-0.75 s for 1 s-late states (the daemon's 3-period stale
# limit, 0.6 s, plus up to one cycle); docking e_p 0.006-0.010 m after the faults (0.009-0.056 m with the previous
# policy). A daemon whose stale limit doubled (1.2 s) fails these.
TIME_TO_SAFE_S = 1.05


DELAY_TO_SAFE_S = 1.05


FAULTED_DOCKING_E_P = 0.10


def _fly(*args, time_scale=4.0, **kw):
    """run_hil at ``time_scale`` where this machine steps the plant that fast, else again at real time: a plant that
    falls behind the wall clock flies the robot slower than the daemon's mission runs (run_hil's plant_realtime),
    so its figures say nothing of real-time flight. A loaded machine keeps up at 1x (the plant needs ~10% of a
    core there)."""
    from hypergnc.hil.harness import run_hil

    r = run_hil(*args, time_scale=time_scale, **kw)
    if not r["plant_kept_up"] and time_scale > 1.0:
        r = run_hil(*args, time_scale=1.0, **kw)
    assert r["plant_kept_up"], ("the plant fell behind real time even at 1x", r["plant_realtime"])
    return r


@pytest.mark.parametrize("link", ["mavlink", "can"])
def test_harness_flies_and_every_fault_ends_safe(link):
    from hypergnc.hil.harness import parse_fault

    mission = [{"task": "docking", "goal": [0.6, 0.4], "goal_att": 0.8, "duration_s": 24}]
    faults = [parse_fault("link_drop:6:2"), parse_fault("corrupt:12:2")]
    r = _fly(FP, link, "sim", mission, faults, seed=0, echo=lambda *_: None)
    assert r["daemon"]["mission_complete"]
    # A loop stalled by a loaded machine reaches SAFE later by the stall, in mission time: the daemon's own worst
    # lateness (wall clock, scaled) is allowed on top; on a quiet machine it is a few ms.
    stall_s = r["loop_lateness_us"]["max"] * 1e-6 * r["time_scale"]
    for f in r["faults"]:
        assert f["ended_safe"] and f["recovered"], json.dumps({"fault": f, "stall_s": stall_s, "log": r["log"]})
        assert f["time_to_safe_s"] <= TIME_TO_SAFE_S + stall_s, (f, stall_s)
    assert r["frames_rejected"] > 0  # the corrupted frames
    assert r["latency_us"]["p50"] is not None and r["metrics"]["phases"][0]["task"] == "docking"
    assert r["metrics"]["phases"][0]["e_p"] < FAULTED_DOCKING_E_P


@pytest.mark.parametrize("link", ["mavlink", "can"])
def test_harness_flies_intball2_over_the_link(link):
    """6-DOF over the real codecs: quaternion state in (MAVLink ODOMETRY / CAN state frames), 8 duties out.
    Measured (3 runs per link): e_p 0.7-1.0 mm, e_o 1-3 mrad, once on MAVLink 9.9 mm / 0.10 rad (the loop's own
    thread timing); a wrong 6-DOF decode misses by metres and radians."""

    mission = [{"task": "docking", "goal": [0.6, 0.4, -0.3], "goal_att": [0.9553, 0.0, 0.2955, 0.0],
                "duration_s": 30}]
    r = _fly(ROOT / "models" / "intball2" / "bundle", link, "sim", mission, [], seed=0, echo=lambda *_: None)
    assert r["mission_ok"] and r["daemon"]["mission_complete"]
    (phase,) = r["metrics"]["phases"]
    assert phase["e_p"] < 0.03 and phase["e_o"] < 0.3, phase
    c = r["daemon"]["counters"]
    # every state the plant sent was read (not "4 per cycle": a loaded machine's plant thread sends fewer); the last
    # few can still be in flight when the loop stops
    assert c.get("bad_states", 0) == 0 and c.get("safe_cycles", 0) == 0
    assert c["states"] >= 0.97 * r["states_sent"] - 16, (c["states"], r["states_sent"])


def test_a_plant_slower_than_real_time_is_reported_and_fails_the_mission(monkeypatch):
    """A plant that cannot be stepped as fast as the (scaled) wall clock flies a slower-than-real-time robot: the
    report says how much of real time it kept, withholds mission_ok and tells the operator to lower the time
    scale, however well the phases went (the case of a loaded machine at 4x, which once docked short)."""
    import hypergnc.hil.plant as plant_mod
    from hypergnc.hil.harness import PLANT_REALTIME_MIN, format_report, run_hil

    make = plant_mod.make_plant

    def slow_plant(*a, **kw):
        p = make(*a, **kw)
        step = p.step

        def slow_step(cmd):
            time.sleep(p.dt / 4.0 * 1.6)  # 1.6 times the wall time a 4x harness has per step
            step(cmd)
        p.step = slow_step
        return p

    monkeypatch.setattr(plant_mod, "make_plant", slow_plant)
    phases = [{"task": "docking", "goal": [0.3, 0.2], "goal_att": 0.0, "duration_s": 3.0}]
    r = run_hil(FP, "mavlink", "sim", phases, [], time_scale=4.0, echo=lambda *_: None)
    assert r["plant_realtime"] < PLANT_REALTIME_MIN and not r["plant_kept_up"] and not r["mission_ok"], r
    assert "lower --time-scale" in format_report(r)
    monkeypatch.setattr(plant_mod, "make_plant", make)
    r = run_hil(FP, "mavlink", "sim", phases, [], time_scale=1.0, echo=lambda *_: None)
    assert r["plant_kept_up"] and r["plant_realtime"] > PLANT_REALTIME_MIN, r["plant_realtime"]
    assert "lower --time-scale" not in format_report(r)


def test_harness_delay_goes_safe_on_the_source_clock_and_a_stuck_valve_is_flown_against():
    from hypergnc.hil.harness import parse_fault

    mission = [{"task": "docking", "goal": [0.6, 0.4], "goal_att": 0.8, "duration_s": 36}]
    faults = [parse_fault("delay:6:3:1.0"), parse_fault("stuck_thruster:16:2:2")]
    r = _fly(FP, "mavlink", "sim", mission, faults, seed=0, echo=lambda *_: None)
    delay, stuck = r["faults"]
    # states 1 s late carry their source stamps: the daemon sees them age past 3 periods and goes all-off (later by
    # the loop's own measured stall on a loaded machine, as above)
    stall_s = r["loop_lateness_us"]["max"] * 1e-6 * r["time_scale"]
    assert delay["ended_safe"] and delay["recovered"], delay
    assert delay["time_to_safe_s"] <= DELAY_TO_SAFE_S + stall_s, (delay, stall_s)
    # and the late states are refused by their age, never flown: the plant stamps each with when it was measured
    # (it stamped them when sent, so they looked fresh, were flown 1 s late and, on a loaded machine, once spun the
    # platform past its rate limit: SAFE for the rest of the mission)
    assert r["daemon"]["counters"].get("old_state_cycles", 0) > 0, r["daemon"]["counters"]
    assert not any("resumed" in line for line in r["log"] if 6.0 < float(line[1:8]) < 9.0), r["log"][:12]
    # a valve stuck open cannot be switched off: the loop flies against it and docks again afterwards
    assert stuck["ended_safe"] and stuck["max_speed_mps"] < 1.0, json.dumps(stuck)
    assert stuck["recovered"] and stuck["goal_error_after_m"] <= 0.15, json.dumps({"fault": stuck, "log": r["log"]})
    assert r["daemon"]["mission_complete"]


def test_parse_fault_errors():
    from hypergnc.hil.harness import HilError, parse_fault

    assert parse_fault("stuck_thruster:1:2:3").arg == 3
    for bad, msg in (("link_drop:1", "expected"), ("boom:1:2", "kind"), ("delay:a:2", "numbers"),
                     ("corrupt:1:2:5", "fraction"), ("link_drop:1:0", "DURATION")):
        with pytest.raises(HilError, match=msg):
            parse_fault(bad)


def test_run_command_flies_against_the_plant(tmp_path):
    from hypergnc.hil.mavlink_plant import MavlinkPlantLink
    from hypergnc.hil.rig import free_udp_port
    from hypergnc.rotation import yaw_quat

    port = free_udp_port()
    plant = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", 8)
    log = tmp_path / "cycles.csv"
    proc = subprocess.Popen([sys.executable, "-m", "hypergnc.cli", "run", "--model", str(FP), "--mavlink",
                             f"udpout:127.0.0.1:{port}", "--arm", "--rate", "20", "--duration", "4", "--log",
                             str(log), "--mission", str(_mission_file(tmp_path))], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < 60:
            plant.poll(time.monotonic())
            plant.send_state(int(time.monotonic() * 1e6), [0.0, 0.0], yaw_quat(0.0), [0.0, 0.0], [0.0])
            time.sleep(0.02)
        out, _ = proc.communicate(timeout=30)
        for _ in range(20):
            plant.poll(time.monotonic())
            time.sleep(0.01)
    finally:
        if proc.poll() is None:
            proc.kill()
        plant.close()
    assert proc.returncode == 0, out
    rows = [ln.split(",") for ln in log.read_text().splitlines()[1:]]
    flown = [r for r in rows if r[4] == "1" and r[5] == "" and any(float(c) > 0 for c in r[7].split())]
    assert len(flown) > 10, "the daemon must actually fly (not sit in safe mode): " + out[-500:]
    assert plant.commands_rx > 10 and plant.heartbeats >= 1
    assert plant.last_heartbeat.type == 45  # MAV_TYPE_SPACECRAFT_ORBITER
    assert not plant.outputs().any()  # the last command: all off
    assert "stopped after" in out and log.read_text().count("\n") > 10


def _mission_file(tmp_path):
    import json

    path = tmp_path / "m.json"
    path.write_text(json.dumps(DOCK))
    return path


def test_hil_flight_log_is_a_ros2_bag_with_every_topic_and_plots(tmp_path):
    """`hil --log F.mcap`: a ROS 2 bag (profile ros2, CDR) that rosbags reads on every topic, a cycle record per
    daemon cycle and the daemon's events on /rosout; a second flight to the same name keeps the first; `hypergnc
    plot` draws the four PNGs. (tests/runtime/test_flightlog.py checks the values against the flown ones.)"""
    require("rosbags")
    from rosbags.highlevel import AnyReader

    from hypergnc.hil.harness import run_hil
    from hypergnc.logplot import plot_log
    from hypergnc.runtime.flightlog import TOPICS

    log = tmp_path / "flight.mcap"
    phases = [{"task": "docking", "goal": [0.3, 0.2], "goal_att": 0.0, "duration_s": 3.0},
              {"task": "point_navigation", "goal": [0.0, 0.0], "duration_s": 2.0}]
    r = run_hil(FP, "can", "sim", phases, [], time_scale=4.0, echo=lambda *_: None, log_path=str(log))
    assert r["daemon"]["log_path"] == str(log)
    with AnyReader([log]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        msgs = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()]
    counts = {t: sum(1 for tt, _ in msgs if tt == t) for t in types}
    assert types == TOPICS and all(counts.values()), counts
    cycles = [m for t, m in msgs if t == "/hypergnc/cycle"]
    assert len(cycles) == counts["/hypergnc/command"] == r["daemon"]["cycles"] >= 20
    assert counts["/hypergnc/state"] >= 20 and counts["/hypergnc/timing"] >= 20
    events = [m.msg for t, m in msgs if t == "/rosout"]
    assert events == [e["event"] for e in r["daemon"]["events"]]
    assert "armed" in events and any(e.startswith("phase 2/2: point_navigation") for e in events)
    commands = [m.data for t, m in msgs if t == "/hypergnc/command"]  # one per cycle, in the cycles' order
    flown = [cmd for c, cmd in zip(cycles, commands) if c.armed and not c.safe]
    assert flown and all(len(cmd) == 8 for cmd in flown) and any(cmd.any() for cmd in flown)
    assert {c.task for c in cycles} == {"docking", "point_navigation"}
    r2 = run_hil(FP, "can", "sim", phases[:1], [], time_scale=4.0, echo=lambda *_: None, log_path=str(log))
    assert r2["daemon"]["log_path"] == str(tmp_path / "flight.1.mcap") and log.stat().st_size > 0
    pngs = plot_log(log, tmp_path / "plots")
    assert [p.name for p in pngs] == ["trajectory.png", "errors.png", "thrusters.png", "timing.png"]
    assert all(p.stat().st_size > 5000 for p in pngs)


def test_hil_prints_the_daemons_events_as_they_happen():
    """`hil` streams the daemon's events (`make demo` is not silent until the end): each event line reaches echo
    while the flight goes on, in order, indented, and the report still lists them all."""
    from hypergnc.hil.harness import run_hil

    seen = []
    phases = [{"task": "docking", "goal": [0.3, 0.2], "goal_att": 0.0, "duration_s": 6.0}]
    r = run_hil(FP, "mavlink", "sim", phases, [], time_scale=4.0,
                echo=lambda line: seen.append((time.monotonic(), line)))
    returned = time.monotonic()
    events = [(t, line) for t, line in seen if line.startswith("  [")]
    assert [line[2:] for _, line in events] == r["log"] and r["log"], seen
    armed = next(t for t, line in events if line.endswith("] armed"))
    shutdown = next(t for t, line in events if line.endswith("] shutdown: all thrusters off"))
    # printed when they happened: the mission's 1.5 s of wall time (6 s at 4x; longer if the machine lags) lie
    # between the two; printed at the end, they would be microseconds apart
    assert 0.75 * 6.0 / 4.0 <= shutdown - armed and shutdown <= returned


def test_hil_serves_the_flight_live_to_a_foxglove_client(tmp_path):
    """`hil --foxglove 0 --log F.mcap`: a Foxglove WebSocket client connected during the flight receives the states
    as they are flown, each with the log's bytes and log time, and the daemon's events on /rosout."""
    require("foxglove")
    require("websockets")
    import queue
    import re
    import threading

    from conftest import FoxgloveClient
    from mcap.reader import make_reader

    from hypergnc.hil.harness import run_hil
    from hypergnc.runtime import ros2log

    log = tmp_path / "flight.mcap"
    urls: queue.Queue = queue.Queue()

    def echo(line):
        if m := re.search(r"live view: (ws://\S+)", line):
            urls.put(m[1])

    phases = [{"task": "docking", "goal": [0.3, 0.2], "goal_att": 0.0, "duration_s": 4.0},
              {"task": "point_navigation", "goal": [0.0, 0.0], "duration_s": 4.0}]
    out = {}
    flight = threading.Thread(target=lambda: out.update(r=run_hil(
        FP, "can", "sim", phases, [], time_scale=2.0, echo=echo, log_path=str(log), foxglove_port=0)))
    flight.start()
    try:
        client = FoxgloveClient(urls.get(timeout=120), ["/hypergnc/state", "/rosout"])
        assert not client.receive(timeout=120)  # until the server closes at the flight's end
    finally:
        flight.join(timeout=120)
    r = out["r"]
    assert r["daemon"]["mission_complete"] and r["daemon"]["live_view"]["error"] is None
    with open(log, "rb") as fh:
        logged = [(m.log_time, m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/hypergnc/state"])]
    live = client.on("/hypergnc/state")
    assert len(live) >= 10 and set(live) <= set(logged) and live == sorted(live), (len(live), len(logged))
    events = [ros2log.deserialize("rcl_interfaces/msg/Log", data)["msg"] for _, data in client.on("/rosout")]
    flown = [e["event"] for e in r["daemon"]["events"]]
    assert any(e.startswith("phase 2/2: point_navigation") for e in events), events
    rest = iter(flown)
    assert all(e in rest for e in events), (events, flown)  # each one flown, in the order flown
    assert r["daemon"]["live_view"]["dropped"] == 0


def test_hil_on_socketcan_says_how_to_make_a_vcan_where_the_kernel_has_none():
    """`hil --link can --can-interface socketcan --can-channel vcan0` flies on a real SocketCAN bus (candump can
    watch); where the kernel has no such interface the error says how to create one."""
    require("can")
    from hypergnc.hil.harness import HilError, run_hil

    with pytest.raises(HilError, match="needs --can-channel"):
        run_hil(FP, "can", "sim", DOCK, [], echo=lambda *_: None, can_bus=("socketcan", None))
    try:
        r = run_hil(FP, "can", "sim", [dict(DOCK[0], duration_s=4)], [], time_scale=4.0, echo=lambda *_: None,
                    can_bus=("socketcan", "hgncvcan9"))
    except RuntimeError as exc:
        assert "cannot open CAN bus socketcan:hgncvcan9" in str(exc) and "ip link add dev vcan0 type vcan" in str(exc)
    else:  # pragma: no cover - a kernel with that interface
        assert r["daemon"]["mission_complete"]


def test_hil_mission_flies_over_ros2():
    require("cyclonedds")

    phases = [{"task": "docking", "goal": [0.3, 0.2], "goal_att": 0.0, "duration_s": 25.0}]
    r = _fly(FP, "ros2", "sim", phases, [], time_scale=5.0, echo=lambda *_: None)
    assert r["mission_ok"], r["metrics"]
    assert r["link_counters"]["states"] > 100 and r["link_counters"].get("frames_rejected", 0) == 0


def test_hil_mission_flies_over_ros2_speaking_px4_msgs():
    """The plant in PX4's place: px4_msgs/VehicleOdometry (NED / FRD, µs) on /fmu/out/vehicle_odometry, the loop's
    px4_msgs/ActuatorMotors on /fmu/in/actuator_motors; the state converted once (runtime.odometry)."""
    require("cyclonedds")

    phases = [{"task": "docking", "goal": [0.3, 0.2], "goal_att": 0.0, "duration_s": 25.0}]
    r = _fly(FP, "px4", "sim", phases, [], time_scale=5.0, echo=lambda *_: None)
    assert r["mission_ok"], r["metrics"]
    assert r["link_counters"]["states"] > 100 and r["link_counters"].get("frames_rejected", 0) == 0


def test_hil_mission_flies_from_mavlink_ned_odometry():
    """The MAVLink plant sends ODOMETRY as PX4 does (MAV_FRAME_LOCAL_NED, the velocity in MAV_FRAME_BODY_FRD): the
    daemon converts it once and flies the mission (a wrong conversion swaps x and y, or flips the heading)."""
    phases = [{"task": "docking", "goal": [0.3, 0.2], "goal_att": 0.0, "duration_s": 25.0}]
    r = _fly(FP, "mavlink", "sim", phases, [], time_scale=5.0, echo=lambda *_: None, link_options={"ned": True})
    assert r["mission_ok"], r["metrics"]
    c = r["daemon"]["counters"]
    assert c["states"] > 100 and c.get("bad_states", 0) == 0 and r["frames_rejected"] == 0, (c, r["frames_rejected"])
