"""The thruster board in Python (``BoardEmulator``: the rules of ``firmware_ref/thruster_board.c``) and the robot's
end of the CAN link in the HIL harness (``CanPlantLink``: state frames out, thruster frames in through the board)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hypergnc.links.can import (
    BOARD_ACTIVE,
    BOARD_EXPIRED,
    BOARD_REJECTED,
    BOARD_SAFE,
    CMD_ARM,
    ID_BOARD_STATUS,
    ID_CHALLENGE,
    ID_COMMAND,
    ID_THRUSTER_CMD,
    MODE_DUTY_HI,
    BoardStatus,
    CommandCounter,
    FrameError,
    GroundStation,
    _send,
    decode_thruster_cmd,
    encode_command,
    encode_state,
    encode_status,
    open_bus,
)


@dataclass
class BoardEmulator:
    """The thruster board's rules (same as firmware_ref/thruster_board.c): a valid newer frame sets its outputs
    until their own time-to-live passes (a duty half renews only its half); while no output is live any valid frame
    is taken and re-seeds the sequence (a restarted loop is obeyed at once); a bad frame turns every output off."""

    outputs: list[float] = field(default_factory=lambda: [0.0] * 8)
    last_seq: list[int | None] = field(default_factory=lambda: [None, None, None])
    expiry_ms: list[float] = field(default_factory=lambda: [0.0] * 8)
    live: list[bool] = field(default_factory=lambda: [False] * 8)
    state: int = BOARD_SAFE
    rejected: int = 0
    expired: int = 0
    counter: int = 0

    def all_off(self) -> None:
        self.outputs = [0.0] * 8
        self.live = [False] * 8

    def receive(self, data: bytes, now_ms: float, extended: bool = False) -> bool | None:
        """True accepted, False rejected (all off), None an extended-id frame (never ours, ignored)."""
        if extended:
            return None
        try:
            f = decode_thruster_cmd(data)
        except FrameError:
            self.rejected += 1
            self.state = BOARD_REJECTED
            self.all_off()
            return False
        last = self.last_seq[f.mode]
        if any(self.live) and last is not None and not 0 < ((f.seq - last) & 0xFF) < 128:  # duplicate or older
            self.rejected += 1
            self.state = BOARD_REJECTED
            self.all_off()
            return False
        self.last_seq[f.mode] = f.seq
        base = 4 if f.mode == MODE_DUTY_HI else 0
        for i, v in enumerate(f.values):
            self.outputs[base + i] = v
            self.expiry_ms[base + i] = now_ms + f.ttl_ms
            self.live[base + i] = True
        self.state = BOARD_ACTIVE
        return True

    def tick(self, now_ms: float) -> None:
        if self.state != BOARD_ACTIVE:
            return
        lapsed = [i for i in range(8) if self.live[i] and now_ms >= self.expiry_ms[i]]
        for i in lapsed:
            self.outputs[i] = 0.0
            self.live[i] = False
        if lapsed:
            self.expired += 1
            if not any(self.live):
                self.state = BOARD_EXPIRED

    def status(self) -> BoardStatus:
        self.counter = (self.counter + 1) & 0xFF
        mask = sum(1 << i for i, v in enumerate(self.outputs) if v > 0)
        seq = next((s for s in self.last_seq if s is not None), 0)
        return BoardStatus(mask, seq, self.state, self.rejected, self.expired, 0, self.counter)


class CanPlantLink:
    """The robot's end in the harness: state frames out, thruster frames in through a BoardEmulator."""

    def __init__(self, channel: str = "hypergnc", interface: str = "virtual", bus=None) -> None:
        self.bus = bus if bus is not None else open_bus(channel, interface)
        self.board = BoardEmulator()
        self._seq = 0
        self.commands_rx = 0
        self._ground: GroundStation | None = None
        self._challenges: list = []  # the loop's HGNC_CHALLENGE frames heard (the newest few)

    def send_state(self, pos, quat, lin_vel_w, ang_vel_b, corrupt: bool = False) -> None:
        self._seq = (self._seq + 1) & 0xFF
        for can_id, data in encode_state(pos, quat, lin_vel_w, ang_vel_b, self._seq):
            if corrupt:
                data = bytes((data[0] ^ 0x5A,)) + data[1:]
            _send(self.bus, can_id, data)

    def send_ground(self, data: bytes, can_id: int = ID_COMMAND) -> None:
        _send(self.bus, can_id, data)

    def send_ground_command(self, command: int, embedding=(0, 0, 0, 0, 0), task: int = 255,
                            key: bytes | None = None, counter: CommandCounter | None = None) -> None:
        """A ground command, followed by its authenticator (under the loop's newest challenge heard by ``poll``)
        when a key is given."""
        if key is None:
            self.send_ground(encode_command(command, embedding, task))
            return
        if self._ground is None or self._ground.key != key:
            self._ground = GroundStation(key, counter or CommandCounter(None), self.bus)
        for msg in self._challenges:
            self._ground.hear(msg)
        for can_id, data in self._ground.frames(command, embedding, task):
            self.send_ground(data, can_id)

    def poll(self, now_ms: float) -> None:
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            if msg.arbitration_id == ID_CHALLENGE and not msg.is_extended_id:
                self._challenges = [*self._challenges[-3:], msg]
            if msg.arbitration_id == ID_THRUSTER_CMD and not msg.is_extended_id:
                self.commands_rx += 1
                self.board.receive(bytes(msg.data), now_ms)
                _send(self.bus, ID_BOARD_STATUS, encode_status(self.board.status()))
        self.board.tick(now_ms)

    def outputs(self) -> np.ndarray:
        return np.asarray(self.board.outputs, dtype=np.float64)

    def close(self) -> None:
        self.bus.shutdown()

    # ------------------------------------------------------------ PlantLink (hypergnc.hil.rig)
    def arm(self) -> None:
        self.send_ground(encode_command(CMD_ARM))

    def send_plant_state(self, state, quat, corrupt: bool = False, t_measured: float | None = None) -> None:
        # CAN state frames carry a sequence number, no time: a delayed state cannot show its age (t_measured unused)
        pos, _, vel, rate = state
        if len(pos) == 2:  # the platform on the 6-DOF frames: z = 0, rates about z
            pos, vel, rate = np.concatenate((pos, [0.0])), np.concatenate((vel, [0.0])), np.array([0.0, 0.0, rate[0]])
        self.send_state(pos, quat, vel, rate, corrupt=corrupt)

    def advance(self, now_s: float) -> None:
        self.poll(now_s * 1e3)

    def drain(self) -> None:
        while self.bus.recv(timeout=0.0) is not None:
            pass

    def gone_safe(self) -> bool:
        return self.board.state != BOARD_ACTIVE

    def roundtrip_us(self) -> list[float]:
        return []
