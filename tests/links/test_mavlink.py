"""The MAVLink link: odometry codec and the daemon over UDP loopback."""

from __future__ import annotations

import os
import time

import numpy as np
from conftest import DOCK, FP, make_daemon, random_states, wait_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hypergnc.runtime import Policy
from hypergnc.runtime.daemon import Daemon, DaemonCfg
from hypergnc.runtime.observation import Mission, ObservationBuilder, RobotState
from hypergnc.runtime.transport import ArmRequest


def test_mavlink_odometry_round_trip():
    from hypergnc.hil.mavlink_plant import MavlinkPlantLink
    from hypergnc.hil.rig import free_udp_port
    from hypergnc.links.mavlink import MavlinkTransport
    from hypergnc.rotation import yaw_quat

    port = free_udp_port()
    plant = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", 8)
    tr = MavlinkTransport(f"udpout:127.0.0.1:{port}", 3, 8)
    try:
        tr.send_command(np.zeros(8))  # the plant learns our address from the first datagram
        wait_for(lambda: (plant.poll(0.0), plant.commands_rx)[1] > 0)
        plant.send_state(123456, [0.4, -0.3], yaw_quat(0.7), [0.05, -0.02], [0.1])
        events = wait_for(tr.poll)
        (s,) = events
        assert np.allclose(s.pos_w, [0.4, -0.3], atol=1e-6) and abs(s.att - 0.7) < 1e-6
        assert np.allclose(s.lin_vel_w, [0.05, -0.02], atol=1e-7) and np.allclose(s.ang_vel_b, [0.1], atol=1e-7)
        assert s.stamp == 123456
    finally:
        tr.close()
        plant.close()


# ---------------------------------------------------------------------------------------------- links
def test_daemon_over_mavlink_matches_the_policy_and_rejects_unsigned_commands(policy, tmp_path):
    from hypergnc.hil.mavlink_plant import MavlinkPlantLink
    from hypergnc.hil.rig import free_udp_port
    from hypergnc.links import read_key
    from hypergnc.links.mavlink import CMD_ARM_DISARM, MavlinkTransport
    from hypergnc.rotation import yaw_quat

    key_file = tmp_path / "k.key"
    key_file.write_text(os.urandom(32).hex())
    key = read_key(key_file)
    port = free_udp_port()
    plant_unsigned = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", 8)
    tr = MavlinkTransport(f"udpout:127.0.0.1:{port}", 3, 8, key=key)
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    try:
        tr.send_status({"armed": False, "command": np.zeros(8)})
        wait_for(lambda: (plant_unsigned.poll(0.0), plant_unsigned.last_heartbeat or True)[1])
        plant_unsigned.send_command_long(CMD_ARM_DISARM, 1.0)
        time.sleep(0.05)
        d.cycle()
        assert not d.armed and tr.counters["unsigned_rejected"] >= 1
        plant_unsigned.close()
        plant = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", 8, key=key)
        tr.send_status({"armed": False, "command": np.zeros(8)})
        wait_for(lambda: (plant.poll(0.0), True)[1])
        plant.send_command_long(CMD_ARM_DISARM, 1.0)
        time.sleep(0.05)
        d.cycle()
        assert d.armed
        wait_for(lambda: (plant.poll(0.0), plant.acks)[1])
        assert plant.acks[-1] == (CMD_ARM_DISARM, 0)  # MAV_RESULT_ACCEPTED
        ref = Policy.load(FP)
        ref.set_embedding(policy.spec.task("docking").embedding_mean())
        builder = ObservationBuilder(policy.spec)
        mission = Mission("docking", goal_pos_w=np.array([0.5, 0.3]), goal_att=0.5)
        prev = np.zeros(8)
        for k, s in enumerate(random_states(10, seed=5)):
            plant.send_state(1000 + k, s.pos_w, yaw_quat(s.att), s.lin_vel_w, s.ang_vel_b)
            time.sleep(0.02)
            cmd = d.cycle()
            got = wait_for(lambda k=k: (plant.poll(0.0), plant.echo_stamps and plant.echo_stamps[-1][1] == 1000 + k)[1])
            assert got
            # the daemon saw float32 state values (MAVLink fields are float32)
            f32 = RobotState(np.float32(s.pos_w).astype(float), float(np.float32(s.att)),
                             np.float32(s.lin_vel_w).astype(float), np.float32(s.ang_vel_b).astype(float))
            expected = ref.act(builder.build(f32, mission, prev))
            assert np.array_equal(cmd, expected) and np.array_equal(plant.outputs(), expected)
            prev = expected
    finally:
        tr.close()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(st.lists(st.binary(min_size=1, max_size=300), min_size=1, max_size=10))
def test_fuzzed_mavlink_datagrams_never_crash_the_daemon(policy, datagrams):
    import socket

    from hypergnc.hil.rig import free_udp_port
    from hypergnc.links.mavlink import MavlinkTransport

    port = free_udp_port()
    tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 3, 8)
    d = Daemon(policy, tr, DOCK, DaemonCfg(arm_on_start=True))
    sent = []
    tr.send_command = lambda c: sent.append(np.array(c))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for data in datagrams:
                s.sendto(b"\xfd" + data, ("127.0.0.1", port))
        time.sleep(0.01)
        d.cycle()
        assert all(not c.any() for c in sent)
    finally:
        tr.close()


def test_disarm_repeats_all_off_for_a_lost_datagram(policy):
    """After DISARM a single all-off frame went out; a lost one left the thrusters on until the board's TTL."""
    from hypergnc.runtime.daemon import DISARM_ALL_OFF_CYCLES

    d, tr = make_daemon(policy, arm_on_start=True)
    tr.push(random_states(1)[0])
    d.cycle()
    n0 = len(tr.sent)
    tr.push(ArmRequest(False))
    for _ in range(DISARM_ALL_OFF_CYCLES + 3):
        d.cycle()
    after = [c for _, c in tr.sent[n0:]]
    assert not d.armed and len(after) == 1 + DISARM_ALL_OFF_CYCLES and not any(c.any() for c in after)
