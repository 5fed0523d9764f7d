"""Flight links (tier 0, no torch): the control loop's end of each transport, behind ``runtime.transport.Transport``.

``LINKS`` is the one list of them, and everything that builds a link reads it: ``hypergnc run`` (one option per
link, ``LinkInfo.option``, and the link's own ``open_transport``), ``hypergnc hil --link`` and ``bench link`` (the
choices), and the HIL rig (``hypergnc.hil.rig.open_pair``: the connected pair ``LinkInfo.rig`` names). A new link is
one module here (a ``Transport`` and its opener), its plant end for the rig, and its line in ``LINKS``.

Every link hands the daemon one full odometry record; its projection onto the robot is ``runtime.odometry``'s.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path

from hypergnc.errors import UserError


class LinkConfigError(UserError, ValueError):
    """What the operator gave a link cannot be used: a key file, a URL or peer, a replay-state or counter file, an
    option the link does not take. The message names it."""


class LinkUnavailable(UserError, RuntimeError):
    """A link cannot be opened here: its package is not installed, or the bus, socket or DDS domain refuses."""


@dataclass(frozen=True)
class LinkInfo:
    name: str
    module: str  # the link's module
    transport: str  # its Transport class
    summary: str
    option: str  # the `hypergnc run` option that flies over it: "--mavlink URL" takes a value, "--ros2" is a flag
    help: str  # that option's help
    rig: str  # "module:function" of the HIL rig's connected pair: (spec, key, clock_synced, **options) -> both ends
    opener: str = "open_transport"  # in ``module``: (spec, the option's value, the run options) -> Transport
    requires: tuple[str, ...] = ()  # modules it needs (named in the CLI's extras table)

    @property
    def flag(self) -> str:
        return self.option.split()[0]

    @property
    def metavar(self) -> str | None:
        """The option's value name, None for a flag."""
        parts = self.option.split()
        return parts[1] if len(parts) > 1 else None

    def open(self, spec, target, options: dict):
        """The daemon's end, from ``hypergnc run``'s value for ``option`` and its other options (a dict:
        key_file, sign_state, system_id, component_id, ground_systems, signing_state, new_key, peer, domain,
        namespace, can_interface)."""
        return getattr(importlib.import_module(self.module), self.opener)(spec, target, options)


LINKS: dict[str, LinkInfo] = {
    "mavlink": LinkInfo(
        "mavlink", "hypergnc.links.mavlink", "MavlinkTransport",
        "MAVLink 2 (ODOMETRY / ATT_POS_MOCAP in, SET_ACTUATOR_CONTROL_TARGET out, signing)",
        "--mavlink URL",
        "MAVLink link, pymavlink syntax: udpin:0.0.0.0:14550, udpout:HOST:PORT, /dev/ttyACM0,57600 ...",
        "hypergnc.hil.rig:mavlink_pair", requires=("pymavlink",)),
    "can": LinkInfo(
        "can", "hypergnc.links.can", "CanTransport",
        "CAN (hypergnc DBC: state frames in, CRC-sealed thruster frames out, SecOC-style commands)",
        "--can CHANNEL", "CAN channel (can0; a name on the virtual bus).", "hypergnc.hil.rig:can_pair",
        requires=("can", "cantools")),
    "ros2": LinkInfo(
        "ros2", "hypergnc.links.ros2", "Ros2Transport",
        "ROS 2 over DDS (nav_msgs/Odometry in, std_msgs/Float32MultiArray thrusters out, diagnostics)",
        "--ros2", "ROS 2 link over DDS: nav_msgs/Odometry on /NS/odom in, std_msgs/Float32MultiArray on "
                  "/NS/thrusters out, /NS/arm, /NS/mission, /NS/phase, /NS/status (docs: hypergnc.links.ros2).",
        "hypergnc.hil.rig:ros2_pair", requires=("cyclonedds",)),
    "px4": LinkInfo(
        "px4", "hypergnc.links.ros2", "Ros2Transport",
        "ROS 2 over DDS speaking px4_msgs (VehicleOdometry in, ActuatorMotors out; NED/FRD, µs)",
        "--px4", "The ROS 2 link speaking px4_msgs to PX4's uXRCE-DDS bridge: VehicleOdometry on "
                 "/fmu/out/vehicle_odometry in, ActuatorMotors on /fmu/in/actuator_motors out; commands and status "
                 "on /NS/ as --ros2 (docs: docs/links.md).",
        "hypergnc.hil.rig:px4_pair", opener="open_px4", requires=("cyclonedds",)),
}


class Challenge:
    """The loop as freshness master (CAN, ROS 2 with a key): a random nonce, new every ``period_s``.

    An authenticator is judged by when it **arrived** (the bus or DDS reception time), not by when the loop got to
    it. An ARM or mission command is good under the current or the previous nonce while that nonce was younger than
    ``2 * period_s`` at the command's arrival, so a captured one never acts later than that after it was made, nor
    after a restart (the nonces are random per run), even when the loop stalled and did not rotate. A stop is good
    under any nonce of the last few (``history``), however old: a DISARM the operator sent during a loop stall acts
    when the loop resumes (it used to be dropped as expired), and a replayed stop is only a stop."""

    def __init__(self, nbytes: int, period_s: float = 0.5, resend_s: float = 0.1) -> None:
        import collections
        import os
        import time

        self._urandom, self.nbytes = os.urandom, nbytes
        self.period_s, self.resend_s = period_s, resend_s
        self.nonce, self.t = os.urandom(nbytes), time.monotonic()
        self.history: collections.deque = collections.deque(maxlen=8)  # (nonce, issued, superseded), oldest first
        self.sent_t = -1e18

    def tick(self, now: float) -> bool:
        """Rotate when due; True when the current nonce should be (re)sent now."""
        if now - self.t >= self.period_s:
            self.history.append((self.nonce, self.t, now))
            self.nonce, self.t = self._urandom(self.nbytes), now
            self.sent_t = -1e18
        if now - self.sent_t >= self.resend_s:
            self.sent_t = now
            return True
        return False

    def next_send_in(self, now: float) -> float:
        return max(0.0, self.resend_s - (now - self.sent_t))

    def valid(self, arrived: float, stop: bool = False) -> list[bytes]:
        """The nonces an authenticator that arrived at ``arrived`` (time.monotonic()) may be under, newest first:
        for a stop, the current one and every one in ``history``."""
        if stop:
            return [self.nonce] + [n for n, _, _ in reversed(self.history)]
        recent = [(self.nonce, self.t)] + [(n, t) for n, t, _ in reversed(self.history)][:1]
        return [n for n, t in recent if arrived - t < 2 * self.period_s]


def read_key(path: str | Path) -> bytes:
    """A signing key file: 32 raw bytes, or 64 hex characters (whitespace ignored)."""
    from hypergnc.bundle import read_bounded

    path = Path(path)
    if not path.exists():
        raise LinkConfigError(f"signing key file {path} does not exist")
    data = read_bounded(path, 4096, "signing key file", LinkConfigError)
    if len(data) == 32:
        return data
    text = data.decode(errors="replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise LinkConfigError(f"{path}: a signing key is 32 bytes (raw) or 64 hex characters, got {len(data)} bytes")
    return key
