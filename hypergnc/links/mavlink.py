"""MAVLink 2 link (pymavlink, common dialect): the control loop's end (``MavlinkTransport``; the harness's plant end
is ``hypergnc.hil.mavlink_plant``).

Control loop (``MavlinkTransport``):

- state in: ``ODOMETRY`` (331; position in ``frame_id`` MAV_FRAME_LOCAL_FRD, the robot's own world frame, or
  MAV_FRAME_LOCAL_NED, PX4's; velocity in that world frame when ``child_frame_id`` is the same frame, in the body
  frame when MAV_FRAME_BODY_FRD; body rates), or ``ATT_POS_MOCAP`` (138; velocities by finite differences of
  successive samples, ``runtime.odometry.MocapDifferentiator``). Each becomes one ``runtime.odometry.Odometry``
  record; its frame conversion, checks and projection onto the robot are ``runtime.odometry.to_state``'s;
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
  bridges rarely sign) unless ``sign_state`` is set. Signatures and replays are checked by this link
  (``links/mavlink_signing.py``: ``verify_signature``, ``SigningState``), not by pymavlink, which records a packet's
  timestamp before checking its signature.
- ``COMMAND_LONG`` must be addressed to this system / component (``target_system`` = our system id,
  ``target_component`` = ours or 0) and, with ``allowed_senders``, come from one of those system ids. Unknown
  commands are answered MAV_RESULT_UNSUPPORTED.
- UDP (``udpin:`` / ``udpout:``): each datagram is parsed on its own and stamped with its kernel arrival time. Other
  pymavlink URLs (serial, TCP) are byte streams: parsed as a stream and stamped when read (the sockets:
  ``links/mavlink_endpoints.py``).
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import numpy as np

from hypergnc.links import LinkConfigError, LinkUnavailable
from hypergnc.links.mavlink_endpoints import (  # noqa: F401 - BATCH_*: the link's figures, read by its tests
    BATCH_DATAGRAM_BYTES,
    BATCH_DATAGRAMS,
    _parse_udp_url,
    _StreamEndpoint,
    _UdpEndpoint,
    parse_peer,
)
from hypergnc.links.mavlink_signing import (  # noqa: F401 - SigningState and the signing helpers live there
    SigningState,
    read_small_file,
    signing_now,
    verify_signature,
)
from hypergnc.runtime.odometry import FRAME_NED, FRAME_WORLD, MocapDifferentiator, Odometry, to_state
from hypergnc.runtime.transport import ArmRequest, MissionRequest, StampOrder, StateSample, Transport

os.environ.setdefault("MAVLINK20", "1")

CMD_ARM_DISARM = 400
CMD_SET_MISSION = 31010
CMD_GO_TO_PHASE = 31011
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_BODY_FRD = 12
# ODOMETRY frame_id -> (the record's frame, the child_frame_ids whose velocity is in that world frame)
_ODOMETRY_FRAMES = {MAV_FRAME_LOCAL_FRD: (FRAME_WORLD, MAV_FRAME_LOCAL_FRD),
                    MAV_FRAME_LOCAL_NED: (FRAME_NED, MAV_FRAME_LOCAL_NED)}


def _mavutil():
    try:
        from pymavlink import mavutil
    except ImportError:
        raise LinkUnavailable("the MAVLink link needs pymavlink (pip install hypergnc[hil])") from None
    mavutil.set_dialect("common")
    return mavutil


def connect(url: str, source_system: int, source_component: int = 1):
    mavutil = _mavutil()
    try:
        return mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                          dialect="common", autoreconnect=True)
    except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds
        raise LinkUnavailable(f"cannot open MAVLink link {url!r} ({exc})") from None


def _setup_signing(conn, key: bytes | None, allow_unsigned) -> None:
    if key is None:
        return
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)

MAX_DATAGRAMS_PER_POLL = 4096  # a flood cannot hold the loop: at most this many datagrams ...
POLL_BUDGET_S = 0.005  # ... or this much of the loop thread's CPU time per poll; the rest waits for the next cycle
# (their arrival time is kept). CPU time, not wall time: the budget bounds the work a flood costs, and a loop
# thread preempted by another process must not leave the operator's DISARM behind one datagram it already read
RESYNC_S = 1.0  # [s] after this long without an accepted state, a backwards time_usec is taken (source restart)
MAX_COMMANDS_PER_POLL = 8  # COMMAND_LONGs acted on per poll; more are dropped and counted (never a DISARM)
MAX_QUEUED_STATES = 64  # states kept between two polls (the newest is flown); older ones are dropped
MAX_FRAMES_PER_DATAGRAM = 64  # frames decoded from one datagram; the rest of it is dropped and counted
MAX_SKIPS_PER_DATAGRAM = 8  # bytes-that-are-not-a-frame skipped per datagram; junk past that is dropped unread
MAX_PASSED_PER_DATAGRAM = 256  # frames the link does not act on, passed over on their headers, per datagram


class MavlinkTransport(Transport):
    """The control loop's end of a MAVLink link.

    Trust nothing on the link: each UDP datagram is parsed on its own (a fragment cannot swallow the next datagram),
    a state's age is its kernel arrival time (a backlog is not fresh), states whose ``time_usec`` goes backwards are
    dropped, a ``COMMAND_LONG`` acts only if it is addressed to this system and component, comes from an allowed
    sender, and (with a key) carries a valid signature that is not a replay — checked before anything is recorded.
    """

    name = "mavlink"

    def __init__(self, url: str, dof: int, num_thrusters: int = 8, key: bytes | None = None,
                 sign_state: bool = False, system_id: int = 1, target_system: int = 0,
                 clock_synced: bool = False, component_id: int = 1, allowed_senders=None,
                 signing_state_path: str | Path | None = None, peer: str | None = None,
                 new_key: bool = False) -> None:
        super().__init__()
        if num_thrusters > 8:
            raise ValueError("SET_ACTUATOR_CONTROL_TARGET carries 8 controls")
        for what, v in (("system id", system_id), ("component id", component_id)):
            if not 1 <= int(v) <= 255:
                raise LinkConfigError(f"MAVLink {what} must be in 1..255, got {v}")
        mavutil = _mavutil()
        self.mavlink = mavutil.mavlink
        self.enums = mavutil.mavlink
        self.dof = dof
        self.n = num_thrusters
        self.target_system = target_system
        self.system_id, self.component_id = int(system_id), int(component_id)
        self.allowed_senders = None if allowed_senders is None else {int(x) for x in allowed_senders}
        self.clock_synced = clock_synced  # time_usec is on our time.monotonic() clock: check the state's age too
        self.key = key
        self.signed = key is not None
        self.sign_state = sign_state
        udp = _parse_udp_url(url)
        fixed = parse_peer(peer) if peer else None
        if fixed is not None and udp is None:
            raise LinkConfigError("--peer is for UDP links (udpin:/udpout:)")
        self.signing = SigningState(signing_state_path, key, new_key) if key is not None else None
        self.endpoint: _UdpEndpoint | _StreamEndpoint = (
            _UdpEndpoint(*udp, peer=fixed) if udp else _StreamEndpoint(connect(url, system_id, 1)))
        self.datagrams = udp is not None
        self._stream_parser = None if udp else self._new_parser()
        self._known_ids = frozenset(self.mavlink.mavlink_map)
        signed = [self.mavlink.MAVLINK_MSG_ID_COMMAND_LONG]
        if sign_state:
            signed += [self.mavlink.MAVLINK_MSG_ID_ODOMETRY, self.mavlink.MAVLINK_MSG_ID_ATT_POS_MOCAP]
        self._signed_ids = frozenset(signed)
        self._wanted_ids = frozenset((self.mavlink.MAVLINK_MSG_ID_COMMAND_LONG, self.mavlink.MAVLINK_MSG_ID_ODOMETRY,
                                      self.mavlink.MAVLINK_MSG_ID_ATT_POS_MOCAP))  # what _checked_event acts on
        self.mav = self.mavlink.MAVLink(self.endpoint, self.system_id, self.component_id)
        if self.signing is not None:  # set exactly when there is a key
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = max(signing_now(), self.signing.tx_timestamp + 1)
        self.warnings: list[str] = []
        if key is None:
            self.warnings.append("MAVLink commands are not authenticated (no --key): anyone on this link can arm")
        if self.allowed_senders is None:
            self.warnings.append("MAVLink commands are accepted from any system id (no --ground-system)")
        if not self.endpoint.fixed_peer:
            self.warnings.append(
                "udpin without --peer: thruster commands and replies go to " + (
                    "the sender of the last valid signed message" if key is not None else
                    "the first sender of an accepted message, for good (no key: nothing else can be trusted)"))
        if self.signing is not None and self.signing.lost:
            self.warnings.append(f"ARM refused for this run: {self.signing.arm_refusal()}")
        self._queued: list = []  # events taken from the socket while the loop waited (``wait``)
        self._queued_commands = 0
        self.states = StampOrder(RESYNC_S, restart_jump=10_000_000)
        self._mocap = MocapDifferentiator()
        self._lock = threading.Lock()
        self._last_heartbeat = 0.0
        self._stamp = 0
        self.heartbeat_period_s = 1.0
        self._commands_this_poll = 0

    def _new_parser(self):
        parser = self.mavlink.MAVLink(None)
        parser.robust_parsing = True
        return parser

    # ------------------------------------------------------------------ in
    def poll(self) -> list:
        """Commands first, then states: what ``wait`` queued, then at most MAX_DATAGRAMS_PER_POLL datagrams or
        POLL_BUDGET_S more."""
        self._drain(MAX_DATAGRAMS_PER_POLL, POLL_BUDGET_S)
        events, self._queued, self._queued_commands = self._queued, [], 0
        self._commands_this_poll = 0
        return [e for e in events if not isinstance(e, StateSample)] + [e for e in events if isinstance(e, StateSample)]

    def wait(self, timeout: float, stop) -> bool:
        """Read the socket until ``timeout`` passes: the kernel's buffer never fills between two cycles, however
        fast a flood comes. True as soon as a command is queued."""
        endpoint = self.endpoint
        if not isinstance(endpoint, _UdpEndpoint):  # a byte stream (not self.datagrams)
            return super().wait(timeout, stop)
        end = time.monotonic() + timeout
        while not stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                break
            if endpoint.readable(min(left, 0.05)):
                self._drain(MAX_DATAGRAMS_PER_POLL, POLL_BUDGET_S, count_budget=False)
                if self._queued_commands:
                    return True
        return self._queued_commands > 0

    def _drain(self, max_datagrams: int, budget_s: float, count_budget: bool = True) -> None:
        t_end = time.thread_time() + budget_s  # the loop thread's CPU time (see POLL_BUDGET_S)
        k = handled = 0  # datagrams read from the socket / datagrams parsed (a batch's leftovers are read already)
        while k < max_datagrams:
            if handled and time.thread_time() > t_end:
                if count_budget:
                    self.count("poll_budget_exhausted")
                break
            try:
                got, empty, n, budget_hit = self.endpoint.recv_nonempty(max_datagrams - k, t_end)
            except Exception as exc:  # noqa: BLE001 - socket errors: counted, not fatal
                self.count("link_errors", str(exc))
                break
            k += n
            if empty:
                self.counters["empty_datagrams"] += empty
            endpoint = self.endpoint
            if isinstance(endpoint, _UdpEndpoint) and endpoint.too_long:  # a byte stream has no datagrams
                self.counters["datagrams_too_long"] += endpoint.too_long
                endpoint.too_long = 0
            if got is None:
                if budget_hit and count_budget:
                    self.count("poll_budget_exhausted")
                break
            data, t_rx, addr = got
            handled += 1
            msgs = self._parse_datagram(data) if self.datagrams else self._parse_stream(data)
            for msg in msgs:
                ev = self._checked_event(msg, t_rx, addr)
                if ev is None:
                    continue
                if isinstance(ev, StateSample):
                    states = [e for e in self._queued if isinstance(e, StateSample)]
                    if len(states) >= MAX_QUEUED_STATES:  # only the newest is flown: drop the oldest queued
                        self._queued.remove(states[0])
                        self.count("states_superseded")
                else:
                    self._queued_commands += 1
                self._queued.append(ev)

    def _parse_stream(self, data: bytes) -> list:
        parser = self._stream_parser
        if parser is None:  # a datagram link: each datagram is parsed on its own (``_parse_datagram``)
            return []
        try:
            return parser.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds on garbage
            self.count("frames_rejected", f"undecodable bytes: {exc}")
            return []

    def _frame_at(self, data: bytes, i: int) -> tuple[int, int]:
        """(length, message id) of the MAVLink frame a header at ``i`` declares, or (0, -1) when the bytes there
        cannot start a frame of our dialect: wrong magic, undefined incompatibility flags, an unknown message id, or
        a frame that would run past the datagram. O(1): random bytes are rejected here, never fed to the parser
        byte by byte (a flood of 100 such 8 KB datagrams a second held the loop past its period)."""
        n = len(data)
        if data[i] == 0xFD and i + 10 <= n:
            inc = data[i + 2]
            size, msgid = 12 + data[i + 1] + (13 if inc & 0x01 else 0), int.from_bytes(data[i + 7:i + 10], "little")
            ok = inc in (0, 1)
        elif data[i] == 0xFE and i + 6 <= n:
            size, msgid, ok = 8 + data[i + 1], data[i + 5], True
        else:
            return 0, -1
        return (size, msgid) if ok and msgid in self._known_ids and i + size <= n else (0, -1)

    def _parse_datagram(self, data: bytes) -> list:
        """Every message of one datagram that the link acts on, each frame found by its header and parsed on its
        own.

        A MAVLink datagram is whole frames back to back from its first byte: one that does not start with a
        magic byte is not MAVLink and is dropped unread (random datagrams, O(1) each). Frames of messages the
        link does not act on (HEARTBEAT and the rest) are passed over on their header alone (their declared
        length), never decoded. Bytes that cannot start a frame (a stray magic byte or a truncated frame in
        front of a real one) are skipped to the next magic byte, so they never swallow a genuine DISARM behind
        them, at most MAX_SKIPS_PER_DATAGRAM times. With a key, a command (or, with sign_state, a state) whose
        signature does not check out on its raw bytes is rejected before it is decoded. At most
        MAX_FRAMES_PER_DATAGRAM frames are decoded."""
        out: list = []
        n = len(data)
        if not data or data[0] not in (0xFD, 0xFE):
            self.count("frames_rejected", "datagram does not start with a MAVLink frame")
            return out
        i, frames, skips, passed = 0, 0, 0, 0
        while i < n:
            size, msgid = self._frame_at(data, i)
            if size and msgid in self._wanted_ids:
                msgs = self._decode_frame(data[i:i + size], msgid)
                if msgs is not None:
                    out += msgs
                    frames += 1
                    i += size
                    if frames >= MAX_FRAMES_PER_DATAGRAM and i < n:
                        self.count("frames_rejected", f"datagram holds more than {MAX_FRAMES_PER_DATAGRAM} frames")
                        return out
                    continue
            elif size:  # a frame the link does not act on (HEARTBEAT, telemetry): passed over on its header
                passed += 1
                if passed > MAX_PASSED_PER_DATAGRAM:
                    self.count("frames_rejected", f"datagram holds more than {MAX_PASSED_PER_DATAGRAM} other frames")
                    return out
                i += size
                continue
            else:
                skips += 1
                if skips > MAX_SKIPS_PER_DATAGRAM:
                    self.count("frames_rejected", "datagram: too much that is not a frame")
                    return out
            nxt = [k for k in (data.find(b"\xfd", i + 1), data.find(b"\xfe", i + 1)) if k >= 0]
            i = min(nxt) if nxt else n
        if skips:
            self.count("frames_rejected", "datagram: bytes that are not a frame (skipped)")
        return out

    def _decode_frame(self, frame: bytes, msgid: int):
        """The messages of one structurally whole frame (a list, empty when the link rejects it on its raw
        bytes), or None when the parser does not take it (bad CRC: not a frame after all)."""
        if self.key is not None:
            if msgid in self._signed_ids and not verify_signature(self.key, frame)[0]:
                self.count("unsigned_rejected", f"message {msgid}: unsigned or bad signature")
                self.count("frames_rejected", f"message {msgid}: unsigned or bad signature")
                return []
        parser = self._new_parser()
        try:
            msgs = parser.parse_buffer(frame) or []
        except Exception:  # noqa: BLE001 - pymavlink raises many kinds on garbage
            return None
        if parser.buf_len() or any(m.get_type() == "BAD_DATA" for m in msgs) or not msgs:
            return None
        return msgs

    def _checked_event(self, msg, t_rx: float, addr=None):
        """The event (or None) after the link checks; counts every rejection. Only a sender that proved itself
        moves the output peer (``_move_peer``)."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.count("frames_rejected", getattr(msg, "reason", "bad data"))
            return None
        is_command = kind == "COMMAND_LONG"
        is_state = kind in ("ODOMETRY", "ATT_POS_MOCAP")
        signed_ok = False
        if self.key is not None and (is_command or (is_state and self.sign_state)):
            buf = bytes(msg.get_msgbuf())
            ok, link_id, ts = verify_signature(self.key, buf)
            if not ok:
                self.count("unsigned_rejected", f"{kind}: unsigned or bad signature")
                self.count("frames_rejected", f"{kind}: unsigned or bad signature")
                return None
            fresh, why = (self.signing.accept(link_id, msg.get_srcSystem(), msg.get_srcComponent(), ts)
                          if self.signing is not None else (False, "no replay state"))  # set with the key
            if not fresh:
                self.count("replays_rejected", f"{kind}: {why}")
                self.count("frames_rejected", f"{kind}: {why}")
                return None
            signed_ok = True
        stop = is_command and msg.command == CMD_ARM_DISARM and msg.param1 == 0.0
        if is_command:
            if msg.target_system != self.system_id or msg.target_component not in (self.component_id, 0):
                self.count("foreign_target", f"COMMAND_LONG for {msg.target_system}/{msg.target_component}")
                return None
            if self.allowed_senders is not None and msg.get_srcSystem() not in self.allowed_senders:
                self.count("foreign_sender", f"COMMAND_LONG from system {msg.get_srcSystem()}")
                return None
            self._commands_this_poll += 1
            if self._commands_this_poll > MAX_COMMANDS_PER_POLL and not stop:  # a stop is never rate-limited
                self.count("commands_throttled")
                return None
            if signed_ok and not stop and self.signing is not None:
                # Saved before the command can act. A stop is not saved (a replayed DISARM is safe, and a slow
                # or failing disk must not delay it); a failed save refuses an ARM, loudly, but drops nothing.
                try:
                    self.signing.save()
                except OSError as exc:
                    self.count("state_save_failed", f"replay state not saved: {exc}")
        if not (is_command or is_state):
            return None  # HEARTBEAT and the rest: never a reason to send anyone the thrusters' stream
        if is_command and addr is not None:  # passed every check: its ACK (even UNSUPPORTED) must reach the sender
            self._move_peer(addr, signed_ok)
        try:
            ev = self._event(kind, msg, t_rx)
            if is_state and addr is not None and ev is not None:  # a state only once its content passed too
                self._move_peer(addr, signed_ok)
            if isinstance(ev, ArmRequest) and ev.arm and self.signing is not None:
                ev.refused = self.signing.arm_refusal()
            return ev
        except (ValueError, TypeError, IndexError) as exc:
            self.count("frames_rejected", f"{kind}: {exc}")
            return None

    def _move_peer(self, addr, authenticated: bool) -> None:
        """Where thruster commands and replies go. A fixed peer (udpout, ``peer``) never moves. With a key, only a
        message with a valid signature that is not a replay moves it: unsigned traffic (HEARTBEAT, unsigned
        states) from anyone never does. Without a key nothing can be told apart, so the first sender of an
        accepted message keeps it for good (a later stranger cannot take the thrusters' stream away)."""
        if self.endpoint.fixed_peer or not isinstance(self.endpoint, _UdpEndpoint):  # a byte stream has one peer
            return
        if self.key is not None:
            if authenticated:
                self.endpoint.accept_peer(addr)
        elif self.endpoint.peer is None:
            self.endpoint.accept_peer(addr)

    def _fresh_stamp(self, stamp: int, t_rx: float) -> bool:
        """States whose time_usec goes backwards are old: dropped (the shared rule, ``StampOrder``). A jump back
        of more than 10 s (a restarted source), or any stamp once no state has been accepted for RESYNC_S (a
        forged future stamp must not hold the real stream out for long), starts over."""
        last = self.states.last
        if not self.states.newer(stamp, t_rx):
            self.count("old_states_dropped", f"time_usec {stamp} after {last}")
            return False
        return True

    def _event(self, kind: str, msg, t_rx: float):
        if kind == "ODOMETRY":
            frame, world_child = _ODOMETRY_FRAMES.get(msg.frame_id, (None, None))
            if frame is None or msg.child_frame_id not in (world_child, MAV_FRAME_BODY_FRD):
                raise ValueError(f"frame_id {msg.frame_id} / child_frame_id {msg.child_frame_id}: expected "
                                 f"MAV_FRAME_LOCAL_FRD ({MAV_FRAME_LOCAL_FRD}) / LOCAL_FRD or BODY_FRD, or "
                                 f"MAV_FRAME_LOCAL_NED ({MAV_FRAME_LOCAL_NED}) / LOCAL_NED or BODY_FRD")
            odom = Odometry(np.array([msg.x, msg.y, msg.z], dtype=np.float64), np.array(msg.q, dtype=np.float64),
                            np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64),
                            np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=np.float64), frame,
                            vel_in_body=msg.child_frame_id == MAV_FRAME_BODY_FRD,
                            quality=int(getattr(msg, "quality", 0)))  # -1: the source's odometry has failed
            state = to_state(odom, self.dof)  # checked and projected before its stamp can count as the newest
            if not self._fresh_stamp(int(msg.time_usec), t_rx):
                return None
            return self._stamped(state, msg.time_usec, t_rx)
        if kind == "ATT_POS_MOCAP":
            pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
            q = np.array(msg.q, dtype=np.float64)
            state = to_state(Odometry(pos, q, np.zeros(3), np.zeros(3)), 6)  # the pose checked before any use
            if not self._fresh_stamp(int(msg.time_usec), t_rx):
                return None
            att = np.asarray(state.att)  # 6-DOF: the quaternion (the array itself, not a copy)
            # Velocities by differences over the samples' *arrival* times: the sender's stamps are not trusted.
            vel, rate = self._mocap.update(t_rx, state.pos_w, att)
            if vel is None:
                return None
            return self._stamped(to_state(Odometry(state.pos_w, att, vel, rate), self.dof), msg.time_usec, t_rx)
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
            self.reply(token, None, f"command {msg.command} is not supported")
            return None
        return None

    def _stamped(self, state: StateSample, stamp, t_rx: float) -> StateSample:
        state.stamp, state.t_rx = stamp, t_rx
        state.t_src = stamp * 1e-6 if self.clock_synced else None
        return state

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
                    if self.signing is not None:
                        self.signing.tx_timestamp = self.mav.signing.timestamp
            except OSError as exc:
                self.count("link_errors", f"send failed: {exc}")

    def reply(self, token, accepted: bool | None, reason: str = "") -> None:
        """COMMAND_ACK: accepted, denied, or (accepted None) unsupported."""
        if token is None:
            return
        command, sysid, compid = token
        e = self.enums
        result = e.MAV_RESULT_ACCEPTED if accepted else (e.MAV_RESULT_UNSUPPORTED if accepted is None
                                                         else e.MAV_RESULT_DENIED)
        with self._lock:
            try:
                self.mav.command_ack_send(command, result, 0, 0, sysid, compid)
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
        if self.signing is not None:
            self.signing.tx_timestamp = max(self.signing.tx_timestamp, self.mav.signing.timestamp)
            try:
                self.signing.save()
            except OSError:
                pass
        try:
            self.endpoint.close()
        except Exception:  # noqa: BLE001
            pass


def open_transport(spec, url: str, options: dict) -> MavlinkTransport:
    """``hypergnc run --mavlink URL``: the link for ``spec``'s robot from the run options (``LinkInfo.open``)."""
    from hypergnc.links import read_key

    key_file = options.get("key_file")
    return MavlinkTransport(
        url, spec.dof, spec.action.num_thrusters, key=read_key(key_file) if key_file else None,
        sign_state=options.get("sign_state", False), system_id=options.get("system_id", 1),
        component_id=options.get("component_id", 1), allowed_senders=options.get("ground_systems") or None,
        signing_state_path=(options.get("signing_state") or f"{key_file}.state") if key_file else None,
        peer=options.get("peer"), new_key=options.get("new_key", False))
