"""ROS 2 message types as Cyclone DDS IDL structs: the wire types a stock ROS 2 node (rmw_cyclonedds or
rmw_fastrtps, both XCDR1 little-endian) publishes and reads. Type names follow ROS 2's DDS mapping
(``pkg::msg::dds_::Name_``); ``tests/test_ros2.py`` checks the bytes against the ``rosbags`` serializer.
"""

import re
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cyclonedds.idl import IdlStruct
from cyclonedds.idl import annotations as annotate
from cyclonedds.idl import types as t

# cyclonedds' ``t.sequence[X]`` and ``t.array[X, N]`` are Annotated[Sequence[X], marker] at run time, which mypy
# cannot read (it takes them for plain classes): the fields below are declared with these names, Sequence[X] to mypy
# (the values they hold), cyclonedds' markers at run time.
if TYPE_CHECKING:
    from collections.abc import Sequence as sequence

    Covariance = sequence[float]
else:
    sequence = t.sequence
    Covariance = t.array[t.float64, 36]  # row-major 6x6


@dataclass
@annotate.final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
@annotate.final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
@annotate.final
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
@annotate.final
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
@annotate.final
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
@annotate.final
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
@annotate.final
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: Covariance = field(default_factory=lambda: [0.0] * 36)


@dataclass
@annotate.final
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
@annotate.final
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: Covariance = field(default_factory=lambda: [0.0] * 36)


@dataclass
@annotate.final
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
@annotate.final
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: t.uint32 = 0
    stride: t.uint32 = 0


@dataclass
@annotate.final
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: t.uint32 = 0


@dataclass
@annotate.final
class Float32MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float32MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: sequence[t.float32] = field(default_factory=list)


@dataclass
@annotate.final
class Bool(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    data: bool = False


@dataclass
@annotate.final
class Int32(IdlStruct, typename="std_msgs::msg::dds_::Int32_"):
    data: t.int32 = 0


@dataclass
@annotate.final
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
@annotate.final
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
@annotate.final
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: t.byte = 0  # 0 OK, 1 WARN, 2 ERROR, 3 STALE
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
@annotate.final
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------- from .msg text
# px4_msgs types are read from their .msg definitions (``links/px4_msgs/``), the text a ROS 2 build of px4_msgs
# compiles: the wire layout follows the data, and tests/links/test_ros2.py serializes the same text with rosbags.
MSG_DIR = Path(__file__).with_name("px4_msgs")
_PRIMITIVES = {"bool": bool, "byte": t.byte, "char": t.uint8, "int8": t.int8, "uint8": t.uint8, "int16": t.int16,
               "uint16": t.uint16, "int32": t.int32, "uint32": t.uint32, "int64": t.int64, "uint64": t.uint64,
               "float32": t.float32, "float64": t.float64, "string": str}
_FIELD = re.compile(r"^(\w+)(?:\[(\d+)\])?\s+(\w+)\s*(=.*)?$")


def _zeros(n: int, zero: float) -> Callable[[], list[float]]:
    """A fixed-size array field's default: a new list of ``n`` zeros each time."""
    return lambda: [zero] * n


def msg_struct(package: str, name: str, text: str) -> Any:
    """An IdlStruct for the ROS 2 message ``package/msg/name`` from its .msg ``text``: primitive fields and
    fixed-size arrays of them (what px4_msgs uses); constants are kept as class attributes. ValueError for anything
    else, naming the line. (Any: a class made at run time, its fields and constants unknown to a type checker.)"""
    fields: list[tuple[str, Any, Any]] = []  # (name, cyclonedds type, dataclass field)
    constants: dict[str, int | str] = {}
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = _FIELD.match(line)
        if m is None or m.group(1) not in _PRIMITIVES:
            raise ValueError(f"{package}/msg/{name}: cannot read {raw.strip()!r} (primitive fields only)")
        kind, size, field_name, const = m.groups()
        if const is not None:
            constants[field_name] = int(const[1:].strip()) if kind != "string" else const[1:].strip()
            continue
        base = _PRIMITIVES[kind]
        if size is not None:
            n = int(size)
            zero = 0.0 if kind.startswith("float") else 0
            array: Any = t.array[base, n]  # type: ignore[misc]  # a cyclonedds marker made at run time
            fields.append((field_name, array, field(default_factory=_zeros(n, zero))))
        else:
            fields.append((field_name, base, field(default="" if base is str else (0.0 if kind.startswith("float")
                                                                                  else 0))))

    def body(ns):
        ns["__annotations__"] = {f: k for f, k, _ in fields}
        ns.update({f: d for f, _, d in fields})
        ns["__module__"] = __name__

    cls = types.new_class(name, (IdlStruct,), {"typename": f"{package}::msg::dds_::{name}_"}, body)
    cls = dataclass(annotate.final(cls))
    for key, value in constants.items():
        setattr(cls, key, value)
    return cls


def px4_msg(name: str) -> Any:
    """px4_msgs/msg/``name`` from ``links/px4_msgs/<name>.msg``."""
    return msg_struct("px4_msgs", name, (MSG_DIR / f"{name}.msg").read_text())


VehicleOdometry = px4_msg("VehicleOdometry")
ActuatorMotors = px4_msg("ActuatorMotors")
