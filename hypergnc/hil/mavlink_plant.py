"""The robot's end of the MAVLink link in the HIL harness: ODOMETRY out, SET_ACTUATOR_CONTROL_TARGET in."""

from __future__ import annotations

import time

import numpy as np

from hypergnc.links.mavlink import (
    CMD_ARM_DISARM,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_FRD,
    MAV_FRAME_LOCAL_NED,
    _setup_signing,
    connect,
)
from hypergnc.rotation import quat_rotate_inverse
from hypergnc.runtime.odometry import to_ned


class MavlinkPlantLink:
    """The robot's end in the harness: ODOMETRY out, SET_ACTUATOR_CONTROL_TARGET in. Like the CAN board, it turns
    every output off when no command arrives for ``ttl_s``. ``ned``: odometry as PX4 sends it (MAV_FRAME_LOCAL_NED,
    the velocity in MAV_FRAME_BODY_FRD), converted from the plant's frames by ``runtime.odometry.to_ned``."""

    def __init__(self, url: str, num_thrusters: int, key: bytes | None = None, ttl_s: float = 0.5,
                 system_id: int = 2, ned: bool = False) -> None:
        self.ned = ned
        self.conn = connect(url, system_id, 1)
        _setup_signing(self.conn, key, None)
        self.mav = self.conn.mav
        self.n = num_thrusters
        self.ttl_s = ttl_s
        self._outputs = np.zeros(num_thrusters)
        self._last_cmd_t: float | None = None
        self.ttl_expired = True  # no valid command within ttl_s: every output is off
        self.expired = 0
        self.commands_rx = 0
        self.acks: list[tuple[int, int]] = []
        self.texts: list[str] = []
        self.heartbeats = 0
        self.last_heartbeat = None
        self.echo_stamps: list[tuple[float, int]] = []  # (arrival, time_usec echoed) for latency

    def send_state(self, time_usec: int, pos, quat, lin_vel_w, ang_vel_b, corrupt: bool = False) -> None:
        pos = list(pos) + [0.0] * (3 - len(pos))
        vel = list(lin_vel_w) + [0.0] * (3 - len(lin_vel_w))
        rate = [0.0, 0.0, 0.0] if len(ang_vel_b) == 1 else list(ang_vel_b)
        if len(ang_vel_b) == 1:
            rate[2] = float(ang_vel_b[0])
        frames = (MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_FRD)
        if self.ned:
            pos, quat, vel, rate = to_ned(pos, quat, vel, rate)
            vel = quat_rotate_inverse(quat, vel)  # PX4 sends the velocity in the body frame
            frames = (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD)
        msg = self.mav.odometry_encode(int(time_usec), *frames, *map(float, pos), [float(q) for q in quat],
                                       *map(float, vel), *map(float, rate), [float("nan")] * 21, [float("nan")] * 21)
        buf = bytearray(msg.pack(self.mav))
        if corrupt:
            buf[len(buf) // 2] ^= 0xA5
        self.conn.write(bytes(buf))

    def send_command_long(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, command, 0, *p)

    def send_raw(self, data: bytes) -> None:
        self.conn.write(data)

    def poll(self, now: float) -> None:
        for _ in range(1000):
            try:
                msg = self.conn.recv_msg()
            except Exception:  # noqa: BLE001 - the plant keeps going too
                break
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "SET_ACTUATOR_CONTROL_TARGET":
                c = np.asarray(msg.controls[: self.n], dtype=np.float64)
                if np.isfinite(c).all():
                    self._outputs = np.clip(c, 0.0, 1.0)
                    self._last_cmd_t = now
                    self.ttl_expired = False
                    self.commands_rx += 1
                    self.echo_stamps.append((time.monotonic(), int(msg.time_usec)))
            elif kind == "COMMAND_ACK":
                self.acks.append((msg.command, msg.result))
            elif kind == "STATUSTEXT":
                self.texts.append(msg.text)
            elif kind == "HEARTBEAT":
                self.heartbeats += 1
                self.last_heartbeat = msg
        if self._last_cmd_t is not None and now - self._last_cmd_t > self.ttl_s and not self.ttl_expired:
            self.expired += 1
            self.ttl_expired = True
            self._outputs = np.zeros(self.n)

    def outputs(self) -> np.ndarray:
        return self._outputs.copy()

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass

    # ------------------------------------------------------------ PlantLink (hypergnc.hil.rig)
    def arm(self) -> None:
        self.send_command_long(CMD_ARM_DISARM, 1.0)

    def send_plant_state(self, state, quat, corrupt: bool = False, t_measured: float | None = None) -> None:
        pos, _, vel, rate = state
        stamp = time.monotonic() if t_measured is None else t_measured  # a delayed state keeps its measurement time
        self.send_state(int(stamp * 1e6), pos, quat, vel, rate, corrupt=corrupt)

    def advance(self, now_s: float) -> None:
        self.poll(now_s)

    def drain(self) -> None:
        while self.conn.recv_msg() is not None:
            pass

    def gone_safe(self) -> bool:
        return self.ttl_expired

    def roundtrip_us(self) -> list[float]:
        return [arr * 1e6 - stamp for arr, stamp in self.echo_stamps if stamp > 0]
