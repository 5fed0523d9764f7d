"""The daemon's one small transport interface: events in (state, arm, mission), thruster commands out (numpy only).

A link (``hypergnc.links.mavlink``, ``hypergnc.links.can``, or ``LoopbackTransport`` in-process) implements ``poll``
(every event received since the last call, never blocking, never raising on a bad frame: it counts it) and
``send_command``; ``send_status``, ``reply`` and ``wait`` are optional.

Two rules every link shares, so that no link re-derives them: a state's age is from when it *arrived*
(``arrival_monotonic``: the kernel's or bus's receive time, the DDS reception time, put on ``time.monotonic()``),
and a state whose source stamp is not newer than the newest accepted is dropped (``StampOrder``).
"""

from __future__ import annotations

import collections
import math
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
    refused: str = ""  # an ARM the link authenticated but must not act on (its replay state could not be saved)


@dataclass
class MissionRequest:
    embedding: tuple[float, ...] | None = None
    task_index: int | None = None  # index in spec.tasks (None: keep the current task)
    phase_index: int | None = None  # jump to a mission phase instead
    token: object = None


def arrival_monotonic(t_wall: float | None) -> float:
    """A wall-clock arrival stamp (SO_TIMESTAMPNS, SocketCAN's receive time, DDS reception) on the daemon's
    ``time.monotonic()`` clock: now minus the age since arrival. None, or a stamp in the future (the wall clock was
    stepped), counts as now: never fresher than the read."""
    now = time.monotonic()
    if t_wall is None or not math.isfinite(t_wall):
        return now
    return now - max(0.0, time.time() - t_wall)


class StampOrder:
    """Out-of-order states are old: one rule for every link.

    A stamp not newer than the newest accepted is dropped, unless no state was accepted for ``resync_s`` (a
    forged future stamp holds the real stream out for that long at most) or the stamp jumped back by more than
    ``restart_jump`` (a restarted source). The newest accepted stamp itself never resyncs: it is the same sample
    again (a source whose stamp froze, a duplicate or a replay), and it was flown every ``resync_s`` as fresh.
    ``modulo``: a wrapping sequence number (CAN's 8-bit seq), newer when 1 .. modulo/2 - 1 ahead.
    """

    def __init__(self, resync_s: float = 1.0, restart_jump: float | None = None, modulo: int | None = None) -> None:
        self.resync_s = resync_s
        self.restart_jump = restart_jump
        self.modulo = modulo
        self.last = None
        self.last_rx = -1e18

    def newer(self, stamp, t_rx: float) -> bool:
        """True (and remembered) if the state stamped ``stamp`` that arrived at ``t_rx`` may be flown."""
        last = self.last
        if last is not None and (t_rx - self.last_rx < self.resync_s or (stamp == last and not self.modulo)):
            if self.modulo:
                ahead = (stamp - last) % self.modulo
                if ahead == 0 or ahead >= self.modulo // 2:
                    return False
            elif stamp <= last and (self.restart_jump is None or last - stamp < self.restart_jump):
                return False
        self.last, self.last_rx = stamp, t_rx
        return True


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

    def wait(self, timeout: float, stop: threading.Event) -> bool:
        """Idle until ``timeout`` [s] passes or ``stop`` is set, keeping the receive path drained meanwhile (a
        flood must not fill the socket's buffer between two polls and push the operator's stop out). True as soon
        as a command (arm, disarm, mission) is waiting for ``poll``: the daemon acts on it at once."""
        stop.wait(timeout)
        return False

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
