"""ROS 2 link over DDS (Cyclone DDS, no ROS install): the daemon appears to ROS 2 as a node speaking its wire types.

Topics (ROS 2 names; on the wire ``rt/<name>``, types ``pkg::msg::dds_::Name_``, XCDR1 as rmw_cyclonedds and
rmw_fastrtps publish them; ``NS`` is ``hypergnc`` unless ``--namespace`` says otherwise):

=========================  =====================================  ============================================
``/NS/odom``         in    ``nav_msgs/msg/Odometry``              state: pose in the world frame, twist in the
                                                                  body frame (``child_frame_id``), as REP 105
``/NS/arm``          in    ``std_msgs/msg/Bool``                  true arms, false disarms
``/NS/mission``      in    ``std_msgs/msg/Float32MultiArray``     [e1..e5] the embedding, optionally a 6th
                                                                  number: the task index in spec.json's tasks
``/NS/phase``        in    ``std_msgs/msg/Int32``                 go to mission phase (0-based)
``/NS/thrusters``    out   ``std_msgs/msg/Float32MultiArray``     one command per thruster in [0, 1]
``/NS/status``       out   ``diagnostic_msgs/msg/DiagnosticArray``  armed, safe reason, phase, task, mission time
                                                                  (level OK flying, WARN armed but safe, STALE
                                                                  disarmed)
``/NS/events``       out   ``std_msgs/msg/String``                request answers and daemon events
=========================  =====================================  ============================================

State: reliability best-effort on our side (it matches a reliable or best-effort publisher), the newest 32 kept per
poll; outputs are reliable, keep-last 1 (a stock subscriber's default QoS matches). Each odometry message becomes one
``runtime.odometry.Odometry`` record, checked on its own by ``runtime.odometry.to_state`` (finite, unit quaternion,
planar limits for the platform) and counted when refused. A state is as
old as its *reception* (stamped by a DDS listener when it arrived, not when the loop took it) and, with
``clock_synced`` (the default: ROS time is the wall clock), as its header stamp says; a stamp not newer than the
newest accepted is dropped (``runtime.transport.StampOrder``). Samples over ``MAX_SAMPLE_BYTES`` are dropped by
Cyclone DDS before they are decoded (``Internal/MaxSampleSize`` in the domain's configuration).

With a key (``hypergnc run --ros2 --key K``) the plain ``/NS/arm``, ``/NS/mission`` and ``/NS/phase`` topics are not
read; commands come on ``/NS/command`` (``std_msgs/msg/String``) authenticated like CAN's, under the daemon's
challenge on ``/NS/challenge`` (``std_msgs/msg/String``, ``"NONCE TAG"`` in hex, a new nonce every 0.5 s, the tag
an HMAC of it with the key so a ground station takes no forged challenge)::

    hgnc1 COUNTER NONCE arm | disarm | mission E1 E2 E3 E4 E5 [TASK] | phase K  MAC

``MAC`` = first 16 bytes (hex) of HMAC-SHA256(key, ``"HGNC-ROS2|"`` + everything before it); ``COUNTER`` must beat
every counter accepted in this run, and ``NONCE`` must be the current or the previous challenge: a captured command
never acts more than 1 s after it was made, nor after a restart. ``command_text`` builds one. Without a key DDS as
used here has no authentication: any participant on the domain can arm (a warning says so at start). Odometry is
never authenticated (as unsigned MAVLink state): fly on a private domain id or with DDS Security (SROS2).

With ``px4`` (``hypergnc run --px4``) the link speaks px4_msgs to PX4's uXRCE-DDS client: ``VehicleOdometry`` in from
``/fmu/out/vehicle_odometry`` (NED / FRD, µs timestamps), ``ActuatorMotors`` out on ``/fmu/in/actuator_motors``
(normalized thrust, NaN on the motors the robot has not); the other topics as above. ``docs/links.md`` gives the
rules and what is and is not tested against a real PX4.
"""

from __future__ import annotations

import collections
import hashlib
import hmac
import math
import os
import re
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hypergnc.links import Challenge, LinkConfigError, LinkUnavailable
from hypergnc.runtime.odometry import FRAME_NED, FRAME_WORLD, Odometry, to_state
from hypergnc.runtime.transport import ArmRequest, MissionRequest, StampOrder, StateSample, Transport

MAX_SAMPLE_BYTES = 65536  # any sample on the domain larger than this is dropped by DDS before it is decoded
MAX_COMMAND_CHARS = 256  # an authenticated command line longer than this is refused unparsed
CHALLENGE_PERIOD_S = 0.5
CHALLENGE_RESEND_S = 0.1
RESYNC_S = 1.0
PX4_ODOMETRY_TOPIC = "fmu/out/vehicle_odometry"  # PX4's uXRCE-DDS names, under its namespace (px4_1/...) if any
PX4_MOTORS_TOPIC = "fmu/in/actuator_motors"
PX4_NUM_CONTROLS = 12  # ActuatorMotors.control
_LIMITS = f"<Internal><MaxSampleSize>{MAX_SAMPLE_BYTES}B</MaxSampleSize></Internal>"
LOCALHOST_CONFIG = ("<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/>"
                    "</Interfaces><AllowMulticast>false</AllowMulticast></General>" + _LIMITS + "<Discovery>"
                    "<ParticipantIndex>auto</ParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
                    "</Discovery></Domain></CycloneDDS>")
LIMITS_CONFIG = "<CycloneDDS><Domain id=\"any\">" + _LIMITS + "</Domain></CycloneDDS>"
_DOMAINS: dict = {}


def _dds():
    try:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
    except ImportError:
        raise LinkUnavailable("the ROS 2 link needs cyclonedds (pip install hypergnc[ros2])") from None
    return Policy, Qos, Domain, DomainParticipant, DataWriter, DataReader, Topic


def participant(domain: int, localhost: bool = False):
    """A DDS participant on ``domain`` with the sample size limit; ``localhost``: discovery on the loopback
    interface only (tests, the rig). The operator's CYCLONEDDS_URI is kept, the limit added to it."""

    _, _, Domain, DomainParticipant, *_ = _dds()
    if domain not in _DOMAINS:
        config = LOCALHOST_CONFIG if localhost else ",".join(
            c for c in (os.environ.get("CYCLONEDDS_URI", ""), LIMITS_CONFIG) if c)
        try:
            _DOMAINS[domain] = Domain(domain, config=config)  # kept: the domain's config lives with it
        except Exception as exc:  # noqa: BLE001 - DDS errors come in several kinds
            raise LinkUnavailable(f"cannot configure DDS domain {domain} ({exc})") from None
    try:
        return DomainParticipant(domain)
    except Exception as exc:  # noqa: BLE001 - DDS errors come in several kinds
        raise LinkUnavailable(f"cannot join DDS domain {domain} ({exc})") from None


STAMPED_DEPTH = 256  # DDS history of a listener-read topic, and the samples one listener call takes


def take_each(reader, n: int) -> tuple[list, int]:
    """(samples, how many were undecodable) of up to ``n`` samples taken from ``reader``, each decoded on its own.
    cyclonedds decodes a batch after taking it, so one undecodable sample (a stranger's invalid UTF-8 in a string)
    raised for the whole batch and the operator's DISARM taken with it was lost; now only that sample is."""
    out, bad = [], 0
    for _ in range(n):
        try:
            got = reader.take(N=1)
        except Exception:  # noqa: BLE001 - an undecodable sample: taken, dropped, counted
            bad += 1
            continue
        if not got:
            break
        out += got
    return out, bad


class Endpoints:
    """The topics of one side of the link (``inbound``: what it reads) on a participant."""

    def __init__(self, dp, namespace: str, reads: dict[str, type], writes: dict[str, type],
                 stamped: tuple[str, ...] = (), keep=None, topics: dict[str, str] | None = None) -> None:
        """``stamped`` topics are taken by a listener as each sample arrives, with its reception time; ``keep``
        (topic -> predicate) drops a stamped topic's unwanted samples there, before they can take a place in the
        bounded queue (``dropped`` counts them): a flood of junk cannot push a wanted sample out. ``topics`` gives
        some of them a ROS 2 name of their own instead of ``/namespace/name`` (PX4's ``/fmu/...`` topics)."""
        topics = dict(topics or {})
        Policy, Qos, _, _, DataWriter, DataReader, Topic = _dds()
        self.readers, self.writers = {}, {}
        self.arrived: dict[str, collections.deque] = {}  # (time.monotonic() at reception, sample) per stamped topic
        self.keep = dict(keep or {})
        self.dropped: dict[str, int] = {}
        self._lock = threading.Lock()
        for name, kind in reads.items():
            topic = Topic(dp, "rt/" + topics.get(name, f"{namespace}/{name}").strip("/"), kind)
            listener = None
            if name in stamped:  # a listener takes each sample as it arrives: its reception time, not the loop's
                from cyclonedds.core import Listener

                self.arrived[name] = collections.deque(maxlen=32)
                self.dropped[name] = 0
                listener = Listener(on_data_available=self._on_data(name))
            depth = STAMPED_DEPTH if name in stamped else 32  # a burst between two listener calls is not lost
            self.readers[name] = DataReader(dp, topic, qos=Qos(Policy.Reliability.BestEffort,
                                                              Policy.History.KeepLast(depth)), listener=listener)
        for name, kind in writes.items():
            topic = Topic(dp, "rt/" + topics.get(name, f"{namespace}/{name}").strip("/"), kind)
            self.writers[name] = DataWriter(dp, topic, qos=Qos(Policy.Reliability.Reliable(0),
                                                              Policy.History.KeepLast(1)))

    def _on_data(self, name: str):
        keep = self.keep.get(name)

        def on_data(reader) -> None:
            t = time.monotonic()
            samples, dropped = take_each(reader, STAMPED_DEPTH)
            if keep is not None:
                kept = [s for s in samples if keep(s)]
                dropped, samples = dropped + len(samples) - len(kept), kept
            with self._lock:
                self.arrived[name].extend((t, s) for s in samples)
                self.dropped[name] += dropped

        return on_data

    def take_dropped(self, name: str) -> int:
        """How many samples of ``name`` ``keep`` dropped since the last call."""
        with self._lock:
            n, self.dropped[name] = self.dropped[name], 0
        return n

    def take(self, name: str, n: int = 32) -> list:
        return take_each(self.readers[name], n)[0]

    def take_stamped(self, name: str) -> list[tuple[float, Any]]:
        """(reception time, sample) of every sample of a stamped topic since the last call, oldest first."""
        with self._lock:
            out = list(self.arrived[name])
            self.arrived[name].clear()
        return out


def px4_topics(px4_namespace: str = "") -> dict[str, str]:
    """The Endpoints names of PX4's odometry and motor topics, under PX4's namespace (``px4_1``) when given."""
    prefix = px4_namespace.strip("/")
    return {name: f"{prefix}/{topic}" if prefix else topic
            for name, topic in (("odom", PX4_ODOMETRY_TOPIC), ("thrusters", PX4_MOTORS_TOPIC))}


class _OldState(ValueError):
    """A state whose header stamp is not newer than the newest accepted."""


def stamp_of(t_wall: float):
    from hypergnc.links.ros2_msgs import Time

    sec = math.floor(t_wall)
    return Time(int(sec), int((t_wall - sec) * 1e9))


def _mac(key: bytes, text: str) -> str:
    return hmac.digest(key, b"HGNC-ROS2|" + text.encode(), hashlib.sha256)[:16].hex()


def challenge_text(key: bytes, nonce: bytes) -> str:
    return f"{nonce.hex()} {hmac.digest(key, b'HGNC-ROS2-CHAL' + nonce, hashlib.sha256)[:8].hex()}"


def decode_challenge(key: bytes, text: str) -> bytes:
    """The nonce of a genuine /NS/challenge (ValueError for a forged or malformed one)."""
    nonce_hex, _, tag = str(text)[:64].partition(" ")
    nonce = bytes.fromhex(nonce_hex)
    if len(nonce) != 8 or not hmac.compare_digest(challenge_text(key, nonce), str(text)[:64]):
        raise ValueError("challenge: tag does not match the key (forged)")
    return nonce


def command_text(key: bytes, counter: int, nonce: bytes, command: str, *args) -> str:
    """One authenticated command for /NS/command: ``command`` arm, disarm, mission (5 numbers, optional task) or
    phase (index), under the daemon's ``nonce`` (``decode_challenge``)."""
    body = " ".join(["hgnc1", str(int(counter)), nonce.hex(), command, *(f"{float(a):.6g}" if command == "mission"
                                                                         else str(int(a)) for a in args)])
    return f"{body} {_mac(key, body)}"


class Ros2Transport(Transport):
    name = "ros2"

    def __init__(self, dof: int, num_thrusters: int, domain: int = 0, namespace: str = "hypergnc",
                 clock_synced: bool = True, localhost: bool = False, key: bytes | None = None,
                 px4: bool = False, px4_namespace: str = "") -> None:
        """``px4``: odometry is px4_msgs/VehicleOdometry on PX4's ``/fmu/out/vehicle_odometry`` and the thrusters
        px4_msgs/ActuatorMotors on ``/fmu/in/actuator_motors`` (under ``px4_namespace``, PX4's multi-vehicle
        prefix), instead of ``/NS/odom`` and ``/NS/thrusters``; commands, status and events stay on ``/NS/``."""
        from hypergnc.links import ros2_msgs as m

        super().__init__()
        self.m = m
        self.dof = dof
        self.n = num_thrusters
        self.clock_synced = clock_synced
        self.px4 = px4
        self.namespace = namespace.strip("/") or "hypergnc"
        self.name = f"ros2 (domain {domain}, /{self.namespace}" + (", px4_msgs)" if px4 else ")")
        if key is not None and len(key) < 16:
            raise LinkConfigError(f"ROS 2 command key: {len(key)} bytes is too short (use 32)")
        if px4 and num_thrusters > PX4_NUM_CONTROLS:
            raise LinkConfigError(f"px4_msgs/ActuatorMotors carries {PX4_NUM_CONTROLS} motors, the robot has "
                             f"{num_thrusters}")
        self.key = key
        self.dp = participant(domain, localhost)
        reads = {"odom": m.VehicleOdometry if px4 else m.Odometry}
        reads |= {"command": m.String} if key is not None else {"arm": m.Bool, "mission": m.Float32MultiArray,
                                                                "phase": m.Int32}
        writes = {"thrusters": m.ActuatorMotors if px4 else m.Float32MultiArray, "status": m.DiagnosticArray,
                  "events": m.String}
        writes |= {"challenge": m.String} if key is not None else {}
        stamped: tuple[str, ...] = ("odom",)
        keep: dict[str, Callable[[Any], bool]] = {}  # topic -> the listener's filter (``Endpoints``)
        self._heard_counter = 0  # the newest authentic counter the listener queued
        if key is not None:  # commands taken as they arrive, authenticated there: a junk flood evicts none
            stamped, keep = ("odom", "command"), {"command": self._authentic}
        self.io = Endpoints(self.dp, self.namespace, reads=reads, writes=writes, stamped=stamped, keep=keep,
                            topics=px4_topics(px4_namespace) if px4 else None)
        if key is None:
            self.warnings = [f"the ROS 2 link is unauthenticated: any participant on DDS domain {domain} can arm and "
                             "switch missions (use --key, a private domain id or DDS Security)"]
        else:
            self.warnings = [f"ROS 2 commands only on /{self.namespace}/command, authenticated; odometry is not "
                             "(fly on a private domain id)"]
        if not clock_synced:
            self.warnings.append("ROS 2 header stamps ignored: a state's age is its reception time only")
        self.states = StampOrder(RESYNC_S, restart_jump=10_000_000 if px4 else 10.0)  # px4: [µs], else [s]
        self._stamp = 0  # px4: timestamp_sample of the state the next command answers (``set_stamp``)
        self.counter_floor = 0
        self.challenge = Challenge(8, CHALLENGE_PERIOD_S, CHALLENGE_RESEND_S)
        self._layout = m.MultiArrayLayout([m.MultiArrayDimension("thrusters", num_thrusters, num_thrusters)], 0)

    # ------------------------------------------------------------------ in
    def _state(self, msg, t_rx: float) -> StateSample:
        """nav_msgs/Odometry: pose in the world frame, twist in the body frame (REP 105), header stamp [s]."""
        if self.px4:
            return self._px4_state(msg, t_rx)
        p, q, v, w = (msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear,
                      msg.twist.twist.angular)
        odom = Odometry(np.array([p.x, p.y, p.z], dtype=np.float64), np.array([q.w, q.x, q.y, q.z], dtype=np.float64),
                        np.array([v.x, v.y, v.z], dtype=np.float64), np.array([w.x, w.y, w.z], dtype=np.float64),
                        FRAME_WORLD, vel_in_body=True)
        state = to_state(odom, self.dof)  # checked and projected before its stamp can count as the newest
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        state.stamp, state.t_rx = stamp, t_rx
        if stamp > 0:
            if not self.states.newer(stamp, t_rx):
                raise _OldState(f"header stamp {stamp:.3f} not after {self.states.last:.3f}")
            if self.clock_synced:  # on the monotonic clock: reception minus how much older the stamp is
                state.t_src = t_rx - max((time.time() - (time.monotonic() - t_rx)) - stamp, 0.0)
        return state

    def _px4_state(self, msg, t_rx: float) -> StateSample:
        """px4_msgs/VehicleOdometry: NED world / FRD body, timestamps [µs]. The state is as old as its reception
        plus what PX4 says it waited before publishing it (``timestamp - timestamp_sample``, on PX4's own clock) and,
        with ``clock_synced`` (PX4's timestamps on the wall clock, as a time-synchronized uXRCE-DDS client sends
        them), as old as ``timestamp_sample`` says."""
        m = self.m.VehicleOdometry
        if msg.pose_frame != m.POSE_FRAME_NED or msg.velocity_frame not in (m.VELOCITY_FRAME_NED,
                                                                            m.VELOCITY_FRAME_BODY_FRD):
            raise ValueError(f"VehicleOdometry pose_frame {msg.pose_frame} / velocity_frame {msg.velocity_frame}: "
                             f"expected POSE_FRAME_NED ({m.POSE_FRAME_NED}) / VELOCITY_FRAME_NED or BODY_FRD")
        sample_us, published_us = int(msg.timestamp_sample), int(msg.timestamp)
        if sample_us <= 0 or published_us < sample_us:
            raise ValueError(f"VehicleOdometry timestamp_sample {sample_us} us / timestamp {published_us} us: a "
                             "sample needs a time, before it was published")
        odom = Odometry(np.array(msg.position, dtype=np.float64), np.array(msg.q, dtype=np.float64),
                        np.array(msg.velocity, dtype=np.float64), np.array(msg.angular_velocity, dtype=np.float64),
                        FRAME_NED, vel_in_body=msg.velocity_frame == m.VELOCITY_FRAME_BODY_FRD,
                        quality=int(msg.quality))
        state = to_state(odom, self.dof)
        if not self.states.newer(sample_us, t_rx):
            raise _OldState(f"timestamp_sample {sample_us} us not after {self.states.last} us")
        state.stamp, state.t_rx = sample_us, t_rx
        state.t_src = t_rx - 1e-6 * (published_us - sample_us)
        if self.clock_synced:
            wall_rx = time.time() - (time.monotonic() - t_rx)
            state.t_src = min(state.t_src, t_rx - max(wall_rx - 1e-6 * sample_us, 0.0))
        return state

    def poll(self) -> list:
        """Commands first, then states (each with its reception time)."""
        self._challenge_tick(time.monotonic())
        events = self._commands() if self.key is not None else self._plain_commands()
        for t_rx, msg in self.io.take_stamped("odom"):
            try:
                events.append(self._state(msg, t_rx))
                self.counters["states"] += 1
            except _OldState as exc:
                self.count("old_states_dropped", str(exc))
            except (ValueError, AttributeError) as exc:
                self.count("frames_rejected", str(exc))
        return events

    def _plain_commands(self) -> list:
        events: list[ArmRequest | MissionRequest] = []
        for msg in self.io.take("arm", 8):
            events.append(ArmRequest(bool(msg.data), token=("arm", bool(msg.data))))
        for msg in self.io.take("mission", 8):
            data = list(msg.data)
            if len(data) not in (5, 6) or not all(math.isfinite(x) for x in data):
                self.count("requests_malformed", f"mission: expected 5 or 6 finite numbers, got {len(data)}")
                self._event(f"mission request refused: expected [e1..e5] or [e1..e5, task], got {len(data)} numbers")
                continue
            task = None if len(data) == 5 or data[5] < 0 else int(data[5])
            events.append(MissionRequest(tuple(float(x) for x in data[:5]), task, token=("mission", None)))
        for msg in self.io.take("phase", 8):
            events.append(MissionRequest(phase_index=int(msg.data), token=("phase", int(msg.data))))
        return events

    # ------------------------------------------------------------------ authenticated commands
    def _challenge_tick(self, now: float) -> None:
        if self.key is None or not self.challenge.tick(now):
            return
        try:
            self.io.writers["challenge"].write(self.m.String(challenge_text(self.key, self.challenge.nonce)))
        except Exception as exc:  # noqa: BLE001 - DDS errors: the next resend tries again
            self.count("link_errors", f"challenge send failed: {exc}")

    def wait(self, timeout: float, stop) -> bool:
        """Sleep in short steps, publishing the challenge on time."""
        end = time.monotonic() + timeout
        while not stop.is_set() and time.monotonic() < end:
            self._challenge_tick(time.monotonic())
            stop.wait(max(0.0, min(end - time.monotonic(), CHALLENGE_RESEND_S / 2)))
        return False

    def _authentic(self, msg) -> bool:
        """The listener's filter for /NS/command: only a sample whose authenticator checks out is queued (an HMAC
        of at most MAX_COMMAND_CHARS characters: cheap at any flood rate)."""
        if self.key is None:  # the filter of the keyed link only: without a key nothing is authentic
            return False
        try:
            text = str(msg.data)
            if len(text) > MAX_COMMAND_CHARS:
                return False
            body, _, mac = text.rpartition(" ")
            if not hmac.compare_digest(mac.encode(errors="replace"), _mac(self.key, body).encode()):
                return False
            counter = int(body.split(" ", 2)[1])
        except Exception:  # noqa: BLE001 - whatever a stranger sends: not a command
            return False
        if counter <= self._heard_counter:  # a replay of a command already heard: it cannot evict a newer one
            return False
        self._heard_counter = counter
        return True

    def _commands(self) -> list:
        events = []
        dropped = self.io.take_dropped("command")
        if dropped:
            self.counters["commands_rejected"] += dropped
            self.last_error = f"{dropped} command(s) with a bad authenticator, replayed or too long"
        for t_rx, msg in self.io.take_stamped("command"):
            try:
                events.append(self._command(str(msg.data), t_rx))
            except ValueError as exc:
                self.count("commands_rejected", str(exc)[:120])
        return [e for e in events if e is not None]

    def _command(self, text: str, arrived: float):
        """One command, its nonce judged at its reception time ``arrived`` (``Challenge.valid``)."""
        if self.key is None:  # read only with a key (``poll``): without one no command is authentic
            raise ValueError("command without a key to check it")
        if len(text) > MAX_COMMAND_CHARS:
            raise ValueError(f"command of {len(text)} characters refused unparsed")
        body, _, mac = text.rpartition(" ")
        if not hmac.compare_digest(mac.encode(errors="replace"), _mac(self.key, body).encode()):
            raise ValueError("command with a bad authenticator")
        parts = body.split(" ")
        if len(parts) < 4 or parts[0] != "hgnc1":
            raise ValueError("command: expected 'hgnc1 COUNTER NONCE COMMAND ...'")
        counter, nonce, command, args = int(parts[1]), bytes.fromhex(parts[2]), parts[3], parts[4:]
        if nonce not in self.challenge.valid(arrived, stop=command == "disarm" and not args):
            raise ValueError("command under an expired challenge (captured and held back, or from before a restart)")
        if counter <= self.counter_floor:
            raise ValueError(f"replayed command (counter {counter} <= {self.counter_floor})")
        self.counter_floor = counter
        if command in ("arm", "disarm") and not args:
            return ArmRequest(command == "arm", token=(command, None))
        if command == "mission" and len(args) in (5, 6):
            data = [float(a) for a in args]
            if not all(math.isfinite(x) for x in data):
                raise ValueError("mission: non-finite number")
            task = None if len(data) == 5 or data[5] < 0 else int(data[5])
            return MissionRequest(tuple(data[:5]), task, token=("mission", None))
        if command == "phase" and len(args) == 1:
            return MissionRequest(phase_index=int(args[0]), token=("phase", int(args[0])))
        raise ValueError(f"command {command!r} with {len(args)} arguments is not known")

    # ------------------------------------------------------------------ out
    def set_stamp(self, stamp) -> None:
        self._stamp = stamp

    def send_command(self, command: np.ndarray) -> None:
        cmd = [float(x) for x in np.asarray(command, dtype=np.float64).reshape(-1)]
        if self.px4:  # normalized thrust in [0, 1] of [-1, 1] (no thruster reverses); NaN: a motor we do not drive
            msg = self.m.ActuatorMotors(timestamp=int(time.time() * 1e6), timestamp_sample=int(self._stamp or 0),
                                        reversible_flags=0, control=cmd + [math.nan] * (PX4_NUM_CONTROLS - len(cmd)))
        else:
            msg = self.m.Float32MultiArray(self._layout, cmd)
        self.io.writers["thrusters"].write(msg)
        self.counters["commands_sent"] += 1

    def send_status(self, status: dict) -> None:
        m = self.m
        armed, safe = bool(status.get("armed")), status.get("safe")
        level = 3 if not armed else (0 if safe is None else 1)
        values = [m.KeyValue("armed", str(armed).lower()), m.KeyValue("safe", "" if safe is None else str(safe))]
        for key in ("phase", "task", "mission_time_s"):
            if key in status:
                values.append(m.KeyValue(key, str(status[key])))
        msg = m.DiagnosticArray(m.Header(stamp_of(time.time()), ""),
                                [m.DiagnosticStatus(level, "hypergnc", "flying" if armed and safe is None else
                                                    (safe or "disarmed"), self.namespace, values)])
        self.io.writers["status"].write(msg)

    def _event(self, text: str) -> None:
        self.io.writers["events"].write(self.m.String(text))

    def reply(self, token, accepted: bool, reason: str = "") -> None:
        what = token[0] if isinstance(token, tuple) else "request"
        self._event(f"{what} {'accepted' if accepted else 'refused'}" + (f": {reason}" if reason else ""))

    def text(self, message: str, severity: int = 6) -> None:
        self._event(message)

    def close(self) -> None:
        try:
            self.dp = None
            del self.io  # the readers and writers released (a closed link has none)
        except Exception:  # noqa: BLE001
            pass


def open_transport(spec, _flag, options: dict, px4: bool = False) -> Ros2Transport:
    """``hypergnc run --ros2``: the link for ``spec``'s robot from the run options (``LinkInfo.open``)."""
    from hypergnc.links import read_key

    key_file = options.get("key_file")
    px4_namespace = options.get("px4_namespace") or ""
    if px4_namespace and not (px4 and re.fullmatch(r"/?[A-Za-z][A-Za-z0-9_]*/?", px4_namespace)):
        raise LinkConfigError(f"--px4-namespace {px4_namespace!r}: " + (
            "a ROS 2 name (a letter, then letters, digits and _), such as px4_1" if px4 else "is for --px4 only"))
    return Ros2Transport(spec.dof, spec.action.num_thrusters, options.get("domain", 0),
                         options.get("namespace", "hypergnc"), key=read_key(key_file) if key_file else None,
                         px4=px4, clock_synced=not px4, px4_namespace=px4_namespace)


def open_px4(spec, flag, options: dict) -> Ros2Transport:
    """``hypergnc run --px4``: the ROS 2 link speaking px4_msgs. PX4's timestamps are on its own clock unless its
    DDS client is time-synchronized with the agent, so a state is aged by its reception and PX4's publish delay
    only (``Ros2Transport._px4_state``)."""
    return open_transport(spec, flag, options, px4=True)
