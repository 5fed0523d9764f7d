"""Flight links (tier 0, no torch): the control loop's end of each transport, behind ``runtime.transport.Transport``.

``LINKS`` names them (module and Transport class of each); the CLI's link choices and the HIL harness's rig pairs
(``hypergnc.hil.rig``) come from it. A new link is one module here (a ``Transport`` subclass) plus its line in
``LINKS`` and its rig pair.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class LinkInfo:
    name: str
    module: str
    transport: str
    summary: str


LINKS: dict[str, LinkInfo] = {
    "mavlink": LinkInfo("mavlink", "hypergnc.links.mavlink", "MavlinkTransport",
                        "MAVLink 2 (ODOMETRY / ATT_POS_MOCAP in, SET_ACTUATOR_CONTROL_TARGET out, signing)"),
    "can": LinkInfo("can", "hypergnc.links.can", "CanTransport",
                    "CAN (hypergnc DBC: state frames in, CRC-sealed thruster frames out, SecOC-style commands)"),
    "ros2": LinkInfo("ros2", "hypergnc.links.ros2", "Ros2Transport",
                     "ROS 2 over DDS (nav_msgs/Odometry in, std_msgs/Float32MultiArray thrusters out, diagnostics)"),
}


class Challenge:
    """The loop as freshness master (CAN, ROS 2 with a key): a random nonce, new every ``period_s``. An authenticator
    is good under the current or the previous nonce while that nonce is younger than ``2 * period_s``, whether or not
    the loop was polling: a captured command never acts later than that after it was made, nor after a restart."""

    def __init__(self, nbytes: int, period_s: float = 0.5, resend_s: float = 0.1) -> None:
        import os
        import time

        self._urandom, self.nbytes = os.urandom, nbytes
        self.period_s, self.resend_s = period_s, resend_s
        self.nonce, self.prev = os.urandom(nbytes), b""
        self.t = self.prev_t = time.monotonic()
        self.sent_t = -1e18

    def tick(self, now: float) -> bool:
        """Rotate when due; True when the current nonce should be (re)sent now."""
        if now - self.t >= self.period_s:
            self.prev, self.prev_t = self.nonce, self.t
            self.nonce, self.t = self._urandom(self.nbytes), now
            self.sent_t = -1e18
        if now - self.sent_t >= self.resend_s:
            self.sent_t = now
            return True
        return False

    def next_send_in(self, now: float) -> float:
        return max(0.0, self.resend_s - (now - self.sent_t))

    def valid(self, now: float) -> list[bytes]:
        return [n for n, t in ((self.nonce, self.t), (self.prev, self.prev_t)) if n and now - t < 2 * self.period_s]


def read_key(path: str | Path) -> bytes:
    """A signing key file: 32 raw bytes, or 64 hex characters (whitespace ignored)."""
    from hypergnc.bundle import read_bounded

    path = Path(path)
    if not path.exists():
        raise ValueError(f"signing key file {path} does not exist")
    data = read_bounded(path, 4096, "signing key file")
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
