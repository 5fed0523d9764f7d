"""The daemon's one small transport interface: events in (state, arm, mission), thruster commands out (numpy only).

A link (``hypergnc.links.mavlink``, ``hypergnc.links.can``, or ``LoopbackTransport`` in-process) implements ``poll``
(every event received since the last call, never blocking, never raising on a bad frame: it counts it) and
``send_command``; ``send_status`` and ``reply`` are optional.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass

import numpy as np


@dataclass
class StateSample:
    pos_w: np.ndarray
    att: np.ndarray | float  # quaternion w, x, y, z (6-DOF) or yaw [rad] (3-DOF)
    lin_vel_w: np.ndarray
    ang_vel_b: np.ndarray
    stamp: float = 0.0  # the source's own time stamp or sequence number
    t_rx: float = 0.0  # time.monotonic() when it arrived
    t_src: float | None = None  # when it was measured, on the daemon's clock (only with a synchronized source)


@dataclass
class ArmRequest:
    arm: bool
    token: object = None  # passed back to Transport.reply


@dataclass
class MissionRequest:
    embedding: tuple[float, ...] | None = None
    task_index: int | None = None  # index in spec.tasks (None: keep the current task)
    phase_index: int | None = None  # jump to a mission phase instead
    token: object = None


class Transport:
    name = "transport"

    def __init__(self) -> None:
        self.counters: collections.Counter = collections.Counter()
        self.last_error: str = ""

    def count(self, what: str, detail: str = "") -> None:
        self.counters[what] += 1
        if detail:
            self.last_error = detail

    def poll(self) -> list:  # pragma: no cover - interface
        raise NotImplementedError

    def send_command(self, command: np.ndarray) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def set_stamp(self, stamp) -> None:
        """The source stamp of the state the next command is computed from (MAVLink echoes it); optional."""

    def send_status(self, status: dict) -> None:
        """Heartbeat and telemetry (MAVLink: HEARTBEAT, ACTUATOR_OUTPUT_STATUS); optional."""

    def reply(self, token, accepted: bool, reason: str = "") -> None:
        """Answer a request (MAVLink: COMMAND_ACK and a STATUSTEXT with the reason); optional."""

    def text(self, message: str, severity: int = 6) -> None:
        """A line for the ground (MAVLink STATUSTEXT); optional."""

    def close(self) -> None:
        pass


class LoopbackTransport(Transport):
    """In-process link for tests and the harness: ``push`` events in, ``sent`` holds (time, command) out."""

    name = "loopback"

    def __init__(self) -> None:
        super().__init__()
        self._lock = threading.Lock()
        self._events: list = []
        self.sent: list[tuple[float, np.ndarray]] = []
        self.replies: list[tuple[object, bool, str]] = []
        self.statuses: list[dict] = []

    def push(self, event) -> None:
        if isinstance(event, StateSample) and not event.t_rx:
            event.t_rx = time.monotonic()
        with self._lock:
            self._events.append(event)

    def poll(self) -> list:
        with self._lock:
            events, self._events = self._events, []
        return events

    def send_command(self, command: np.ndarray) -> None:
        with self._lock:
            self.sent.append((time.monotonic(), np.array(command, dtype=np.float64)))

    def send_status(self, status: dict) -> None:
        self.statuses.append(status)

    def reply(self, token, accepted: bool, reason: str = "") -> None:
        self.replies.append((token, accepted, reason))
