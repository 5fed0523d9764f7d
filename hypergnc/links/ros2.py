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
poll; outputs are reliable, keep-last 1 (a stock subscriber's default QoS matches). Each odometry message is
checked on its own (finite, unit quaternion, planar limits for the platform) and counted when refused. With
``clock_synced`` the header stamp (the source's wall clock) gives the state's age.

DDS as used here has no authentication: any participant on the domain can arm. Fly it on a private domain id or with
DDS Security (SROS2); the daemon's failsafes (stale state, range checks, watchdog) apply as on every link.
"""

from __future__ import annotations

import math
import time

import numpy as np

from hypergnc.rotation import quat_rotate, quat_yaw
from hypergnc.runtime.transport import ArmRequest, MissionRequest, StateSample, Transport

PLANAR_LIMITS = {"z": 10.0, "tilt": 0.2}  # [m, rad] the platform's state must be planar
LOCALHOST_CONFIG = ("<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/>"
                    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
                    "<ParticipantIndex>auto</ParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
                    "</Discovery></Domain></CycloneDDS>")
_DOMAINS: dict = {}


def _dds():
    try:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
    except ImportError:
        raise RuntimeError("the ROS 2 link needs cyclonedds (pip install hypergnc[ros2])") from None
    return Policy, Qos, Domain, DomainParticipant, DataWriter, DataReader, Topic


def participant(domain: int, localhost: bool = False):
    """A DDS participant on ``domain``; ``localhost``: discovery on the loopback interface only (tests, the rig)."""
    _, _, Domain, DomainParticipant, *_ = _dds()
    if localhost and domain not in _DOMAINS:
        _DOMAINS[domain] = Domain(domain, config=LOCALHOST_CONFIG)  # kept: the domain's config lives with it
    try:
        return DomainParticipant(domain)
    except Exception as exc:  # noqa: BLE001 - DDS errors come in several kinds
        raise RuntimeError(f"cannot join DDS domain {domain} ({exc})") from None


class Endpoints:
    """The topics of one side of the link (``inbound``: what it reads) on a participant."""

    def __init__(self, dp, namespace: str, reads: dict[str, type], writes: dict[str, type]) -> None:
        Policy, Qos, _, _, DataWriter, DataReader, Topic = _dds()
        self.readers, self.writers = {}, {}
        for name, kind in reads.items():
            topic = Topic(dp, f"rt/{namespace}/{name}", kind)
            self.readers[name] = DataReader(dp, topic, qos=Qos(Policy.Reliability.BestEffort,
                                                              Policy.History.KeepLast(32)))
        for name, kind in writes.items():
            topic = Topic(dp, f"rt/{namespace}/{name}", kind)
            self.writers[name] = DataWriter(dp, topic, qos=Qos(Policy.Reliability.Reliable(0),
                                                              Policy.History.KeepLast(1)))

    def take(self, name: str, n: int = 32) -> list:
        try:
            return list(self.readers[name].take(N=n))
        except Exception:  # noqa: BLE001 - an undecodable sample: nothing to fly
            return []


def stamp_of(t_wall: float):
    from hypergnc.links.ros2_msgs import Time

    sec = math.floor(t_wall)
    return Time(int(sec), int((t_wall - sec) * 1e9))


class Ros2Transport(Transport):
    name = "ros2"

    def __init__(self, dof: int, num_thrusters: int, domain: int = 0, namespace: str = "hypergnc",
                 clock_synced: bool = False, localhost: bool = False) -> None:
        from hypergnc.links import ros2_msgs as m

        super().__init__()
        self.m = m
        self.dof = dof
        self.n = num_thrusters
        self.clock_synced = clock_synced
        self.namespace = namespace.strip("/") or "hypergnc"
        self.name = f"ros2 (domain {domain}, /{self.namespace})"
        self.dp = participant(domain, localhost)
        self.io = Endpoints(self.dp, self.namespace,
                            reads={"odom": m.Odometry, "arm": m.Bool, "mission": m.Float32MultiArray,
                                   "phase": m.Int32},
                            writes={"thrusters": m.Float32MultiArray, "status": m.DiagnosticArray,
                                    "events": m.String})
        self.warnings = [f"the ROS 2 link is unauthenticated: any participant on DDS domain {domain} can arm and "
                         "switch missions (use a private domain id or DDS Security)"]
        self._layout = m.MultiArrayLayout([m.MultiArrayDimension("thrusters", num_thrusters, num_thrusters)], 0)

    # ------------------------------------------------------------------ in
    def _state(self, msg, t_rx: float) -> StateSample:
        p, q, v, w = (msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear,
                      msg.twist.twist.angular)
        quat = np.array([q.w, q.x, q.y, q.z], dtype=np.float64)
        pos = np.array([p.x, p.y, p.z], dtype=np.float64)
        lin_b = np.array([v.x, v.y, v.z], dtype=np.float64)
        rate = np.array([w.x, w.y, w.z], dtype=np.float64)
        if not (np.isfinite(quat).all() and np.isfinite(pos).all() and np.isfinite(lin_b).all()
                and np.isfinite(rate).all()):
            raise ValueError("non-finite odometry")
        if abs(float(np.linalg.norm(quat)) - 1.0) > 0.05:
            raise ValueError("attitude quaternion not unit")
        lin_w = quat_rotate(quat, lin_b)  # REP 105: the twist is in the child (body) frame
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        t_src = None
        if self.clock_synced and stamp > 0:
            t_src = t_rx - max(time.time() - stamp, 0.0)
        if self.dof == 3:
            tilt = 2.0 * math.asin(min(1.0, math.hypot(quat[1], quat[2]) / float(np.linalg.norm(quat))))
            if abs(pos[2]) > PLANAR_LIMITS["z"] or tilt > PLANAR_LIMITS["tilt"]:
                raise ValueError(f"not planar (z {pos[2]:.2f} m, tilt {tilt:.2f} rad)")
            return StateSample(pos[:2], quat_yaw(quat), lin_w[:2], rate[2:3], stamp, t_rx, t_src)
        return StateSample(pos, quat / np.linalg.norm(quat), lin_w, rate, stamp, t_rx, t_src)

    def poll(self) -> list:
        events = []
        t_rx = time.monotonic()
        for msg in self.io.take("odom"):
            try:
                events.append(self._state(msg, t_rx))
                self.counters["states"] += 1
            except (ValueError, AttributeError) as exc:
                self.count("frames_rejected", str(exc))
        for msg in self.io.take("arm", 8):
            events.append(ArmRequest(bool(msg.data), token=("arm", bool(msg.data))))
        for msg in self.io.take("mission", 8):
            data = list(msg.data)
            if len(data) not in (5, 6) or not all(math.isfinite(x) for x in data):
                self.count("requests_malformed", f"mission: expected 5 or 6 finite numbers, got {data!r}")
                self._event(f"mission request refused: expected [e1..e5] or [e1..e5, task], got {len(data)} numbers")
                continue
            task = None if len(data) == 5 or data[5] < 0 else int(data[5])
            events.append(MissionRequest(tuple(float(x) for x in data[:5]), task, token=("mission", None)))
        for msg in self.io.take("phase", 8):
            events.append(MissionRequest(phase_index=int(msg.data), token=("phase", int(msg.data))))
        return events

    # ------------------------------------------------------------------ out
    def send_command(self, command: np.ndarray) -> None:
        cmd = [float(x) for x in np.asarray(command, dtype=np.float64).reshape(-1)]
        self.io.writers["thrusters"].write(self.m.Float32MultiArray(self._layout, cmd))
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
            self.io = None
        except Exception:  # noqa: BLE001
            pass
