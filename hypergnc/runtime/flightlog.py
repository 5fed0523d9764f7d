"""Flight logs (tier 0): one record per daemon cycle, and the daemon's events, to CSV or MCAP.

``--log FILE.mcap`` writes a ROS 2 bag in MCAP (profile ``ros2``: CDR messages, ``ros2msg`` schemas, see
``ros2log.py``), which ``rosbags`` and so ``ros2 bag`` (play, convert), Foxglove (3D, Plot and Log panels) and
PlotJuggler open:

=====================  ===========================================  ================================================
``/hypergnc/state``    ``nav_msgs/msg/Odometry``                    the state the cycle flew (or the last one
                                                                    received): pose in ``world``, twist in the body
                                                                    frame ``base_link`` (REP 105, as the ROS 2 link);
                                                                    a planar robot at z = 0, yaw about z
``/tf``                ``tf2_msgs/msg/TFMessage``                   ``world`` to ``base_link``, the same pose (the
                                                                    3D panel's frame tree)
``/hypergnc/command``  ``std_msgs/msg/Float32MultiArray``           the thruster command sent (all zero when safe)
``/hypergnc/goal``     ``geometry_msgs/msg/PoseStamped``            the goal flown now, with its attitude if it has one
``/hypergnc/cycle``    ``hypergnc_msgs/msg/Cycle``                  monotonic stamp [ns], mission time, phase, task,
                                                                    armed, fresh, the safe reason (empty: flying),
                                                                    latency [us], embedding, goal, obstacles
``/hypergnc/timing``   ``hypergnc_msgs/msg/Timing``                 loop lateness and work time [us] of the cycle
``/rosout``            ``rcl_interfaces/msg/Log``                   the daemon's events (arming, phases, goals,
                                                                    every safety event: WARN), name ``hypergnc``
=====================  ===========================================  ================================================

Log times (and every header stamp) are the wall clock: the wall time when the log opened plus the monotonic time
since, so a clock step during a flight does not reorder the log; the cycle and timing records keep the monotonic
stamp as a field and the metadata record ``hypergnc`` holds the offset (``wall_minus_monotonic_ns``). Why ROS 2
types and not Foxglove's own schemas: one file then opens in both; Foxglove's 3D panel draws ``Odometry``,
``PoseStamped`` and ``/tf`` and its Log panel reads ``rcl_interfaces/msg/Log``, while ``rosbags``/``ros2 bag``
refuse any profile but ``ros2``; a cycle costs about 2.5x the JSON of earlier versions to write, under 1.1 ms
(``docs/flightlog.md`` has the measurement).

A log is never truncated: an existing MCAP file is kept and the new log goes to the first free ``NAME.N.mcap``; a
CSV file is appended to. MCAP messages are written unchunked and flushed every cycle, so a crash loses at most the
summary (``mcap recover`` or ``hypergnc plot`` still read the records). ``read_mcap`` (and so ``hypergnc plot``)
reads these logs and the JSON ones of earlier versions alike. Any other suffix writes the CSV of earlier versions
(no state or embedding). ``Ros2Records`` builds the messages; ``liveview.LiveView`` serves the same ones live
(``--foxglove``).
"""

from __future__ import annotations

import csv
import json
import math
import threading
import time
from pathlib import Path
from typing import overload

import numpy as np

from hypergnc.errors import UserError
from hypergnc.rotation import quat_rotate, quat_yaw, yaw_quat
from hypergnc.runtime import ros2log

# topic -> ROS 2 type of the log this version writes
TOPICS = {
    "/hypergnc/state": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/hypergnc/command": "std_msgs/msg/Float32MultiArray",
    "/hypergnc/goal": "geometry_msgs/msg/PoseStamped",
    "/hypergnc/cycle": "hypergnc_msgs/msg/Cycle",
    "/hypergnc/timing": "hypergnc_msgs/msg/Timing",
    "/rosout": "rcl_interfaces/msg/Log",
}
# what read_mcap returns, for the logs of every version: the topics of the JSON logs of earlier versions
RECORDS = ("/hypergnc/state", "/hypergnc/command", "/hypergnc/mission", "/hypergnc/timing", "/hypergnc/events")
WORLD, BODY = "world", "base_link"
WARN_EVENTS = ("SAFE", "WATCHDOG", "ARM refused", "mission request rejected", "shutdown: could not")
_LOG_INFO, _LOG_WARN = 20, 30
_ZERO36 = [0.0] * 36
# QoS of a recorded topic as rosbag2 writes it (reliable, volatile, keep last): `ros2 bag play` offers the same
_QOS = ("- history: 1\n  depth: 10\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 0\n    nsec: 0\n"
        "  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n"
        "    nsec: 0\n  avoid_ros_namespace_conventions: false\n")


class LogError(UserError, ValueError):
    pass


def free_path(path: Path) -> Path:
    """``path`` if it does not exist, else the first free ``stem.N.suffix``: an old log is never overwritten."""
    if not path.exists():
        return path
    k = 1
    while (candidate := path.with_name(f"{path.stem}.{k}{path.suffix}")).exists():
        k += 1
    return candidate


@overload
def _list(v: None) -> None: ...
@overload
def _list(v: object) -> list[float]: ...
def _list(v):
    if v is None:
        return None
    return [float(x) for x in np.asarray(v, dtype=np.float64).reshape(-1)]


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def _quat_xyzw(q) -> dict:
    return {"w": float(q[0]), "x": float(q[1]), "y": float(q[2]), "z": float(q[3])}


def _xyz(v) -> dict:
    v = list(v) + [0.0] * (3 - len(v))
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _to_body(q, v) -> list[float]:
    """World → body (``rotation.quat_rotate_inverse``, in plain floats: a cycle's log write stays small)."""
    w, x, y, z = (float(c) for c in q)
    vx, vy, vz = (float(c) for c in v)
    return [(1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
            2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
            2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz]


def _attitude(att) -> tuple[np.ndarray, int]:
    """(quaternion w, x, y, z, position dimensions) of a state's or goal's attitude: a yaw or a quaternion."""
    a = np.asarray(att, dtype=np.float64).reshape(-1)
    if a.size == 1:
        return np.asarray(yaw_quat(float(a[0]))), 2
    if a.size == 4:
        return a, 3
    raise LogError(f"an attitude is a yaw or a quaternion (w, x, y, z), got {a.size} numbers")


class Ros2Records:
    """The flight log's ROS 2 messages (``TOPICS``) of a cycle, its loop timing and an event, on the log's clock. A
    subclass puts each message somewhere: the MCAP file (``McapLog``), the live view (``liveview.LiveView``); one
    encoding for both, so the live topics are the log's, byte for byte."""

    def __init__(self, dims: int | None = None, offset_ns: int | None = None) -> None:
        """``dims``: the robot's position dimensions (2 planar, 3), else taken from the states and goals logged.
        ``offset_ns``: wall minus monotonic clock [ns] (default: now; a second sink of one flight passes the
        first's, so both carry the same stamps)."""
        # log time = the wall clock when the log opened + monotonic time since (one offset: ordered, as flown)
        self.offset_ns = time.time_ns() - time.monotonic_ns() if offset_ns is None else int(offset_ns)
        self.dims = dims
        self._last_ns = 0
        self._lock = threading.Lock()

    def _wall_ns(self, t_monotonic: float) -> int:
        return int(round(t_monotonic * 1e9)) + self.offset_ns

    def _log_time(self, t_ns: int) -> int:
        """Log times never go back: an event noted during a cycle is later than the cycle's start, the time its
        records carry (in their header stamps and the monotonic field); an unindexed MCAP out of time order is
        refused by rosbags. So a cycle's records are logged no earlier than the event before them. Called under
        ``_lock`` (the watchdog thread notes its events too)."""
        t_ns = max(t_ns, self._last_ns)
        self._last_ns = t_ns
        return t_ns

    def _put(self, topic: str, t_ns: int, msg: dict) -> None:
        raise NotImplementedError

    def cycle(self, rec: dict) -> None:
        mono_ns = int(round(rec["t_monotonic"] * 1e9))
        t_ns = mono_ns + self.offset_ns
        header = {"stamp": _stamp(t_ns), "frame_id": WORLD}
        st = rec.get("state")
        if st is not None:
            q, self.dims = _attitude(st.att)
            pos = _xyz(_list(st.pos_w))
            lin_w = np.zeros(3)
            lin_w[:self.dims] = _list(st.lin_vel_w)
            rate = _list(st.ang_vel_b)
            pose = {"position": pos, "orientation": _quat_xyzw(q)}
            self._put("/hypergnc/state", t_ns, {
                "header": header, "child_frame_id": BODY, "pose": {"pose": pose, "covariance": _ZERO36},
                "twist": {"twist": {"linear": _xyz(_to_body(q, lin_w)),
                                    "angular": _xyz(rate if len(rate) == 3 else [0.0, 0.0, rate[0]])},
                          "covariance": _ZERO36}})
            self._put("/tf", t_ns, {"transforms": [{"header": header, "child_frame_id": BODY, "transform": {
                "translation": pos, "rotation": _quat_xyzw(q)}}]})
        command = _list(rec["command"]) or []
        self._put("/hypergnc/command", t_ns, {"layout": {"dim": [{"label": "thrusters", "size": len(command),
                                                                   "stride": len(command)}]}, "data": command})
        goal = _list(rec.get("goal"))
        if goal is not None:
            goal_att = rec.get("goal_att")
            q = _attitude(goal_att)[0] if goal_att is not None else np.array([1.0, 0.0, 0.0, 0.0])
            self._put("/hypergnc/goal", t_ns, {"header": header, "pose": {"position": _xyz(goal),
                                                                          "orientation": _quat_xyzw(q)}})
        if self.dims is None and goal:
            self.dims = len(goal)
        dims = self.dims or 3
        obstacles = [x for p, r in rec.get("obstacles", []) for x in _list(p) + [float(r)]]  # centre..., radius
        lat = rec.get("latency_us")
        self._put("/hypergnc/cycle", t_ns, {
            "t_monotonic_ns": mono_ns, "mission_time_s": float(rec["mission_time_s"]), "dims": dims,
            "phase": int(rec["phase"]), "task": rec["task"], "armed": bool(rec["armed"]),
            "fresh": bool(rec.get("fresh", False)), "safe": rec["safe"] or "",
            "latency_us": math.nan if lat is None else float(lat), "embedding": _list(rec["embedding"]) or [],
            "goal": goal or [], "obstacles": obstacles})

    def timing(self, t_monotonic: float, mission_time_s: float, lateness_us: float, work_us: float) -> None:
        mono_ns = int(round(t_monotonic * 1e9))
        self._put("/hypergnc/timing", mono_ns + self.offset_ns, {
            "t_monotonic_ns": mono_ns, "mission_time_s": float(mission_time_s), "lateness_us": float(lateness_us),
            "work_us": float(work_us)})

    def event(self, t_monotonic: float, mission_time_s: float, text: str) -> None:
        t_ns = self._wall_ns(t_monotonic)
        level = _LOG_WARN if text.startswith(WARN_EVENTS) else _LOG_INFO
        self._put("/rosout", t_ns, {"stamp": _stamp(t_ns), "level": level, "name": "hypergnc",
                                    "msg": text.replace("\x00", ""), "file": "", "function": "", "line": 0})


class McapLog(Ros2Records):
    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, dims: int | None = None,
                 offset_ns: int | None = None) -> None:
        """``dims``, ``offset_ns``: as ``Ros2Records``."""
        try:
            from mcap.writer import CompressionType, Writer
        except ImportError:
            raise LogError("an MCAP log needs the mcap package (pip install hypergnc[log])") from None
        super().__init__(dims, offset_ns)
        self.path = free_path(Path(path))
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._fh, use_chunking=False, compression=CompressionType.NONE)
        self._w.start(profile="ros2", library="hypergnc")
        self._w.add_metadata("hypergnc", {**{k: str(v) for k, v in (metadata or {}).items()},
                                          "wall_minus_monotonic_ns": str(self.offset_ns)})
        self._ch = {}
        schemas = {}
        for topic, typ in TOPICS.items():
            if typ not in schemas:
                schemas[typ] = self._w.register_schema(typ, "ros2msg", ros2log.schema_text(typ).encode())
            self._ch[topic] = self._w.register_channel(topic, "cdr", schemas[typ], {"offered_qos_profiles": _QOS})
        self._seq = 0

    def _put(self, topic: str, t_ns: int, msg: dict) -> None:
        data = ros2log.serialize(TOPICS[topic], msg)
        with self._lock:
            t_ns = self._log_time(t_ns)
            self._seq += 1
            self._w.add_message(self._ch[topic], t_ns, data, t_ns, self._seq)

    def cycle(self, rec: dict) -> None:
        super().cycle(rec)
        self._fh.flush()

    def event(self, t_monotonic: float, mission_time_s: float, text: str) -> None:
        super().event(t_monotonic, mission_time_s, text)
        self._fh.flush()

    def close(self) -> None:
        try:
            self._w.finish()
        finally:
            self._fh.close()


class CsvLog:
    HEADER = ["t_monotonic", "mission_time_s", "phase", "task", "armed", "safe", "latency_us", "command"]

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        new = not self.path.exists() or self.path.stat().st_size == 0  # append: a restart keeps the old log
        self._fh = open(self.path, "a", newline="")  # noqa: SIM115 - closed in close()
        self._w = csv.writer(self._fh)
        if new:
            self._w.writerow(self.HEADER)

    def cycle(self, rec: dict) -> None:
        lat = rec.get("latency_us")
        self._w.writerow([f"{rec['t_monotonic']:.6f}", f"{rec['mission_time_s']:.3f}", rec["phase"], rec["task"],
                          int(rec["armed"]), rec["safe"] or "", "" if lat is None else f"{lat:.1f}",
                          " ".join(f"{c:.4f}" for c in (rec["command"] if rec["command"] is not None else []))])
        self._fh.flush()

    def event(self, t_monotonic: float, mission_time_s: float, text: str) -> None:
        pass  # the CSV has no event column (the daemon's report and stdout have them)

    def timing(self, t_monotonic: float, mission_time_s: float, lateness_us: float, work_us: float) -> None:
        pass

    def close(self) -> None:
        self._fh.close()


def check_log_path(path: str | Path) -> Path:
    """Refuse, before any flying, a log that cannot be written: no such folder, or MCAP without the mcap package."""
    path = Path(path)
    if not path.parent.is_dir():
        raise LogError(f"log {path}: folder {path.parent} does not exist")
    if path.is_dir():
        raise LogError(f"log {path} is a folder; give a file name (FILE.mcap or FILE.csv)")
    if path.exists() and not path.is_file():  # a FIFO would block the daemon's start until someone reads it
        raise LogError(f"log {path} is not a regular file")
    if path.suffix == ".mcap":
        try:
            import mcap.writer  # noqa: F401
        except ImportError:
            raise LogError("an MCAP log needs the mcap package (pip install hypergnc[log])") from None
    return path


def open_log(path: str | Path, metadata: dict[str, str] | None = None, dims: int | None = None) -> McapLog | CsvLog:
    path = check_log_path(path)
    return McapLog(path, metadata, dims) if path.suffix == ".mcap" else CsvLog(path)


def read_mcap(path: str | Path) -> dict[str, list[dict]]:
    """Every record of a hypergnc MCAP log by topic, the ROS 2 logs of this version and the JSON ones of earlier
    versions alike, as the JSON records were: ``/hypergnc/state`` (t_s, pos, att, lin_vel_w, ang_vel_b, fresh),
    ``/hypergnc/command`` (t_s, command, armed, safe, latency_us), ``/hypergnc/mission`` (t_s, phase, task,
    embedding, goal, obstacles), ``/hypergnc/timing``, ``/hypergnc/events`` (event); each with ``log_time_s``.
    Reads a log cut short by a crash."""
    try:
        from mcap.records import Channel, Header, Message, Schema
        from mcap.stream_reader import StreamReader
    except ImportError:
        raise LogError("reading an MCAP log needs the mcap package (pip install hypergnc[log])") from None
    path = Path(path)
    if not path.exists():
        raise LogError(f"log {path} does not exist")
    profile = None
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    raw: list[tuple[str, str, int, bytes]] = []
    with open(path, "rb") as fh:
        try:
            for record in StreamReader(fh, skip_magic=False).records:
                if isinstance(record, Header):
                    profile = record.profile
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                elif isinstance(record, Message) and record.channel_id in channels:
                    raw.append((*channels[record.channel_id], record.log_time, record.data))
        except Exception as exc:  # noqa: BLE001 - a truncated file (a crash): keep what was read
            if not raw:
                raise LogError(f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc})") from None
    if profile == "ros2":
        return _from_ros2(path, raw)
    out: dict[str, list[dict]] = {topic: [] for topic in RECORDS}
    for topic, _, log_time, data in raw:
        try:
            msg = json.loads(data)
        except ValueError:
            raise LogError(f"{path}: {topic} holds a message that is not JSON (profile {profile!r})") from None
        msg["log_time_s"] = log_time * 1e-9
        out.setdefault(topic, []).append(msg)
    return out


def _from_ros2(path: Path, raw: list[tuple[str, str, int, bytes]]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {topic: [] for topic in RECORDS}
    msgs: dict[str, list[tuple[int, dict]]] = {topic: [] for topic in TOPICS}
    for topic, typ, log_time, data in raw:
        if TOPICS.get(topic) != typ:
            continue  # a topic another tool added to the bag
        try:
            msgs[topic].append((log_time, ros2log.deserialize(typ, data)))
        except ros2log.CdrError as exc:
            raise LogError(f"{path}: a {typ} message on {topic} does not decode: {exc}") from None
    # one cycle's records share a log time: its command, state and goal are found by it
    cycles = dict(msgs["/hypergnc/cycle"])
    commands = dict(msgs["/hypergnc/command"])
    for t, c in msgs["/hypergnc/cycle"]:
        d = max(int(c["dims"]), 1)
        base = {"t_s": c["mission_time_s"], "log_time_s": t * 1e-9}
        lat = c["latency_us"]
        out["/hypergnc/command"].append(base | {"command": commands.get(t, {}).get("data", []), "armed": c["armed"],
                                                "safe": c["safe"] or None,
                                                "latency_us": None if math.isnan(lat) else lat})
        obs = c["obstacles"]
        out["/hypergnc/mission"].append(base | {
            "phase": c["phase"], "task": c["task"], "embedding": c["embedding"], "goal": c["goal"] or None,
            "obstacles": [obs[i:i + d + 1] for i in range(0, len(obs) - d, d + 1)]})
    for t, o in msgs["/hypergnc/state"]:
        if t not in cycles:
            continue
        c = cycles[t]
        p, q = o["pose"]["pose"]["position"], o["pose"]["pose"]["orientation"]
        quat = np.array([q["w"], q["x"], q["y"], q["z"]])
        tw = o["twist"]["twist"]
        lin_w = quat_rotate(quat, np.array([tw["linear"][k] for k in "xyz"]))
        rate = [tw["angular"][k] for k in "xyz"]
        pos = [p[k] for k in "xyz"]
        if c["dims"] == 2:
            st = {"pos": pos[:2], "att": [quat_yaw(quat)], "lin_vel_w": lin_w[:2].tolist(), "ang_vel_b": rate[2:]}
        else:
            st = {"pos": pos, "att": quat.tolist(), "lin_vel_w": lin_w.tolist(), "ang_vel_b": rate}
        out["/hypergnc/state"].append({"t_s": c["mission_time_s"], **st, "fresh": c["fresh"], "log_time_s": t * 1e-9})
    for t, m in msgs["/hypergnc/timing"]:
        out["/hypergnc/timing"].append({"t_s": m["mission_time_s"], "lateness_us": m["lateness_us"],
                                        "work_us": m["work_us"], "log_time_s": t * 1e-9})
    for t, m in msgs["/rosout"]:
        out["/hypergnc/events"].append({"event": m["msg"], "level": m["level"], "log_time_s": t * 1e-9})
    out["/hypergnc/goal"] = [{"pose": m["pose"], "log_time_s": t * 1e-9} for t, m in msgs["/hypergnc/goal"]]
    return out
