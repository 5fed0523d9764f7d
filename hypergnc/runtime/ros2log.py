"""The flight log's ROS 2 message types (tier 0): ``.msg`` definitions as data, and CDR written and read from them.

ROS 2 bags in MCAP store each message as CDR (little-endian XCDR1, the 4-byte encapsulation header ``00 01 00 00``)
and each schema as ``ros2msg`` text: the type's own definition, then every type it uses after a line of 80 ``=``
and ``MSG: pkg/msg/Name``. That is what ``rosbags`` (and so ``ros2 bag``) and Foxglove read. The serializer here
needs no ROS install and no package beyond numpy: the flight computer writes the log with only the ``mcap``
package. ``tests/runtime/test_flightlog.py`` checks its bytes against the ``rosbags`` serializer, message by message.

Standard types are copied from their ROS 2 packages (Humble to Jazzy define them alike) and written out as rosbag2
writes them (full type names, no default values): the test checks each text equals the one rosbags generates from
its own copy of ROS 2's definitions. ``hypergnc_msgs`` holds the two records with no standard type (the daemon's
cycle and its loop timing).
"""

from __future__ import annotations

import re
import struct

from hypergnc.errors import UserError

DEFINITIONS: dict[str, str] = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/msg/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "geometry_msgs/msg/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/msg/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    "geometry_msgs/msg/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
    "geometry_msgs/msg/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    "geometry_msgs/msg/Transform": "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    "geometry_msgs/msg/TransformStamped": ("std_msgs/Header header\nstring child_frame_id\n"
                                             "geometry_msgs/Transform transform\n"),
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "nav_msgs/msg/Odometry": ("std_msgs/Header header\nstring child_frame_id\n"
                              "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"),
    "std_msgs/msg/MultiArrayDimension": "string label\nuint32 size\nuint32 stride\n",
    "std_msgs/msg/MultiArrayLayout": "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n",
    "std_msgs/msg/Float32MultiArray": "std_msgs/MultiArrayLayout layout\nfloat32[] data\n",
    "rcl_interfaces/msg/Log": ("byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\n"
                               "builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\n"
                               "string function\nuint32 line\n"),
    "hypergnc_msgs/msg/Cycle": (
        "# One flight-daemon cycle: what it flew and why. The log time is the wall clock; this is the daemon's\n"
        "# monotonic clock, which the cycle's deadlines and state ages are measured on.\n"
        "int64 t_monotonic_ns\n"
        "float64 mission_time_s\n"
        "uint8 dims  # 2: planar robot (x, y, yaw), 3: 6-DOF\n"
        "int32 phase  # mission phase, from 0\n"
        "string task\n"
        "bool armed\n"
        "bool fresh  # flown on a fresh, accepted state\n"
        "string safe  # empty: flying; else why all thrusters are off\n"
        "float64 latency_us  # state arrival to command sent; NaN: no command this cycle\n"
        "float64[] embedding\n"
        "float64[] goal  # the goal position flown now; empty: none\n"
        "float64[] obstacles  # dims + 1 numbers each: centre, radius [m]\n"),
    "hypergnc_msgs/msg/Timing": ("int64 t_monotonic_ns\nfloat64 mission_time_s\n"
                                 "float64 lateness_us  # the cycle's start after its deadline\n"
                                 "float64 work_us  # the cycle's work time\n"),
}

SEPARATOR = "=" * 80
_PRIMITIVES = {"bool": "?", "byte": "B", "char": "B", "uint8": "B", "int8": "b", "uint16": "H", "int16": "h",
               "uint32": "I", "int32": "i", "uint64": "Q", "int64": "q", "float32": "f", "float64": "d"}
_FIELD = re.compile(r"^([A-Za-z0-9_/]+)(\[(\d*)\])?\s+([a-z][a-z0-9_]*)(\s+.*)?$")


class CdrError(UserError, ValueError):
    pass


def _fields(name: str) -> list[tuple[str, int | None, str]]:
    """(type, array length (-1 unbounded, None scalar), field name) of a type, constants left out."""
    out = []
    pkg = name.split("/")[0]
    for line in DEFINITIONS[name].splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line.split(maxsplit=1)[-1].split()[0]:
            continue  # blank, or a constant (``byte INFO=20``)
        m = _FIELD.match(line)
        if m is None:
            raise CdrError(f"{name}: cannot parse {line!r}")
        typ, arr, n, field = m.group(1), m.group(2), m.group(3), m.group(4)
        if typ not in _PRIMITIVES and typ != "string":
            parts = typ.split("/")
            typ = f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else f"{pkg}/msg/{parts[0]}"
            if typ not in DEFINITIONS:
                raise CdrError(f"{name}: unknown type {typ}")
        out.append((typ, None if arr is None else (int(n) if n else -1), field))
    return out


_FIELDS: dict[str, list[tuple[str, int | None, str]]] = {}


def fields(name: str) -> list[tuple[str, int | None, str]]:
    if name not in _FIELDS:
        if name not in DEFINITIONS:
            raise CdrError(f"unknown message type {name}")
        _FIELDS[name] = _fields(name)
    return _FIELDS[name]


def schema_text(name: str) -> str:
    """The ``ros2msg`` schema of a type as MCAP stores it: its definition, then each type it uses, once."""
    seen: list[str] = []

    def walk(n: str) -> None:
        for typ, _, _ in fields(n):
            if typ in DEFINITIONS and typ not in seen:
                seen.append(typ)
                walk(typ)

    walk(name)
    parts = [DEFINITIONS[name]]
    for dep in seen:
        pkg, _, short = dep.split("/")
        parts.append(f"{SEPARATOR}\nMSG: {pkg}/{short}\n{DEFINITIONS[dep]}")
    return "".join(parts)


_SIZE = {t: struct.calcsize(f) for t, f in _PRIMITIVES.items()}
_PACK = {t: struct.Struct("<" + f).pack for t, f in _PRIMITIVES.items()}
_FLAT: dict[str, tuple | None] = {}


def _flat(name: str):
    """(packer, alignment, field names) of a type made only of same-size scalar primitives (Point, Quaternion,
    Time): one struct call writes it. None for any other type."""
    if name not in _FLAT:
        fs = fields(name)
        sizes = {_SIZE.get(typ) for typ, n, _ in fs}
        ok = all(typ in _PRIMITIVES and n is None for typ, n, _ in fs) and len(sizes) == 1
        _FLAT[name] = (struct.Struct("<" + "".join(_PRIMITIVES[t] for t, _, _ in fs)).pack, sizes.pop(),
                       [f for _, _, f in fs]) if ok else None
    return _FLAT[name]


class _Writer:
    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")  # CDR_LE

    def align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf.extend(b"\x00" * pad)

    def prim(self, typ: str, v) -> None:
        self.align(_SIZE[typ])
        self.buf.extend(_PACK[typ](v))

    def prims(self, typ: str, vs) -> None:
        if vs:
            self.align(_SIZE[typ])
            self.buf.extend(struct.pack(f"<{len(vs)}{_PRIMITIVES[typ]}", *vs))

    def string(self, s: str) -> None:
        b = s.encode()
        if b"\x00" in b:
            raise CdrError("a CDR string cannot hold a NUL character")
        self.prim("uint32", len(b) + 1)
        self.buf.extend(b + b"\x00")


def _write(w: _Writer, name: str, msg: dict) -> None:
    flat = _flat(name)
    if flat is not None:
        pack, size, names = flat
        w.align(size)
        w.buf.extend(pack(*[msg.get(f) or 0 for f in names]))
        return
    for typ, n, field in fields(name):
        v = msg.get(field)
        if n is None:
            if typ == "string":
                w.string("" if v is None else str(v))
            elif typ in _PRIMITIVES:
                w.prim(typ, 0 if v is None else v)
            else:
                _write(w, typ, v or {})
            continue
        v = [] if v is None else list(v)
        if n == -1:
            w.prim("uint32", len(v))
        elif len(v) != n:
            raise CdrError(f"{name}.{field}: {n} values, got {len(v)}")
        if typ in _PRIMITIVES:
            w.prims(typ, v)
        else:
            for item in v:
                if typ == "string":
                    w.string(item)
                else:
                    _write(w, typ, item)


def serialize(name: str, msg: dict) -> bytes:
    """CDR bytes of ``msg`` (a dict of fields, nested dicts for nested types; missing fields are zero)."""
    w = _Writer()
    try:
        _write(w, name, msg)
    except struct.error as exc:
        raise CdrError(f"{name}: {exc}") from None
    return bytes(w.buf)


class _Reader:
    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[:2] != b"\x00\x01":
            raise CdrError("not little-endian CDR (encapsulation header 00 01)")
        self.data = memoryview(data)
        self.pos = 4

    def align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def prims(self, typ: str, count: int | None):
        fmt = _PRIMITIVES[typ]
        size = struct.calcsize(fmt)
        k = 1 if count is None else count
        if k:
            self.align(size)
        end = self.pos + size * k
        if end > len(self.data):
            raise CdrError("message cut short")
        vals = struct.unpack_from(f"<{k}{fmt}", self.data, self.pos)
        self.pos = end
        return vals[0] if count is None else list(vals)

    def string(self) -> str:
        n = self.prims("uint32", None)
        end = self.pos + n
        if n < 1 or end > len(self.data) or self.data[end - 1] != 0:
            raise CdrError("bad CDR string")
        s = bytes(self.data[self.pos:end - 1]).decode()
        self.pos = end
        return s


def _read(r: _Reader, name: str) -> dict:
    out = {}
    for typ, n, field in fields(name):
        if n is None:
            out[field] = r.string() if typ == "string" else (
                r.prims(typ, None) if typ in _PRIMITIVES else _read(r, typ))
            continue
        count = r.prims("uint32", None) if n == -1 else n
        if count > len(r.data):
            raise CdrError(f"{name}.{field}: {count} elements in a {len(r.data)}-byte message")
        if typ in _PRIMITIVES:
            out[field] = r.prims(typ, count)
        elif typ == "string":
            out[field] = [r.string() for _ in range(count)]
        else:
            out[field] = [_read(r, typ) for _ in range(count)]
    return out


def deserialize(name: str, data: bytes) -> dict:
    """The fields of a CDR message of type ``name`` (nested types as dicts); a short or malformed one is an error."""
    try:
        return _read(_Reader(data), name)
    except (struct.error, UnicodeDecodeError) as exc:
        raise CdrError(f"{name}: {exc}") from None
