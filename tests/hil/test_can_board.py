"""The thruster-board emulator of the test rig: time-to-live, sequence, bad frames."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hypergnc.hil import can_board
from hypergnc.links import can as hcan


def test_board_emulator_ttl_sequence_and_bad_frames():
    b = can_board.BoardEmulator()
    (f1,) = hcan.encode_thruster_cmd([1] * 8, 1, 100, True)
    assert b.receive(f1, 0.0) and b.outputs == [1.0] * 8
    assert not b.receive(f1, 10.0) and b.outputs == [0.0] * 8  # replayed seq: rejected, all off
    (f2,) = hcan.encode_thruster_cmd([1] * 8, 2, 100, True)
    assert b.receive(f2, 20.0)
    b.tick(119.0)
    assert b.outputs == [1.0] * 8
    b.tick(120.0)  # time-to-live passed
    assert b.outputs == [0.0] * 8 and b.state == hcan.BOARD_EXPIRED and b.expired == 1


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(min_size=0, max_size=12))
def test_fuzzed_frames_never_set_board_outputs_unless_valid(data):
    b = can_board.BoardEmulator()
    accepted = b.receive(data, 0.0)
    try:
        hcan.decode_thruster_cmd(data)
        valid = True
    except hcan.FrameError:
        valid = False
    assert accepted == valid
    if not valid:
        assert b.outputs == [0.0] * 8


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cmd=st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8), seq=st.integers(0, 255),
       ttl=st.integers(1, 2550), binary=st.booleans(),
       flip=st.none() | st.tuples(st.integers(0, 7), st.integers(1, 255)))
def test_structured_board_fuzz_valid_frames_fly_and_any_byte_error_goes_all_off(cmd, seq, ttl, binary, flip):
    """Valid frames with extreme fields (every seq, TTL 1 ms-2.55 s, duties 0-1 or valve masks), against an oracle
    built from the command itself, not the board's decoder. One corrupted byte (any position, any value) is a burst
    of at most 8 bits, which CRC-8 always detects: the board, live beforehand, must go all-off."""
    b = can_board.BoardEmulator()
    (warm,) = hcan.encode_thruster_cmd([1.0] * 8, (seq - 1) & 0xFF, 1000, True)
    assert b.receive(warm, 0.0) and b.outputs == [1.0] * 8
    frames = hcan.encode_thruster_cmd(cmd, seq, ttl, binary)
    if flip is None:
        assert all(b.receive(f, 1.0) for f in frames)
        expected = [1.0 if v > 0.5 else 0.0 for v in cmd] if binary else cmd
        assert np.allclose(b.outputs, expected, atol=0.5 / 255 + 1e-9), (b.outputs, expected)
        ttl_ms = min(max(-(-ttl // hcan.TTL_UNIT_MS), 1), 255) * hcan.TTL_UNIT_MS  # rounded up to the unit
        b.tick(1.0 + ttl_ms - 0.5)
        assert np.allclose(b.outputs, expected, atol=0.5 / 255 + 1e-9), "alive until its TTL"
        b.tick(1.0 + ttl_ms)
        assert b.outputs == [0.0] * 8, "off at its TTL"
    else:
        k, x = flip
        bad = bytearray(frames[0])
        bad[k] ^= x
        assert not b.receive(bytes(bad), 1.0)
        assert b.outputs == [0.0] * 8 and b.rejected == 1


def test_board_one_duty_half_does_not_keep_the_other_half_alive():
    """Issue item 7: only the 0-3 half arriving kept 4-7 firing for as long as it arrived."""
    b = can_board.BoardEmulator()
    lo, hi = hcan.encode_thruster_cmd([1.0] * 8, 1, 100, binary=False)
    assert b.receive(lo, 0.0) and b.receive(hi, 0.0)
    for k in range(2, 10):  # only the low half keeps coming, every 50 ms
        lo_k, _ = hcan.encode_thruster_cmd([1.0] * 8, k, 100, binary=False)
        assert b.receive(lo_k, 50.0 * (k - 1))
        b.tick(50.0 * (k - 1))
    assert b.outputs[:4] == [1.0] * 4 and b.outputs[4:] == [0.0] * 4 and b.state == hcan.BOARD_ACTIVE
    assert b.expired == 1


def test_board_obeys_a_restarted_loop_once_its_outputs_are_off():
    """Issue item 10: a restarted loop counting seq from 1 was refused for up to ~25 s (no control, though safe)."""
    b = can_board.BoardEmulator()
    for k in range(1, 101):
        b.receive(hcan.encode_thruster_cmd([1] * 8, k, 100, binary=True)[0], 10.0 * k)
    b.tick(2000.0)  # the loop dies: every output expires
    assert b.state == hcan.BOARD_EXPIRED and b.outputs == [0.0] * 8
    assert b.receive(hcan.encode_thruster_cmd([1] * 8, 1, 100, binary=True)[0], 2010.0)  # seq 1 again: taken
    assert b.outputs == [1.0] * 8
    # while live, the window still holds: a duplicate is refused and turns everything off
    assert not b.receive(hcan.encode_thruster_cmd([1] * 8, 1, 100, binary=True)[0], 2020.0)
    assert b.outputs == [0.0] * 8
