"""MAVLink 2 bridge (pymavlink, common dialect): the control loop's end and the plant's end of the link.

Control loop (``MavlinkTransport``):

- state in: ``ODOMETRY`` (331; position in ``frame_id`` MAV_FRAME_LOCAL_FRD, velocity in the world frame when
  ``child_frame_id`` is MAV_FRAME_LOCAL_FRD, in the body frame when MAV_FRAME_BODY_FRD; body rates), or
  ``ATT_POS_MOCAP`` (138; velocities by finite differences of successive samples);
- commands out: ``SET_ACTUATOR_CONTROL_TARGET`` (139), ``controls[i]`` = thruster i command in [0, 1]
  (``time_usec`` = the ``time_usec`` of the state it was computed from);
- ``HEARTBEAT`` at 1 Hz, type MAV_TYPE_SPACECRAFT_ORBITER, MAV_MODE_FLAG_SAFETY_ARMED when armed, system status
  ACTIVE / STANDBY / CRITICAL (armed but safe); ``ACTUATOR_OUTPUT_STATUS`` (375) every cycle; ``STATUSTEXT`` for
  events and rejections;
- requests in by ``COMMAND_LONG``, answered with ``COMMAND_ACK`` (and a STATUSTEXT giving the reason when denied):

  =================================  ==========================================================================
  MAV_CMD_COMPONENT_ARM_DISARM (400)  param1 = 1 arm, 0 disarm
  MAV_CMD_USER_1 (31010)              set mission: param1-5 the embedding [pos, att, vel, brake, safe] in [0, 1],
                                      param6 the task index in spec.json's ``tasks`` (-1 keeps the task)
  MAV_CMD_USER_2 (31011)              go to mission phase param1 (0-based)
  =================================  ==========================================================================

- signing (MAVLink 2): with a key file (32 raw bytes or 64 hex characters) outgoing messages are signed and an
  unsigned or badly signed ``COMMAND_LONG`` is dropped and counted; state messages may be unsigned (motion-capture
  bridges rarely sign) unless ``sign_state`` is set.
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import numpy as np

from hypergnc.runtime.transport import ArmRequest, MissionRequest, StateSample, Transport

os.environ.setdefault("MAVLINK20", "1")

CMD_ARM_DISARM = 400
CMD_SET_MISSION = 31010
CMD_GO_TO_PHASE = 31011
MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_BODY_FRD = 12


def _mavutil():
    try:
        from pymavlink import mavutil
    except ImportError:
        raise RuntimeError("the MAVLink link needs pymavlink (pip install hypergnc[hil])") from None
    mavutil.set_dialect("common")
    return mavutil


def read_key(path: str | Path) -> bytes:
    """A signing key file: 32 raw bytes, or 64 hex characters (whitespace ignored)."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"signing key file {path} does not exist")
    data = path.read_bytes()
    if len(data) == 32:
        return data
    text = data.decode(errors="replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ValueError(f"{path}: a signing key is 32 bytes (raw) or 64 hex characters, got {len(data)} bytes")
    return key


def connect(url: str, source_system: int, source_component: int = 1):
    mavutil = _mavutil()
    try:
        return mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                          dialect="common", autoreconnect=True)
    except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds
        raise RuntimeError(f"cannot open MAVLink link {url!r} ({exc})") from None


def _setup_signing(conn, key: bytes | None, allow_unsigned) -> None:
    if key is None:
        return
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)


def yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def quat_yaw(q) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _rotate(q, v) -> np.ndarray:
    """Body → world."""
    w, u = q[0], np.asarray(q[1:])
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


class _MocapDiff:
    """Velocities from successive ATT_POS_MOCAP samples (first-order low-pass on the differences)."""

    def __init__(self, alpha: float = 0.5) -> None:
        self.alpha = alpha
        self.prev = None
        self.v = np.zeros(3)
        self.w = np.zeros(3)

    def update(self, t: float, pos: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.prev is not None:
            t0, p0, q0 = self.prev
            dt = t - t0
            if dt > 1e-4:
                v = (pos - p0) / dt
                dq = np.array([q0[0] * q[0] + q0[1:] @ q[1:],
                               *(q0[0] * q[1:] - q[0] * q0[1:] - np.cross(q0[1:], q[1:]))])  # q0* ⊗ q
                if dq[0] < 0:
                    dq = -dq
                w = 2.0 * dq[1:] / dt
                self.v = self.alpha * v + (1 - self.alpha) * self.v
                self.w = self.alpha * w + (1 - self.alpha) * self.w
        self.prev = (t, pos, q)
        return self.v.copy(), self.w.copy()


class MavlinkTransport(Transport):
    """The control loop's end of a MAVLink link."""

    name = "mavlink"

    def __init__(self, url: str, dof: int, num_thrusters: int = 8, key: bytes | None = None,
                 sign_state: bool = False, system_id: int = 1, target_system: int = 0,
                 clock_synced: bool = False) -> None:
        super().__init__()
        if num_thrusters > 8:
            raise ValueError("SET_ACTUATOR_CONTROL_TARGET carries 8 controls")
        self.dof = dof
        self.n = num_thrusters
        self.target_system = target_system
        self.clock_synced = clock_synced  # time_usec is on our time.monotonic() clock: check the state's age
        self.conn = connect(url, system_id, 1)
        self.signed = key is not None
        state_ids = {331, 138, 0}
        _setup_signing(self.conn, key, (lambda _m, msg_id: (msg_id in state_ids and not sign_state)))
        mavutil = _mavutil()
        self.mav = self.conn.mav
        self.enums = mavutil.mavlink
        self._mocap = _MocapDiff()
        self._lock = threading.Lock()
        self._last_heartbeat = 0.0
        self._stamp = 0
        self.heartbeat_period_s = 1.0

    # ------------------------------------------------------------------ in
    def poll(self) -> list:
        events = []
        for _ in range(1000):  # bounded: a flood cannot hold the loop
            try:
                msg = self.conn.recv_msg()
            except Exception as exc:  # noqa: BLE001 - socket errors, decode errors: counted, not fatal
                self.count("link_errors", str(exc))
                break
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = getattr(msg, "reason", "bad data")
                self.count("frames_rejected", reason)
                if "signature" in str(reason).lower():
                    self.count("unsigned_rejected", reason)
                continue
            try:
                ev = self._event(kind, msg)
            except (ValueError, TypeError, IndexError) as exc:
                self.count("frames_rejected", f"{kind}: {exc}")
                continue
            if ev is not None:
                events.append(ev)
        return events

    def _event(self, kind: str, msg):
        t_rx = time.monotonic()
        if kind == "ODOMETRY":
            q = np.asarray(msg.q, dtype=np.float64)
            pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
            vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
            if msg.child_frame_id == MAV_FRAME_BODY_FRD:
                vel = _rotate(q, vel)
            rate = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=np.float64)
            return self._sample(pos, q, vel, rate, msg.time_usec, t_rx)
        if kind == "ATT_POS_MOCAP":
            q = np.asarray(msg.q, dtype=np.float64)
            pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
            if not (np.isfinite(q).all() and np.isfinite(pos).all()):
                return self._sample(pos, q, np.full(3, np.nan), np.full(3, np.nan), msg.time_usec, t_rx)
            vel, rate = self._mocap.update(msg.time_usec * 1e-6, pos, q)
            return self._sample(pos, q, vel, rate, msg.time_usec, t_rx)
        if kind == "COMMAND_LONG":
            token = (msg.command, msg.get_srcSystem(), msg.get_srcComponent())
            if msg.command == CMD_ARM_DISARM:
                if msg.param1 not in (0.0, 1.0):
                    self.reply(token, False, f"arm/disarm param1 must be 1 or 0, got {msg.param1:g}")
                    return None
                return ArmRequest(msg.param1 == 1.0, token)
            if msg.command == CMD_SET_MISSION:
                emb = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5)
                task = None if msg.param6 < 0 or not math.isfinite(msg.param6) else int(msg.param6)
                return MissionRequest(embedding=emb, task_index=task, token=token)
            if msg.command == CMD_GO_TO_PHASE:
                if not math.isfinite(msg.param1):
                    self.reply(token, False, "phase index is not finite")
                    return None
                return MissionRequest(phase_index=int(msg.param1), token=token)
            self.reply(token, False, f"command {msg.command} is not supported")
            return None
        return None

    def _sample(self, pos, q, vel, rate, stamp, t_rx) -> StateSample:
        t_src = stamp * 1e-6 if self.clock_synced else None
        if self.dof == 3:
            yaw = quat_yaw(q) if np.isfinite(q).all() else float("nan")
            return StateSample(pos[:2], yaw, vel[:2], rate[2:3], stamp, t_rx, t_src)
        return StateSample(pos, q, vel, rate, stamp, t_rx, t_src)

    # ------------------------------------------------------------------ out
    def send_command(self, command: np.ndarray, stamp: int | None = None) -> None:
        controls = [0.0] * 8
        controls[: self.n] = [float(c) for c in command]
        with self._lock:
            try:
                self.mav.set_actuator_control_target_send(int(stamp if stamp is not None else self._stamp), 0,
                                                          self.target_system, 0, controls)
            except OSError as exc:
                self.count("link_errors", f"send failed: {exc}")

    def set_stamp(self, stamp) -> None:
        self._stamp = int(stamp)

    def send_status(self, status: dict) -> None:
        now = time.monotonic()
        e = self.enums
        with self._lock:
            try:
                cmd = status.get("command")
                if cmd is not None:
                    act = [0.0] * 32
                    act[: len(cmd)] = [float(c) for c in cmd]
                    self.mav.actuator_output_status_send(int(time.time() * 1e6), (1 << len(cmd)) - 1, act)
                if now - self._last_heartbeat >= self.heartbeat_period_s:
                    self._last_heartbeat = now
                    armed = status.get("armed", False)
                    mode = e.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (e.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
                    if not armed:
                        sys_status = e.MAV_STATE_STANDBY
                    elif status.get("safe"):
                        sys_status = e.MAV_STATE_CRITICAL
                    else:
                        sys_status = e.MAV_STATE_ACTIVE
                    self.mav.heartbeat_send(e.MAV_TYPE_SPACECRAFT_ORBITER, e.MAV_AUTOPILOT_GENERIC, mode,
                                            int(status.get("phase", 0)), sys_status)
            except OSError as exc:
                self.count("link_errors", f"send failed: {exc}")

    def reply(self, token, accepted: bool, reason: str = "") -> None:
        if token is None:
            return
        command, sysid, compid = token
        e = self.enums
        with self._lock:
            try:
                self.mav.command_ack_send(command, e.MAV_RESULT_ACCEPTED if accepted else e.MAV_RESULT_DENIED,
                                          0, 0, sysid, compid)
                if not accepted and reason:
                    self.mav.statustext_send(e.MAV_SEVERITY_WARNING, f"denied: {reason}"[:50].encode())
            except OSError as exc:
                self.count("link_errors", f"send failed: {exc}")

    def text(self, message: str, severity: int = 6) -> None:
        with self._lock:
            try:
                self.mav.statustext_send(severity, message[:50].encode())
            except OSError:
                self.count("link_errors")

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass


class MavlinkPlantLink:
    """The robot's end in the harness: ODOMETRY out, SET_ACTUATOR_CONTROL_TARGET in. Like the CAN board, it turns
    every output off when no command arrives for ``ttl_s``."""

    def __init__(self, url: str, num_thrusters: int, key: bytes | None = None, ttl_s: float = 0.5,
                 system_id: int = 2) -> None:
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
        msg = self.mav.odometry_encode(int(time_usec), MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_FRD, *pos,
                                       [float(q) for q in quat], *vel, *rate, [float("nan")] * 21,
                                       [float("nan")] * 21)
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
