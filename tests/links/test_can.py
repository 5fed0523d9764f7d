"""The CAN link: frame codec against the DBC, CRC, socketcan errors, and the daemon over CAN."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from conftest import DOCK, require
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hypergnc.hil import can_board
from hypergnc.links import can as hcan
from hypergnc.runtime.daemon import Daemon, DaemonCfg


# ---------------------------------------------------------------------------------------------- codecs
def test_crc8_check_value_and_golden_frames():
    assert hcan.crc8(b"123456789") == 0x4B  # CRC-8/SAE-J1850 check value
    assert [d.hex() for d in hcan.encode_thruster_cmd([1, 0, 0, 1, 0, 0, 0, 1], 7, 500, True)] == ["0007328900000023"]
    assert [d.hex() for d in hcan.encode_thruster_cmd([1, .5, 0, .25, 0, 0, .75, 1], 8, 200, False)] == [
        "010814ff8000405a", "0208140000bfffa7"]
    frames = hcan.encode_state([0.1, -0.2, 0.3], [1, 0, 0, 0], [0.01, 0.02, -0.03], [0.1, 0, -0.1], 5)
    assert [(i, d.hex()) for i, d in frames] == [
        (0x120, "f40118fcdc0505a6"), (0x121, "0000000000000513"), (0x122, "14002800c4ff053d"),
        (0x123, "640000009cff0592")]
    assert hcan.encode_command(hcan.CMD_SET_MISSION, (0.9, 0.9, 0, 0.9, 0), 0).hex() == "03e1e100e1000070"


def test_can_codec_round_trips_and_agrees_with_the_dbc():
    db = hcan.load_dbc()
    # who sends what to whom, and the cyclic frames' periods (candump / CANalyzer read them from the DBC)
    routes = {m.frame_id: (tuple(m.senders), {r for sig in m.signals for r in sig.receivers}, m.cycle_time)
              for m in db.messages}
    assert routes[hcan.ID_THRUSTER_CMD] == (("hgnc",), {"board"}, 200)
    assert routes[hcan.ID_BOARD_STATUS][:2] == (("board",), {"hgnc"})
    assert routes[hcan.ID_COMMAND][:2] == routes[hcan.ID_COMMAND_AUTH][:2] == (("ground",), {"hgnc"})
    assert all(routes[i] == (("mocap",), {"hgnc"}, 50) for i in hcan.STATE_IDS)
    assert routes[hcan.ID_CHALLENGE] == (("hgnc",), {"ground"}, 100)
    nonce = bytes.fromhex("a1b2c3d4")
    ch = hcan.encode_challenge(b"k" * 32, nonce)
    dch = db.decode_message(hcan.ID_CHALLENGE, ch)
    assert dch["nonce"] == int.from_bytes(nonce, "little") and dch["crc"] == ch[7]
    assert hcan.decode_challenge(b"k" * 32, ch) == nonce
    with pytest.raises(hcan.FrameError, match="forged"):
        hcan.decode_challenge(b"j" * 32, ch)
    auth = hcan.encode_command_auth(b"k" * 32, hcan.encode_command(hcan.CMD_ARM), 77, nonce)
    assert db.decode_message(hcan.ID_COMMAND_AUTH, auth)["counter"] == 77
    cmd = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 0.1, 0.9]
    lo, hi = hcan.encode_thruster_cmd(cmd, 200, 300, binary=False)
    f_lo, f_hi = hcan.decode_thruster_cmd(lo), hcan.decode_thruster_cmd(hi)
    assert np.allclose(f_lo.values + f_hi.values, cmd, atol=0.5 / 255)
    assert f_lo.seq == 200 and f_lo.ttl_ms == 300
    d = db.decode_message(hcan.ID_THRUSTER_CMD, hi)
    assert d["mode"] == "duty_hi" and d["seq"] == 200 and d["ttl"] == 300
    assert np.allclose([d[f"duty{i}"] for i in range(4, 8)], cmd[4:], atol=0.5 / 255)
    assert d["crc"] == hi[7]
    (valves,) = hcan.encode_thruster_cmd([1, 0, 1, 0, 0, 0, 0, 1], 3, 500, binary=True)
    assert db.decode_message(hcan.ID_THRUSTER_CMD, valves)["valve_mask"] == 0b10000101
    frames = hcan.encode_state([1.2, -0.5, 0.25], [0.9, 0.1, -0.2, 0.3], [0.1, -0.05, 0.02], [0.3, -0.2, 0.1], 9)
    for can_id, data in frames:
        seq, vec = hcan.decode_state_frame(can_id, data)
        dbc = db.decode_message(can_id, data)
        assert seq == 9 == dbc["seq"]
        assert np.allclose(vec, [v for k, v in dbc.items() if k not in ("seq", "crc")], atol=1e-9)
    status = hcan.BoardStatus(0x81, 4, hcan.BOARD_ACTIVE, 2, 1, 0, 77)
    assert hcan.decode_status(hcan.encode_status(status)) == status
    bad = bytearray(valves)
    bad[3] ^= 1
    with pytest.raises(hcan.FrameError, match="CRC"):
        hcan.decode_thruster_cmd(bytes(bad))
    with pytest.raises(ValueError, match="range"):
        hcan.encode_state([10.0, 0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], 1)


def test_the_python_codec_is_the_dbc(tmp_path, monkeypatch):
    """The frames are laid out by hypergnc.dbc through cantools (the C board stays hand-written; the golden frames
    above and tests/export/test_firmware.py hold the two to the same bytes): a DBC with the x and y signals swapped
    swaps them in the frames written and read, and the ttl unit is the DBC's factor."""
    assert hcan.TTL_UNIT_MS == hcan._factor(hcan.ID_THRUSTER_CMD, "ttl")
    args = ([0.1, -0.2, 0.3], [1, 0, 0, 0], [0.01, 0.02, -0.03], [0.1, 0, -0.1], 5)
    (_, pos), *_ = hcan.encode_state(*args)
    text = hcan.DBC_PATH.read_text()
    swapped = text.replace(" SG_ x : 0|16@1-", " SG_ x : 16|16@1-").replace(" SG_ y : 16|16@1-", " SG_ y : 0|16@1-")
    assert swapped != text
    (tmp_path / "swapped.dbc").write_text(swapped)
    monkeypatch.setattr(hcan, "DBC_PATH", tmp_path / "swapped.dbc")
    monkeypatch.setattr(hcan, "_MESSAGES", {})
    (_, pos2), *_ = hcan.encode_state(*args)
    assert pos2[:2] == pos[2:4] and pos2[2:4] == pos[:2] and pos2[4:7] == pos[4:7] and pos2[7] != pos[7]
    seq, vec = hcan.decode_state_frame(hcan.ID_STATE_POS, pos2)
    assert seq == 5 and np.allclose(vec, [0.1, -0.2, 0.3])
    _, vec = hcan.decode_state_frame(hcan.ID_STATE_POS, hcan.seal(hcan.ID_STATE_POS, pos[:7]))
    assert np.allclose(vec, [-0.2, 0.1, 0.3])  # the old layout read through the new DBC


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from([0x100, 0x101, 0x120, 0x121, 0x122, 0x123, 0x130, 0x7FF]),
                          st.binary(min_size=0, max_size=8)), min_size=1, max_size=20))
def test_fuzzed_can_frames_never_crash_the_daemon_or_reach_the_thrusters(policy, frames):
    import can

    channel = f"fuzz-{os.getpid()}"
    src = can.Bus(channel=channel, interface="virtual")
    tr = hcan.CanTransport(3, True, channel=channel)
    d = Daemon(policy, tr, DOCK, DaemonCfg(arm_on_start=True))
    sent = []
    tr.send_command = lambda c: sent.append(np.array(c))
    try:
        for can_id, data in frames:
            src.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        d.cycle()
        # random bytes never make a valid 4-frame state, so nothing but all-off may go out
        assert all(not c.any() for c in sent)
    finally:
        tr.close()
        src.shutdown()


def test_extended_ids_never_reach_the_daemon_or_the_board(policy):
    """Issue item 9: a 29-bit id whose low bits read 0x130 armed the daemon."""
    import can

    channel = f"ext-{os.getpid()}"
    src = can.Bus(channel=channel, interface="virtual")
    tr = hcan.CanTransport(3, True, channel=channel)
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    try:
        src.send(can.Message(arbitration_id=hcan.ID_COMMAND, data=hcan.encode_command(hcan.CMD_ARM),
                             is_extended_id=True))
        time.sleep(0.01)
        d.cycle()
        assert not d.armed and tr.counters["frames_rejected"] == 1
        src.send(can.Message(arbitration_id=hcan.ID_COMMAND, data=hcan.encode_command(hcan.CMD_ARM),
                             is_extended_id=False))
        time.sleep(0.01)
        d.cycle()
        assert d.armed
    finally:
        tr.close()
        src.shutdown()
    b = can_board.BoardEmulator()
    assert b.receive(hcan.encode_thruster_cmd([1] * 8, 1, 100, binary=True)[0], 0.0, extended=True) is None
    assert b.outputs == [0.0] * 8


def test_a_missing_socketcan_interface_says_what_to_do():
    require("can")
    try:
        bus = hcan.open_bus("hgnc-no-such-if0", "socketcan")
    except RuntimeError as exc:
        assert "cannot open CAN bus socketcan:hgnc-no-such-if0" in str(exc)
        assert "--can-interface virtual" in str(exc)
    else:  # pragma: no cover - a kernel that has an interface of that name
        bus.shutdown()


def test_can_6dof_state_keeps_the_rotation_for_any_quaternion_sign():
    """The state frames carry only the quaternion's vector part; the receiver rebuilds w ≥ 0. A w < 0 quaternion must
    therefore be sent as -q (the same rotation), or the robot reads another attitude. Through the transport's own
    decode, for both hemispheres and a rotation of nearly 2 pi."""
    tr = hcan.CanTransport(6, binary=False, channel="hgnc-test-quat", interface="virtual")
    try:
        for k, q in enumerate(([0.6, 0.0, 0.8, 0.0], [-0.6, 0.0, 0.8, 0.0], [-0.9, 0.3, -0.1, 0.3],
                               [math.cos(3.0), 0.0, 0.0, math.sin(3.0)])):
            q = np.asarray(q) / np.linalg.norm(q)
            ev = None
            for can_id, data in hcan.encode_state([0.1, 0.2, 0.3], q, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], k):
                ev = tr._decode(can_id, data) or ev
            assert ev is not None
            assert abs(abs(float(np.dot(ev.att, q))) - 1.0) < 1e-4, (q, ev.att)  # ±q: the same rotation
    finally:
        tr.close()
