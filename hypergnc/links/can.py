"""CAN link: the hypergnc DBC (``hypergnc/links/hypergnc.dbc``), its CRC-8, the frame codec, the control loop's end.

Frames (classic CAN, 8 bytes, little-endian). The DBC is the codec: every field is packed and unpacked by
``cantools`` from ``hypergnc.dbc`` (bit positions, widths, sign, factors); the rounding and range rules, the CRC and
the authenticators stay here. ``firmware_ref/thruster_board.c`` is written by hand from the same DBC, and the tests
hold the two to the same bytes, frame for frame:

- ``HGNC_THRUSTER_CMD`` 0x100 (control loop → board): mode 0 = valve mask, 1 = duty 0-3, 2 = duty 4-7 (a duty
  command is both halves with the same sequence number), ``seq``, ``ttl`` (10 ms units), ``crc``.
- ``HGNC_BOARD_STATUS`` 0x101 (board → loop): outputs on, last accepted seq, state, rejected/expired counters.
- ``HGNC_STATE_POS/ATT/VEL/RATE`` 0x120-0x123 (state source → loop): one state = four frames with the same ``seq``.
- ``HGNC_COMMAND`` 0x130 (ground → loop): arm, disarm, set mission (5-number embedding in steps of 0.004, task).
- ``HGNC_COMMAND_AUTH`` 0x131 (ground → loop, right after its 0x130): a 24-bit counter and a 32-bit truncated
  HMAC-SHA256 of that command, the counter and the loop's current challenge (the AUTOSAR SecOC pattern: freshness
  value + truncated MAC, the loop being the freshness master).
- ``HGNC_CHALLENGE`` 0x132 (loop → ground, with a key): a 32-bit random nonce, new every ``CHALLENGE_PERIOD_S``,
  and a 24-bit tag (HMAC of the nonce) so a ground station takes no forged challenge. The loop accepts an
  authenticator made with the current or the previous nonce only: a command the attacker captured (suppressed,
  reordered, held back) never acts later than ``2 * CHALLENGE_PERIOD_S`` after the operator issued it, and never
  after a restart (a new run draws new nonces, so no replay state needs to survive one). Within that window the
  counter must beat every counter accepted in this run.

Every frame ends in CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the 11-bit id as two little-endian
bytes followed by bytes 0-6, so a frame cannot be taken for another id. ``CanTransport`` is the control loop's end
(state and ground commands in, thruster commands out); ``hypergnc.hil.can_board`` holds the thruster board's logic
in Python (``BoardEmulator``, the same as ``firmware_ref/thruster_board.c``) and the harness's plant end.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hypergnc.links import Challenge, LinkConfigError, LinkUnavailable
from hypergnc.runtime.odometry import Odometry, to_state
from hypergnc.runtime.transport import (
    ArmRequest,
    MissionRequest,
    StampOrder,
    StateSample,
    Transport,
    arrival_monotonic,
)

DBC_PATH = Path(__file__).with_name("hypergnc.dbc")

ID_THRUSTER_CMD = 0x100
ID_BOARD_STATUS = 0x101
ID_STATE_POS, ID_STATE_ATT, ID_STATE_VEL, ID_STATE_RATE = 0x120, 0x121, 0x122, 0x123
ID_COMMAND = 0x130
ID_COMMAND_AUTH = 0x131
ID_CHALLENGE = 0x132
AUTH_WINDOW_S = 0.1  # the authenticator must follow its command within this time (bus time)
AUTH_MAX_PER_S = 20  # ARM / mission verifications per second beyond which they are dropped (a DISARM never is)
PENDING_COMMANDS = 4  # commands kept waiting for their authenticator (an attacker's frame in between cannot
#                       steal the operator's authenticator)
CHALLENGE_PERIOD_S = 0.5  # a new nonce this often; an authenticator is good for the current and the previous one
CHALLENGE_RESEND_S = 0.1  # the current challenge is repeated this often (a ground station that joins hears it)
MAX_FRAMES_PER_POLL = 4096  # a poll reads at most this many frames ...
POLL_BUDGET_S = 0.005  # ... or for this long; the rest waits (with its bus arrival time)
RESYNC_S = 1.0  # [s] after this long without an accepted state any seq is taken (a restarted source)
STATE_IDS = (ID_STATE_POS, ID_STATE_ATT, ID_STATE_VEL, ID_STATE_RATE)
MODE_VALVES, MODE_DUTY_LO, MODE_DUTY_HI = 0, 1, 2
BOARD_SAFE, BOARD_ACTIVE, BOARD_EXPIRED, BOARD_REJECTED = 0, 1, 2, 3
CMD_ARM, CMD_DISARM, CMD_SET_MISSION = 1, 2, 3
TTL_UNIT_MS = 10  # the DBC's factor of ttl (tests/links/test_can.py checks they agree)
_STATE_SIGNALS = {ID_STATE_POS: ("x", "y", "z"), ID_STATE_ATT: ("qx", "qy", "qz"), ID_STATE_VEL: ("vx", "vy", "vz"),
                  ID_STATE_RATE: ("wx", "wy", "wz")}


class FrameError(ValueError):
    """A frame that fails its checks (length, CRC, field range); the message says which."""


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


_CRC_TABLE = _crc_table()


def crc8(data: bytes, init: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: check value of b"123456789" is 0x4B."""
    crc = init
    for b in data:
        crc = _CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


def frame_crc(can_id: int, payload7: bytes) -> int:
    return crc8(bytes((can_id & 0xFF, (can_id >> 8) & 0x07)) + payload7)


def seal(can_id: int, payload7: bytes) -> bytes:
    if len(payload7) != 7:
        raise ValueError("payload must be 7 bytes before the CRC")
    return payload7 + bytes((frame_crc(can_id, payload7),))


def check(can_id: int, data: bytes) -> bytes:
    """The 7 payload bytes of a valid frame, else FrameError."""
    if len(data) != 8:
        raise FrameError(f"id 0x{can_id:03x}: {len(data)} bytes, expected 8")
    if frame_crc(can_id, bytes(data[:7])) != data[7]:
        raise FrameError(f"id 0x{can_id:03x}: CRC mismatch")
    return bytes(data[:7])


# ---------------------------------------------------------------------------------------------- DBC (cantools)
def load_dbc():
    import cantools

    return cantools.database.load_file(str(DBC_PATH))


_MESSAGES: dict = {}


def _message(can_id: int):
    """The DBC's message for ``can_id`` (cantools), loaded once."""
    if not _MESSAGES:
        _MESSAGES.update({m.frame_id: m for m in load_dbc().messages})
    return _MESSAGES[can_id]


def _factor(can_id: int, signal: str) -> float:
    """The DBC's factor (physical value per raw count) of a signal."""
    return _message(can_id).get_signal_by_name(signal).scale


def _pack(can_id: int, raw: dict) -> bytes:
    """The 8-byte frame of the integer signal values ``raw``, laid out by the DBC (bit positions, widths, byte
    order, sign), sealed with the CRC. The range and rounding rules stay in the encoders: a value is checked and
    quantized before it gets here."""
    data = _message(can_id).encode({**raw, "crc": 0}, scaling=False, strict=False)
    return seal(can_id, bytes(data[:7]))


def _unpack(can_id: int, data: bytes, scaling: bool = True) -> dict:
    """The signals of a frame that passed ``check`` (length, CRC), decoded by the DBC: physical values (the raw
    integer times the DBC's factor) or, ``scaling=False``, the raw integers. The CRC is not among them."""
    import cantools

    try:
        out = _message(can_id).decode(bytes(data), scaling=scaling, decode_choices=False)
    except cantools.database.DecodeError as exc:
        raise FrameError(f"id 0x{can_id:03x}: {exc}") from None
    out.pop("crc", None)
    return out


# ---------------------------------------------------------------------------------------------- thruster command
def quantize_duty(values) -> list[int]:
    out = []
    for v in values:
        v = float(v)
        if not math.isfinite(v):
            raise ValueError("duty command is not finite")
        out.append(int(round(min(max(v, 0.0), 1.0) * 255)))
    return out


def encode_thruster_cmd(command, seq: int, ttl_ms: int, binary: bool) -> list[bytes]:
    """One frame (binary: valve mask) or two (duty 0-3, 4-7) for an 8-thruster command in [0, 1]."""
    cmd = list(command)
    if len(cmd) != 8:
        raise ValueError(f"the CAN thruster frame carries 8 thrusters, got {len(cmd)}")
    ttl = min(max(int(math.ceil(ttl_ms / TTL_UNIT_MS)), 1), 255)
    seq &= 0xFF
    if binary:
        mask = 0
        for i, v in enumerate(cmd):
            if not math.isfinite(float(v)):
                raise ValueError("valve command is not finite")
            if float(v) > 0.5:
                mask |= 1 << i
        return [_pack(ID_THRUSTER_CMD, {"mode": MODE_VALVES, "seq": seq, "ttl": ttl, "valve_mask": mask})]
    q = quantize_duty(cmd)
    return [_pack(ID_THRUSTER_CMD, {"mode": MODE_DUTY_LO, "seq": seq, "ttl": ttl,
                                    **{f"duty{i}": q[i] for i in range(4)}}),
            _pack(ID_THRUSTER_CMD, {"mode": MODE_DUTY_HI, "seq": seq, "ttl": ttl,
                                    **{f"duty{i}": q[i] for i in range(4, 8)}})]


@dataclass
class ThrusterFrame:
    mode: int
    seq: int
    ttl_ms: int
    values: tuple[float, ...]  # valves: 8 values 0/1; duty: 4 values for this half


def decode_thruster_cmd(data: bytes) -> ThrusterFrame:
    p = check(ID_THRUSTER_CMD, data)
    if p[0] not in (MODE_VALVES, MODE_DUTY_LO, MODE_DUTY_HI):
        raise FrameError(f"thruster command: unknown mode {p[0]}")
    f = _unpack(ID_THRUSTER_CMD, data, scaling=False)
    mode, seq, ttl = f["mode"], f["seq"], f["ttl"]
    if ttl == 0:
        raise FrameError("thruster command: time-to-live 0")
    if mode == MODE_VALVES:
        if p[4] or p[5] or p[6]:  # bytes no signal of the valve mode holds
            raise FrameError("thruster command: reserved bytes not zero")
        mask = f["valve_mask"]
        return ThrusterFrame(mode, seq, ttl * TTL_UNIT_MS, tuple(float((mask >> i) & 1) for i in range(8)))
    # duty: raw / 255, the DBC's factor 1/255 taken as a quotient (its 17-digit decimal form would move 24 of the
    # 256 values by one ulp, and full on would no longer be exactly 1.0)
    first = 0 if mode == MODE_DUTY_LO else 4
    full = round(1.0 / _factor(ID_THRUSTER_CMD, "duty0"))
    return ThrusterFrame(mode, seq, ttl * TTL_UNIT_MS, tuple(f[f"duty{i}"] / full for i in range(first, first + 4)))


# ---------------------------------------------------------------------------------------------- board status
@dataclass
class BoardStatus:
    outputs: int
    last_seq: int
    state: int
    rejected: int
    expired: int
    fault_mask: int
    counter: int


_STATUS_FIELDS = ("outputs", "last_seq", "state", "rejected", "expired", "fault_mask", "counter")


def encode_status(s: BoardStatus) -> bytes:
    return _pack(ID_BOARD_STATUS, {k: getattr(s, k) & 0xFF for k in _STATUS_FIELDS})


def decode_status(data: bytes) -> BoardStatus:
    check(ID_BOARD_STATUS, data)
    f = _unpack(ID_BOARD_STATUS, data, scaling=False)
    if f["state"] > BOARD_REJECTED:
        raise FrameError(f"board status: unknown state {f['state']}")
    return BoardStatus(*(f[k] for k in _STATUS_FIELDS))


# ---------------------------------------------------------------------------------------------- state frames
def _i16(value: float, scale: float, name: str) -> int:
    if not math.isfinite(value):
        raise ValueError(f"state {name} is not finite")
    q = int(round(value / scale))
    if not -32768 <= q <= 32767:
        raise ValueError(f"state {name} = {value:g} is outside the frame's range ±{32767 * scale:g}")
    return q


def encode_state(pos, quat, lin_vel_w, ang_vel_b, seq: int) -> list[tuple[int, bytes]]:
    """Four (CAN id, data) frames for a 6-DOF state (3-DOF: pad z with 0 and use a yaw quaternion)."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    seq &= 0xFF
    out = []
    for can_id, vec, name in ((ID_STATE_POS, pos, "position"), (ID_STATE_ATT, q[1:], "attitude"),
                              (ID_STATE_VEL, lin_vel_w, "velocity"), (ID_STATE_RATE, ang_vel_b, "angular velocity")):
        names = _STATE_SIGNALS[can_id]
        scale = _factor(can_id, names[0])
        vec = list(vec)
        if len(vec) != 3:
            raise ValueError(f"state {name}: 3 values, got {len(vec)}")
        raw = {k: _i16(float(v), scale, name) for k, v in zip(names, vec)}
        out.append((can_id, _pack(can_id, {**raw, "seq": seq})))
    return out


def decode_state_frame(can_id: int, data: bytes) -> tuple[int, np.ndarray]:
    check(can_id, data)
    f = _unpack(can_id, data)
    return f["seq"], np.array([f[k] for k in _STATE_SIGNALS[can_id]], dtype=np.float64)


# ---------------------------------------------------------------------------------------------- ground command
_EMB_SIGNALS = ("e_pos", "e_att", "e_vel", "e_brake", "e_safe")


def encode_command(command: int, embedding=(0, 0, 0, 0, 0), task: int = 255) -> bytes:
    step = _factor(ID_COMMAND, "e_pos")
    emb = [int(round(min(max(float(e), 0.0), 1.0) / step)) for e in embedding]
    if len(emb) != 5 or not 0 <= command <= 0xFF:
        raise ValueError(f"a ground command is a byte and 5 embedding numbers, got {command!r} and {len(emb)}")
    return _pack(ID_COMMAND, {"command": command, **dict(zip(_EMB_SIGNALS, emb)), "task": task & 0xFF})


def decode_command(data: bytes) -> tuple[int, tuple[float, ...], int]:
    check(ID_COMMAND, data)
    f = _unpack(ID_COMMAND, data)
    if f["command"] not in (CMD_ARM, CMD_DISARM, CMD_SET_MISSION):
        raise FrameError(f"ground command: unknown command {f['command']}")
    emb = tuple(float(f[k]) for k in _EMB_SIGNALS)
    if any(e > 1.0 + 1e-9 for e in emb):
        raise FrameError("ground command: embedding value above 1")
    return f["command"], emb, f["task"]


def command_mac(key: bytes, command_frame: bytes, counter: int, challenge: bytes) -> bytes:
    """The 32-bit authenticator of a ground command frame (its 7 payload bytes) at ``counter`` under the loop's
    ``challenge`` (the 4-byte nonce of its HGNC_CHALLENGE)."""
    import hashlib
    import hmac

    msg = (b"HGNC-CMD2" + bytes(command_frame[:7]) + (counter & 0xFFFFFF).to_bytes(3, "little")
           + bytes(challenge[:4]))
    return hmac.digest(key, msg, hashlib.sha256)[:4]


def encode_command_auth(key: bytes, command_frame: bytes, counter: int, challenge: bytes) -> bytes:
    if not 0 < counter <= 0xFFFFFF:
        raise ValueError(f"command counter {counter} outside 1..{0xFFFFFF} (rekey when it runs out)")
    mac = command_mac(key, command_frame, counter, challenge)  # the MAC's bytes in order: a little-endian signal
    return _pack(ID_COMMAND_AUTH, {"counter": counter, "mac": int.from_bytes(mac, "little")})


def decode_command_auth(data: bytes) -> tuple[int, bytes]:
    check(ID_COMMAND_AUTH, data)
    f = _unpack(ID_COMMAND_AUTH, data, scaling=False)
    return f["counter"], f["mac"].to_bytes(4, "little")


def _challenge_tag(key: bytes, nonce: bytes) -> bytes:
    import hashlib
    import hmac

    return hmac.digest(key, b"HGNC-CHAL" + bytes(nonce[:4]), hashlib.sha256)[:3]


def encode_challenge(key: bytes, nonce: bytes) -> bytes:
    nonce = bytes(nonce[:4])
    if len(nonce) != 4:
        raise ValueError("a challenge nonce is 4 bytes")
    return _pack(ID_CHALLENGE, {"nonce": int.from_bytes(nonce, "little"),
                                "tag": int.from_bytes(_challenge_tag(key, nonce), "little")})


def decode_challenge(key: bytes, data: bytes) -> bytes:
    """The nonce of a genuine HGNC_CHALLENGE (FrameError for a bad CRC or a tag that is not the key's)."""
    import hmac

    check(ID_CHALLENGE, data)
    f = _unpack(ID_CHALLENGE, data, scaling=False)
    nonce, tag = f["nonce"].to_bytes(4, "little"), f["tag"].to_bytes(3, "little")
    if not hmac.compare_digest(tag, _challenge_tag(key, nonce)):
        raise FrameError("challenge: tag does not match the key (forged)")
    return nonce


class CommandCounter:
    """The newest ground-command counter, in a JSON file written atomically (fsync, rename) before the command it
    belongs to is acted on or sent: the receiver's replay floor, or the sender's next counter."""

    def __init__(self, path: str | Path | None) -> None:
        import json

        from hypergnc.links.mavlink_signing import read_small_file

        self.path = Path(path) if path else None
        self.value = 0
        if self.path is not None and (self.path.exists() or self.path.is_symlink()):
            raw = read_small_file(self.path, "command counter file", 4096)
            try:
                value = json.loads(raw.decode())["counter"]
                if type(value) is not int or not 0 <= value <= 0xFFFFFF:  # 1e999, true, "3" ...
                    raise ValueError(f"counter must be an integer in 0..{0xFFFFFF}, got {value!r}"[:80])
            except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
                raise LinkConfigError(f"command counter file {self.path} is unreadable ({exc})") from None
            self.value = value

    def set(self, value: int) -> None:
        import json
        import os

        self.value = value
        if self.path is None:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w") as f:
            f.write(json.dumps({"counter": value}))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)


def authenticated_command(key: bytes, counter: CommandCounter, command: int, embedding=(0, 0, 0, 0, 0),
                          task: int = 255, challenge: bytes = b"") -> list[tuple[int, bytes]]:
    """The two frames (id, data) a ground station sends for one command under the loop's latest ``challenge``
    (``decode_challenge`` of the newest HGNC_CHALLENGE heard); advances and saves ``counter`` first."""
    if len(challenge) != 4:
        raise ValueError("an authenticated CAN command needs the loop's challenge (4 bytes of HGNC_CHALLENGE)")
    frame = encode_command(command, embedding, task)
    counter.set(counter.value + 1)
    return [(ID_COMMAND, frame), (ID_COMMAND_AUTH, encode_command_auth(key, frame, counter.value, challenge))]


class GroundStation:
    """The ground's end of authenticated commands: it hears the loop's HGNC_CHALLENGE (``hear`` each received
    frame, or ``listen``) and sends a command with its authenticator under the newest genuine challenge."""

    def __init__(self, key: bytes, counter: CommandCounter, bus=None) -> None:
        self.key = key
        self.counter = counter
        self.bus = bus
        self.nonce: bytes | None = None
        self.nonce_t = -1e9

    def hear(self, msg) -> None:
        if msg.arbitration_id == ID_CHALLENGE and not msg.is_extended_id:
            try:
                self.nonce = decode_challenge(self.key, bytes(msg.data))
                self.nonce_t = time.monotonic()
            except FrameError:
                pass  # a forged challenge: ignored

    def listen(self, timeout: float = 1.0) -> bytes:
        """Read the bus until a challenge newer than the last one is heard (or ``timeout``); the newest nonce."""
        end, seen = time.monotonic() + timeout, self.nonce_t
        while self.nonce_t == seen and time.monotonic() < end:
            msg = self.bus.recv(timeout=max(0.0, end - time.monotonic()))
            if msg is not None:
                self.hear(msg)
        if self.nonce is None:
            raise RuntimeError("no challenge from the loop heard: is it running with the same key?")
        return self.nonce

    def frames(self, command: int, embedding=(0, 0, 0, 0, 0), task: int = 255) -> list[tuple[int, bytes]]:
        if self.nonce is None:
            raise RuntimeError("no challenge from the loop heard yet")
        return authenticated_command(self.key, self.counter, command, embedding, task, challenge=self.nonce)

    def send(self, command: int, embedding=(0, 0, 0, 0, 0), task: int = 255) -> list[tuple[int, bytes]]:
        frames = self.frames(command, embedding, task)
        for can_id, data in frames:
            _send(self.bus, can_id, data)
        return frames


# ---------------------------------------------------------------------------------------------- buses
def open_bus(channel: str = "hypergnc", interface: str = "virtual", **kwargs):
    """A python-can bus: ``virtual`` (in-process, default) or ``socketcan`` on request."""
    try:
        import can
    except ImportError:
        raise LinkUnavailable("the CAN link needs python-can (pip install hypergnc[hil])") from None
    try:
        if interface == "virtual":
            return can.Bus(channel=channel, interface="virtual", receive_own_messages=False, **kwargs)
        return can.Bus(channel=channel, interface=interface, **kwargs)
    except Exception as exc:  # noqa: BLE001 - python-can raises many kinds
        hint = ""
        if interface == "socketcan" and ("Address family not supported" in str(exc) or "No such device" in str(exc)):
            hint = ("; this kernel has no SocketCAN or no such interface: bring it up first (ip link set can0 up "
                    "type can bitrate 1000000, or for a test bus: modprobe vcan; ip link add dev vcan0 type vcan; "
                    "ip link set vcan0 up), or use --can-interface virtual for the in-process bus")
        raise LinkUnavailable(f"cannot open CAN bus {interface}:{channel} ({exc}){hint}") from None


SEND_TIMEOUT_S = 0.005  # a full transmit queue must not block the loop (nor the watchdog behind the send lock)


def _send(bus, can_id: int, data: bytes) -> None:
    import can

    bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), timeout=SEND_TIMEOUT_S)


class _StateAssembler:
    """Four frames with one seq → one state; a frame from a newer seq drops an incomplete older one. A state's
    arrival is its oldest frame's."""

    def __init__(self) -> None:
        self.seq: int | None = None
        self.parts: dict[int, np.ndarray] = {}
        self.t_first = 0.0

    def add(self, can_id: int, seq: int, vec: np.ndarray, t_rx: float) -> tuple[dict[int, np.ndarray], float] | None:
        if seq != self.seq:
            self.seq, self.parts, self.t_first = seq, {}, t_rx
        self.parts[can_id] = vec
        self.t_first = min(self.t_first, t_rx)
        if len(self.parts) == 4:
            parts, self.parts, self.seq = self.parts, {}, None
            return parts, self.t_first
        return None


class CanTransport(Transport):
    """The control loop's end of the CAN link.

    States are aged from their bus arrival (python-can's ``timestamp``: the kernel's receive time on SocketCAN) and
    dropped when their seq is not ahead of the newest accepted (``StampOrder``). With a key, ground commands act
    only with an authenticator under the current challenge (see the module docstring); a DISARM is verified
    whatever the verification budget, and commands are handed over before states.
    """

    name = "can"

    def __init__(self, dof: int, binary: bool, channel: str = "hypergnc", interface: str = "virtual",
                 bus=None, ttl_ms: int = 500, key: bytes | None = None) -> None:
        super().__init__()
        self.dof = dof
        self.binary = binary
        self.ttl_ms = ttl_ms
        if key is not None and len(key) < 16:
            raise LinkConfigError(f"CAN command key: {len(key)} bytes is too short (use 32)")
        self.key = key
        self.counter_floor = 0  # newest counter accepted in this run (the challenge bounds it in time)
        self.warnings: list[str] = []
        if key is None:
            self.warnings.append("no --key: ground commands (arm, mission) on CAN are not authenticated; anyone on "
                                 "the bus can arm")
        self._pending: list[tuple[bytes, float]] = []  # (command frame, bus time), oldest first
        self._verifications: list[float] = []
        self.bus = bus if bus is not None else open_bus(channel, interface)
        self._asm = _StateAssembler()
        self.states = StampOrder(RESYNC_S, modulo=256)
        self._seq = 0
        self._lock = threading.Lock()
        self.board_status: BoardStatus | None = None
        self._queued: list = []
        self._queued_commands = 0
        self.challenge = Challenge(4, CHALLENGE_PERIOD_S, CHALLENGE_RESEND_S)

    # ------------------------------------------------------------------ challenge
    def _challenge_tick(self, now: float) -> None:
        """Rotate the nonce every CHALLENGE_PERIOD_S and (re)send the current one every CHALLENGE_RESEND_S."""
        if self.key is None or not self.challenge.tick(now):
            return
        with self._lock:
            try:
                _send(self.bus, ID_CHALLENGE, encode_challenge(self.key, self.challenge.nonce))
            except Exception as exc:  # noqa: BLE001 - a full queue: the next resend tries again
                self.count("link_errors", f"challenge send failed: {exc}")

    # ------------------------------------------------------------------ in
    def poll(self) -> list:
        """Commands first, then states: what ``wait`` queued, then at most MAX_FRAMES_PER_POLL frames or
        POLL_BUDGET_S more."""
        self._challenge_tick(time.monotonic())
        self._drain(0.0, MAX_FRAMES_PER_POLL, POLL_BUDGET_S)
        events, self._queued, self._queued_commands = self._queued, [], 0
        return [e for e in events if not isinstance(e, StateSample)] + [e for e in events if isinstance(e, StateSample)]

    def wait(self, timeout: float, stop) -> bool:
        """Read the bus until ``timeout`` passes (sending the challenge on time); True once a command is queued."""
        end = time.monotonic() + timeout
        while not stop.is_set():
            now = time.monotonic()
            left = end - now
            if left <= 0:
                break
            self._challenge_tick(now)
            next_tick = self.challenge.next_send_in(now) if self.key is not None else left
            self._drain(max(0.0, min(left, next_tick, 0.05)), MAX_FRAMES_PER_POLL, POLL_BUDGET_S)
            if self._queued_commands:
                return True
        return self._queued_commands > 0

    def _drain(self, first_timeout: float, max_frames: int, budget_s: float) -> None:
        import can

        t_end = time.monotonic() + budget_s
        for k in range(max_frames):
            if k and time.monotonic() > t_end:
                break
            try:
                msg = self.bus.recv(timeout=first_timeout if k == 0 else 0.0)
            except can.CanError as exc:
                self.count("link_errors", f"bus error: {exc}")
                break
            if msg is None:
                break
            if msg.is_error_frame:
                self.count("link_errors", "CAN error frame")
                continue
            if msg.is_extended_id or msg.is_remote_frame:
                # 29-bit ids are never ours, whatever their low 11 bits (an extended 0x130 used to arm)
                self.count("frames_rejected", f"{'extended' if msg.is_extended_id else 'remote'} frame "
                                              f"0x{msg.arbitration_id:x} ignored")
                continue
            t_bus = msg.timestamp if msg.timestamp else None
            try:
                ev = self._decode(msg.arbitration_id, bytes(msg.data), t_bus)
            except (FrameError, ValueError) as exc:
                self.count("frames_rejected", str(exc))
                continue
            if ev is None:
                continue
            if isinstance(ev, StateSample):
                states = [e for e in self._queued if isinstance(e, StateSample)]
                if len(states) >= 64:  # only the newest is flown
                    self._queued.remove(states[0])
            else:
                self._queued_commands += 1
            self._queued.append(ev)

    def _decode(self, can_id: int, data: bytes, t_bus: float | None = None):
        """One frame; ``t_bus`` is its bus timestamp (wall clock; kernel receive time on SocketCAN): a state's age
        and the pairing of a ground command with its authenticator go by when they were on the bus, not by when
        this loop read them."""
        if can_id in STATE_IDS:
            seq, vec = decode_state_frame(can_id, data)
            done = self._asm.add(can_id, seq, vec, arrival_monotonic(t_bus))
            if done is None:
                return None
            parts, t_rx = done
            qv = parts[ID_STATE_ATT]
            w2 = 1.0 - float(qv @ qv)
            if w2 < -1e-3:
                raise FrameError("state attitude: quaternion vector part longer than 1")
            quat = np.concatenate(([math.sqrt(max(w2, 0.0))], qv))
            state = to_state(Odometry(parts[ID_STATE_POS], quat, parts[ID_STATE_VEL], parts[ID_STATE_RATE],
                                      stamp=seq, t_rx=t_rx), self.dof)  # checked before its seq counts
            if not self.states.newer(seq, t_rx):
                self.count("old_states_dropped", f"state seq {seq} not after {self.states.last}")
                return None
            return state
        if can_id == ID_COMMAND:
            decode_command(data)  # a malformed command is rejected here, authenticated or not
            if self.key is None:
                return self._command_event(data)
            t = t_bus if t_bus else time.time()
            self._pending = [(f, tc) for f, tc in self._pending if t - tc <= AUTH_WINDOW_S][-(PENDING_COMMANDS - 1):]
            self._pending.append((data, t))
            return None
        if can_id == ID_COMMAND_AUTH:
            return self._authenticate(data, t_bus if t_bus else time.time())
        if can_id == ID_BOARD_STATUS:
            self.board_status = decode_status(data)
            return None
        if can_id in (ID_THRUSTER_CMD, ID_CHALLENGE):
            return None  # our own frames seen on a shared bus
        self.count("frames_ignored")
        return None

    def _command_event(self, data: bytes):
        cmd, emb, task = decode_command(data)
        if cmd in (CMD_ARM, CMD_DISARM):
            return ArmRequest(cmd == CMD_ARM)
        return MissionRequest(embedding=emb, task_index=None if task == 255 else task)

    def _authenticate(self, data: bytes, t_bus: float):
        """Pair the authenticator with the newest waiting command it verifies for (under the current or previous
        nonce). ARM and mission verifications are budgeted (guessing a MAC takes years); a DISARM's never are (a
        forged stop is only a stop, and a flood must not spend the operator's)."""
        import hmac

        if self.key is None:
            self.count("frames_ignored", "command authenticator without --key")
            return None
        counter, mac = decode_command_auth(data)
        candidates = [(f, tc) for f, tc in self._pending if 0.0 <= t_bus - tc <= AUTH_WINDOW_S]
        if not candidates:
            self.count("commands_rejected", "command authenticator without a command (or too late for it)")
            return None
        now = time.monotonic()
        self._challenge_tick(now)
        self._verifications = [t for t in self._verifications if now - t < 1.0]
        arrived = arrival_monotonic(t_bus)  # judged at its arrival on the bus, not when this loop got to it
        nonces, stop_nonces = self.challenge.valid(arrived), self.challenge.valid(arrived, stop=True)
        budget_hit = False
        tried: set[bytes] = set()
        for frame, tc in reversed(candidates):
            if frame in tried:  # the same bytes verify the same: one verification each
                continue
            tried.add(frame)
            if frame[0] != CMD_DISARM:
                if len(self._verifications) >= AUTH_MAX_PER_S:
                    budget_hit = True
                    continue
                self._verifications.append(now)
            if not any(hmac.compare_digest(mac, command_mac(self.key, frame, counter, n))
                       for n in (stop_nonces if frame[0] == CMD_DISARM else nonces)):
                continue
            self._pending.remove((frame, tc))
            if counter <= self.counter_floor:
                self.count("commands_rejected", f"replayed ground command (counter {counter} <= "
                                                f"{self.counter_floor})")
                return None
            self.counter_floor = counter
            return self._command_event(frame)
        self.count("commands_rejected", "command authenticator flood: dropped unverified" if budget_hit else
                   "ground command with a bad or expired authenticator")
        return None

    def send_command(self, command: np.ndarray) -> None:
        with self._lock:
            self._seq = (self._seq + 1) & 0xFF
            for data in encode_thruster_cmd(command, self._seq, self.ttl_ms, self.binary):
                try:
                    _send(self.bus, ID_THRUSTER_CMD, data)
                except Exception as exc:  # noqa: BLE001 - bus-off and friends: link loss, counted
                    self.count("link_errors", f"send failed: {exc}")

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001
            pass


def open_transport(spec, channel: str, options: dict) -> CanTransport:
    """``hypergnc run --can CHANNEL``: the link for ``spec``'s robot from the run options (``LinkInfo.open``)."""
    from hypergnc.links import read_key

    key_file = options.get("key_file")
    return CanTransport(spec.dof, spec.action.kind == "binary", channel=channel,
                        interface=options.get("can_interface", "socketcan"),
                        key=read_key(key_file) if key_file else None)
