"""Flight logs (tier 0): one record per daemon cycle, and the daemon's events, to CSV or MCAP.

``--log FILE.mcap`` writes MCAP with JSON messages and JSON-Schema schemas (Foxglove and PlotJuggler open it):

=====================  ========================================================================================
``/hypergnc/state``    the state the cycle flew (or the last one received): position [m, world], attitude
                       (quaternion w, x, y, z or yaw [rad]), linear velocity [m/s, world], body rates [rad/s]
``/hypergnc/command``  the thruster command sent (all zero when safe), armed, the safe reason (null: flying),
                       state-to-command latency [us]
``/hypergnc/mission``  phase, task, embedding, the current goal position and the obstacles
``/hypergnc/timing``   loop lateness and work time [us] of the cycle
``/hypergnc/events``   what the daemon noted: arming, phases, goals reached, every safety event
=====================  ========================================================================================

Log time is the monotonic clock [ns]. A log is never truncated: an existing MCAP file is kept and the new log
goes to the first free ``NAME.N.mcap``; a CSV file is appended to. MCAP messages are written unchunked and flushed
every cycle, so a crash loses at most the summary (``mcap recover`` or ``hypergnc plot`` still read the records).
Any other suffix writes the CSV of earlier versions (no state or embedding).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

SCHEMAS = {
    "/hypergnc/state": {"type": "object", "properties": {
        "t_s": {"type": "number"}, "pos": {"type": "array", "items": {"type": "number"}},
        "att": {"type": "array", "items": {"type": "number"}},
        "lin_vel_w": {"type": "array", "items": {"type": "number"}},
        "ang_vel_b": {"type": "array", "items": {"type": "number"}}, "fresh": {"type": "boolean"}}},
    "/hypergnc/command": {"type": "object", "properties": {
        "t_s": {"type": "number"}, "command": {"type": "array", "items": {"type": "number"}},
        "armed": {"type": "boolean"}, "safe": {"type": ["string", "null"]},
        "latency_us": {"type": ["number", "null"]}}},
    "/hypergnc/mission": {"type": "object", "properties": {
        "t_s": {"type": "number"}, "phase": {"type": "integer"}, "task": {"type": "string"},
        "embedding": {"type": "array", "items": {"type": "number"}},
        "goal": {"type": ["array", "null"], "items": {"type": "number"}},
        "obstacles": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}}},
    "/hypergnc/timing": {"type": "object", "properties": {
        "t_s": {"type": "number"}, "lateness_us": {"type": ["number", "null"]},
        "work_us": {"type": ["number", "null"]}}},
    "/hypergnc/events": {"type": "object", "properties": {"t_s": {"type": "number"}, "event": {"type": "string"}}},
}


class LogError(ValueError):
    pass


def free_path(path: Path) -> Path:
    """``path`` if it does not exist, else the first free ``stem.N.suffix``: an old log is never overwritten."""
    if not path.exists():
        return path
    k = 1
    while (candidate := path.with_name(f"{path.stem}.{k}{path.suffix}")).exists():
        k += 1
    return candidate


def _list(v) -> list[float] | None:
    if v is None:
        return None
    return [float(x) for x in np.asarray(v, dtype=np.float64).reshape(-1)]


class McapLog:
    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None) -> None:
        try:
            from mcap.writer import CompressionType, Writer
        except ImportError:
            raise LogError("an MCAP log needs the mcap package (pip install hypergnc[log])") from None
        self.path = free_path(Path(path))
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._fh, use_chunking=False, compression=CompressionType.NONE)
        self._w.start(profile="", library="hypergnc")
        if metadata:
            self._w.add_metadata("hypergnc", {k: str(v) for k, v in metadata.items()})
        self._ch = {}
        for topic, schema in SCHEMAS.items():
            sid = self._w.register_schema(topic.rsplit("/", 1)[1], "jsonschema", json.dumps(schema).encode())
            self._ch[topic] = self._w.register_channel(topic, "json", sid)
        self._seq = 0

    def _put(self, topic: str, t_ns: int, msg: dict) -> None:
        self._seq += 1
        self._w.add_message(self._ch[topic], t_ns, json.dumps(msg, allow_nan=False).encode(), t_ns, self._seq)

    def cycle(self, rec: dict) -> None:
        t_ns = int(rec["t_monotonic"] * 1e9)
        t = rec["mission_time_s"]
        st = rec.get("state")
        if st is not None:
            self._put("/hypergnc/state", t_ns, {"t_s": t, "pos": _list(st.pos_w), "att": _list(st.att),
                                                "lin_vel_w": _list(st.lin_vel_w), "ang_vel_b": _list(st.ang_vel_b),
                                                "fresh": bool(rec.get("fresh", False))})
        self._put("/hypergnc/command", t_ns, {"t_s": t, "command": _list(rec["command"]) or [],
                                              "armed": bool(rec["armed"]), "safe": rec["safe"],
                                              "latency_us": rec.get("latency_us")})
        obstacles = [_list(p) + [float(r)] for p, r in rec.get("obstacles", [])]  # centre..., radius
        self._put("/hypergnc/mission", t_ns, {"t_s": t, "phase": int(rec["phase"]), "task": rec["task"],
                                              "embedding": _list(rec["embedding"]) or [],
                                              "goal": _list(rec.get("goal")), "obstacles": obstacles})
        self._fh.flush()

    def timing(self, t_monotonic: float, mission_time_s: float, lateness_us: float, work_us: float) -> None:
        self._put("/hypergnc/timing", int(t_monotonic * 1e9), {"t_s": mission_time_s, "lateness_us": lateness_us,
                                                                "work_us": work_us})

    def event(self, t_monotonic: float, mission_time_s: float, text: str) -> None:
        self._put("/hypergnc/events", int(t_monotonic * 1e9), {"t_s": mission_time_s, "event": text})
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


def open_log(path: str | Path, metadata: dict[str, str] | None = None):
    path = check_log_path(path)
    return McapLog(path, metadata) if path.suffix == ".mcap" else CsvLog(path)


def read_mcap(path: str | Path) -> dict[str, list[dict]]:
    """Every message of a hypergnc MCAP log by topic (each with ``log_time_s``); reads a log cut short by a crash."""
    try:
        from mcap.records import Channel, Message
        from mcap.stream_reader import StreamReader
    except ImportError:
        raise LogError("reading an MCAP log needs the mcap package (pip install hypergnc[log])") from None
    path = Path(path)
    if not path.exists():
        raise LogError(f"log {path} does not exist")
    out: dict[str, list[dict]] = {topic: [] for topic in SCHEMAS}
    channels: dict[int, str] = {}
    with open(path, "rb") as fh:
        try:
            for record in StreamReader(fh, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and record.channel_id in channels:
                    msg = json.loads(record.data)
                    msg["log_time_s"] = record.log_time * 1e-9
                    out.setdefault(channels[record.channel_id], []).append(msg)
        except Exception as exc:  # noqa: BLE001 - a truncated file (a crash): keep what was read
            if not any(out.values()):
                raise LogError(f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc})") from None
    return out
