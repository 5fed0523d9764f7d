"""The HIL rig's links: for each flight link (``hypergnc.links.LINKS``) a factory of the connected pair — the
daemon's ``Transport`` and the plant's end — over a real loopback (MAVLink UDP on 127.0.0.1, a python-can virtual
bus). Every plant end implements ``PlantLink``, so the harness has no per-link code.
"""

from __future__ import annotations

import socket
import uuid
from collections.abc import Callable
from typing import Protocol

import numpy as np

from hypergnc.links import LINKS


class PlantLink(Protocol):
    """The robot's end of a link in the harness."""

    def arm(self) -> None: ...  # send an arm command as the ground station would
    def send_plant_state(self, state, quat, corrupt: bool = False) -> None: ...  # (pos, att, vel, rate), quaternion
    def advance(self, now_s: float) -> None: ...  # read what the loop sent; the board's time-to-live runs
    def drain(self) -> None: ...  # link down: whatever was in flight is lost
    def outputs(self) -> np.ndarray: ...  # the thruster outputs the board applies now
    def gone_safe(self) -> bool: ...  # the board has turned its outputs off on its own
    def roundtrip_us(self) -> list[float]: ...  # state sent -> command back, where the link echoes a stamp
    def close(self) -> None: ...


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mavlink_pair(spec, key: bytes | None = None, clock_synced: bool = True):
    from hypergnc.hil.mavlink_plant import MavlinkPlantLink
    from hypergnc.links.mavlink import MavlinkTransport

    port = free_udp_port()
    n = spec.action.num_thrusters
    plant = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", n, key=key)
    transport = MavlinkTransport(f"udpout:127.0.0.1:{port}", spec.dof, n, key=key, clock_synced=clock_synced)
    return transport, plant


def can_pair(spec, key: bytes | None = None, clock_synced: bool = True, interface: str = "virtual",
             channel: str | None = None):
    """Both ends on a fresh in-process virtual bus, or on a SocketCAN interface (``vcan0``: candump can watch; the
    error says how to create one where the kernel has none)."""
    from hypergnc.hil.can_board import CanPlantLink
    from hypergnc.links.can import CanTransport

    channel = channel or f"hgnc-{uuid.uuid4().hex[:8]}"
    plant = CanPlantLink(channel, interface)
    try:
        transport = CanTransport(spec.dof, spec.action.kind == "binary", channel=channel, interface=interface)
    except Exception:
        plant.close()
        raise
    return transport, plant


def ros2_pair(spec, key: bytes | None = None, clock_synced: bool = True):
    """Both ends on a DDS domain of their own (discovery on the loopback interface only)."""
    from hypergnc.hil.ros2_plant import Ros2PlantLink
    from hypergnc.links.ros2 import Ros2Transport

    domain = 100 + uuid.uuid4().int % 100  # a fresh domain: parallel rigs do not hear each other
    namespace = f"hgnc_{uuid.uuid4().hex[:8]}"
    plant = Ros2PlantLink(spec.action.num_thrusters, domain, namespace, key=key)
    transport = Ros2Transport(spec.dof, spec.action.num_thrusters, domain, namespace, clock_synced=clock_synced,
                              localhost=True, key=key)
    return transport, plant


RIG_LINKS: dict[str, Callable] = {"mavlink": mavlink_pair, "can": can_pair, "ros2": ros2_pair}
assert set(RIG_LINKS) == set(LINKS), "every flight link has its rig pair"


def open_pair(name: str, spec, key: bytes | None = None, clock_synced: bool = True):
    """(transport, plant link) of link ``name``, connected to each other."""
    if name not in RIG_LINKS:
        raise ValueError(f"link must be one of {', '.join(RIG_LINKS)}, got {name!r}")
    return RIG_LINKS[name](spec, key, clock_synced)
