"""The HIL rig's links: for each flight link a factory of the connected pair — the daemon's ``Transport`` and the
plant's end — over a real loopback (MAVLink UDP on 127.0.0.1, a python-can virtual bus, DDS on the loopback), named
by the link's ``LinkInfo.rig`` in ``hypergnc.links.LINKS`` (``open_pair`` reads nothing else). Every plant end
implements ``PlantLink``, so the harness has no per-link code.
"""

from __future__ import annotations

import importlib
import socket
import uuid
from typing import Protocol

import numpy as np

from hypergnc.links import LINKS


class PlantLink(Protocol):
    """The robot's end of a link in the harness."""

    def arm(self) -> None: ...  # send an arm command as the ground station would
    # (pos, att, vel, rate), quaternion; ``t_measured``: when the plant measured it (time.monotonic(); None: now),
    # the source stamp of a link that carries one (MAVLink time_usec, ROS 2 header stamp, PX4 timestamp_sample)
    def send_plant_state(self, state, quat, corrupt: bool = False, t_measured: float | None = None) -> None: ...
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


def mavlink_pair(spec, key: bytes | None = None, clock_synced: bool = True, ned: bool = False):
    """``ned``: the plant sends its odometry as PX4 does, MAV_FRAME_LOCAL_NED with a body-FRD velocity."""
    from hypergnc.hil.mavlink_plant import MavlinkPlantLink
    from hypergnc.links.mavlink import MavlinkTransport

    port = free_udp_port()
    n = spec.action.num_thrusters
    plant = MavlinkPlantLink(f"udpin:127.0.0.1:{port}", n, key=key, ned=ned)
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


def ros2_pair(spec, key: bytes | None = None, clock_synced: bool = True, px4: bool = False):
    """Both ends on a DDS domain of their own (discovery on the loopback interface only); ``px4``: speaking
    px4_msgs, the plant in PX4's place (VehicleOdometry out, ActuatorMotors in)."""
    from hypergnc.hil.ros2_plant import Ros2PlantLink
    from hypergnc.links.ros2 import Ros2Transport

    domain = 100 + uuid.uuid4().int % 100  # a fresh domain: parallel rigs do not hear each other
    namespace = f"hgnc_{uuid.uuid4().hex[:8]}"
    px4_namespace = f"px4_{uuid.uuid4().hex[:8]}" if px4 else ""
    plant = Ros2PlantLink(spec.action.num_thrusters, domain, namespace, key=key, px4=px4, px4_namespace=px4_namespace)
    transport = Ros2Transport(spec.dof, spec.action.num_thrusters, domain, namespace, clock_synced=clock_synced,
                              localhost=True, key=key, px4=px4, px4_namespace=px4_namespace)
    return transport, plant


def px4_pair(spec, key: bytes | None = None, clock_synced: bool = True):
    return ros2_pair(spec, key, clock_synced, px4=True)


def open_pair(name: str, spec, key: bytes | None = None, clock_synced: bool = True, **options):
    """(transport, plant link) of link ``name``, connected to each other: the pair its ``LinkInfo.rig`` names, with
    ``options`` for it (``ned=True`` for MAVLink, ``interface`` / ``channel`` for CAN)."""
    if name not in LINKS:
        raise ValueError(f"link must be one of {', '.join(LINKS)}, got {name!r}")
    module, _, function = LINKS[name].rig.partition(":")
    return getattr(importlib.import_module(module), function)(spec, key, clock_synced, **options)
