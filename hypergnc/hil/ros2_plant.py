"""The robot's end of the ROS 2 link in the HIL harness: nav_msgs/Odometry out, the thruster topic in (with ``px4``:
in PX4's place, px4_msgs/VehicleOdometry out and ActuatorMotors in); like the other boards it turns every output off
when no command arrives for ``ttl_s``."""

from __future__ import annotations

import time

import numpy as np

from hypergnc.links.ros2 import Endpoints, command_text, decode_challenge, participant, px4_topics, stamp_of
from hypergnc.rotation import quat_rotate_inverse
from hypergnc.runtime.odometry import to_ned


class Ros2PlantLink:
    def __init__(self, num_thrusters: int, domain: int = 0, namespace: str = "hypergnc", ttl_s: float = 0.5,
                 localhost: bool = True, key: bytes | None = None, px4: bool = False, px4_namespace: str = "") -> None:
        from hypergnc.links import ros2_msgs as m

        self.m = m
        self.px4 = px4
        self.n = num_thrusters
        self.ttl_s = ttl_s
        self.key = key
        self.counter = 0
        self.nonce: bytes | None = None
        self.dp = participant(domain, localhost)
        self.io = Endpoints(self.dp, namespace.strip("/") or "hypergnc",
                            reads={"thrusters": m.ActuatorMotors if px4 else m.Float32MultiArray,
                                   "status": m.DiagnosticArray, "events": m.String, "challenge": m.String},
                            writes={"odom": m.VehicleOdometry if px4 else m.Odometry, "arm": m.Bool,
                                    "mission": m.Float32MultiArray, "phase": m.Int32, "command": m.String},
                            topics=px4_topics(px4_namespace) if px4 else None)
        self._outputs = np.zeros(num_thrusters)
        self._last_cmd_t: float | None = None
        self.ttl_expired = True
        self.commands_rx = 0
        self.texts: list[str] = []
        self.statuses: list = []

    def send_odometry(self, pos, quat, lin_vel_w, ang_vel_b, t_wall: float | None = None) -> None:
        m = self.m
        pos = list(pos) + [0.0] * (3 - len(pos))
        q = np.asarray(quat, dtype=np.float64)
        v_w = np.array(list(lin_vel_w) + [0.0] * (3 - len(lin_vel_w)))
        rate = [0.0, 0.0, float(ang_vel_b[0])] if len(ang_vel_b) == 1 else [float(x) for x in ang_vel_b]
        if self.px4:
            self.send_vehicle_odometry(*to_ned(pos, q, v_w, rate), t_wall=t_wall)
            return
        v_b = quat_rotate_inverse(q, v_w)  # REP 105: the twist is in the body (child) frame
        msg = m.Odometry(m.Header(stamp_of(time.time() if t_wall is None else t_wall), "world"), "base_link",
                         m.PoseWithCovariance(m.Pose(m.Point(*map(float, pos)),
                                                     m.Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]),
                                                                  w=float(q[0])))),
                         m.TwistWithCovariance(m.Twist(m.Vector3(*map(float, v_b)), m.Vector3(*rate))))
        self.io.writers["odom"].write(msg)

    def send_vehicle_odometry(self, pos_ned, q_ned, vel_ned, rate_frd, t_wall: float | None = None,
                              publish_delay_s: float = 0.0, **fields) -> None:
        """px4_msgs/VehicleOdometry as PX4 publishes it: NED pose, NED velocity, FRD rates, µs timestamps on the wall
        clock (a time-synchronized client); ``fields`` override any field (malformed samples in tests)."""
        m = self.m.VehicleOdometry
        sample_us = int((time.time() if t_wall is None else t_wall) * 1e6)
        values = dict(timestamp=sample_us + int(publish_delay_s * 1e6), timestamp_sample=sample_us,
                      pose_frame=m.POSE_FRAME_NED, position=[float(x) for x in pos_ned],
                      q=[float(x) for x in q_ned], velocity_frame=m.VELOCITY_FRAME_NED,
                      velocity=[float(x) for x in vel_ned], angular_velocity=[float(x) for x in rate_frd])
        values.update(fields)
        self.io.writers["odom"].write(m(**values))

    def poll(self, now_s: float) -> None:
        for msg in self.io.take("thrusters"):
            c = np.asarray(list(msg.control if self.px4 else msg.data)[: self.n], dtype=np.float64)
            if c.shape == (self.n,) and np.isfinite(c).all():
                self._outputs = np.clip(c, 0.0, 1.0)
                self._last_cmd_t = now_s
                self.ttl_expired = False
                self.commands_rx += 1
        self.texts += [msg.data for msg in self.io.take("events")]
        for msg in self.io.take("challenge") if self.key is not None else ():
            try:
                self.nonce = decode_challenge(self.key, msg.data)
            except ValueError:
                pass  # a forged challenge: ignored
        self.statuses += self.io.take("status")
        if self._last_cmd_t is not None and now_s - self._last_cmd_t > self.ttl_s and not self.ttl_expired:
            self.ttl_expired = True
            self._outputs = np.zeros(self.n)

    def outputs(self) -> np.ndarray:
        return self._outputs.copy()

    def close(self) -> None:
        self.io = None
        self.dp = None

    # ------------------------------------------------------------ PlantLink (hypergnc.hil.rig)
    def command(self, command: str, *args) -> str | None:
        """An authenticated command (with a key: under the newest challenge heard; None before one was)."""
        if self.nonce is None:
            return None
        self.counter += 1
        text = command_text(self.key, self.counter, self.nonce, command, *args)
        self.io.writers["command"].write(self.m.String(text))
        return text

    def arm(self) -> None:
        if self.key is not None:
            self.poll(time.monotonic())
            self.command("arm")
            return
        self.io.writers["arm"].write(self.m.Bool(True))

    def send_plant_state(self, state, quat, corrupt: bool = False, t_measured: float | None = None) -> None:
        pos, _, vel, rate = state
        if corrupt:  # a damaged sample: a NaN position, which the daemon's end refuses
            pos = np.full(len(pos), np.nan)
        t_wall = None if t_measured is None else time.time() - (time.monotonic() - t_measured)
        self.send_odometry(pos, quat, vel, rate, t_wall=t_wall)

    def advance(self, now_s: float) -> None:
        self.poll(now_s)

    def drain(self) -> None:
        self.io.take("thrusters", 1000)

    def gone_safe(self) -> bool:
        return self.ttl_expired

    def roundtrip_us(self) -> list[float]:
        return []
