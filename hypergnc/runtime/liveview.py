"""The live view (tier 0, optional ``foxglove-sdk``): the flight log's topics served as they are flown.

``hypergnc run … --foxglove [PORT]`` and ``hypergnc hil … --foxglove [PORT]`` start a Foxglove WebSocket server
(default ``127.0.0.1:8765``; ``--foxglove-host`` to serve beyond loopback) that advertises every topic of the MCAP
flight log (``flightlog.TOPICS``) with the same ROS 2 schemas (``ros2msg``) and the same CDR bytes: the records are
encoded by the same code (``flightlog.Ros2Records``) on the same clock, so Foxglove's 3D, Plot and Log panels show a
live flight as they show its log. The server offers no capability a client could act through (no client publish,
services or parameters): a viewer can only watch.

It never slows or stops the flight loop: the loop hands each record to a bounded queue (a copy of its arrays, a
few microseconds, never blocking; a full queue drops the record and counts it) and one thread encodes and
publishes, only the topics some client subscribes to (no client: nothing is encoded). A server that cannot start
(port in use) or a publisher that fails is reported and the flight goes on without it; a client that leaves is the
server's business, not the loop's.
"""

from __future__ import annotations

import queue
import threading

import numpy as np

from hypergnc.runtime import ros2log
from hypergnc.runtime.flightlog import TOPICS, Ros2Records

DEFAULT_PORT = 8765  # Foxglove's own default
DEFAULT_HOST = "127.0.0.1"
# records waiting for the publisher, two a cycle (~25 s at 5 Hz, 1.3 s at 100 Hz); more are dropped and counted
QUEUE_SIZE = 256
_MISSING = "the live view (--foxglove) needs foxglove-sdk, which the 'live' extra installs: pip install hypergnc[live]"


class LiveViewError(RuntimeError):
    pass


def check_live() -> None:
    """Refuse, before any flying, a live view without its package (``pip install hypergnc[live]``)."""
    try:
        import foxglove  # noqa: F401
    except ImportError:
        raise LiveViewError(_MISSING) from None


class _Channels(Ros2Records):
    """Puts the log's messages on the server's channels, only where a client listens (runs in the publisher)."""

    def __init__(self, channels: dict, dims: int | None, offset_ns: int | None) -> None:
        super().__init__(dims, offset_ns)
        self.channels = channels
        self.published = 0

    def _put(self, topic: str, t_ns: int, msg: dict) -> None:
        with self._lock:
            t_ns = self._log_time(t_ns)
        channel = self.channels[topic]
        if channel.has_sinks():
            channel.log(ros2log.serialize(TOPICS[topic], msg), log_time=t_ns)
            self.published += 1


def _snapshot(rec: dict) -> dict:
    """The record as it is now: the loop may reuse its arrays after the call (the state sample is replaced, never
    changed)."""
    return {k: v.copy() if isinstance(v, np.ndarray) else list(v) if isinstance(v, list) else v
            for k, v in rec.items()}


class LiveView:
    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, dims: int | None = None,
                 offset_ns: int | None = None, on_error=None, queue_size: int = QUEUE_SIZE) -> None:
        """``port`` 0: any free port (``self.port`` says which). ``dims``, ``offset_ns``: as ``Ros2Records`` (pass
        the MCAP log's offset, and the stamps are the log's). ``on_error(text)``: told once if publishing fails."""
        check_live()
        import foxglove

        self._ctx = foxglove.Context()
        channels = {topic: foxglove.Channel(topic, schema=foxglove.Schema(
                        name=typ, encoding="ros2msg", data=ros2log.schema_text(typ).encode()),
                        message_encoding="cdr", context=self._ctx)
                    for topic, typ in TOPICS.items()}
        try:
            self._server = foxglove.start_server(name="hypergnc", host=host, port=port, context=self._ctx)
        except Exception as exc:  # noqa: BLE001 - the SDK raises RuntimeError("FoxgloveError: ...")
            raise LiveViewError(f"cannot serve on {host}:{port} ({str(exc).removeprefix('FoxgloveError: ')})") \
                from None
        self.host = host
        self.port = self._server.port
        self.url = f"ws://{host}:{self.port}"
        self._records = _Channels(channels, dims, offset_ns)
        self.offset_ns = self._records.offset_ns
        self._on_error = on_error or (lambda _text: None)
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._closing = threading.Event()
        self.dropped = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._publish, name="hgnc-live", daemon=True)
        self._thread.start()

    @property
    def published(self) -> int:
        """Messages sent to at least one client."""
        return self._records.published

    # ------------------------------------------------------------------ the loop's side: never blocks, never raises
    def _offer(self, item: tuple) -> None:
        if self.error is not None or self._closing.is_set():
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def cycle(self, rec: dict) -> None:
        try:
            self._offer(("cycle", (_snapshot(rec),)))
        except Exception:  # noqa: BLE001 - a record the copy cannot take is the publisher's to report, not the loop's
            self.dropped += 1

    def timing(self, t_monotonic: float, mission_time_s: float, lateness_us: float, work_us: float) -> None:
        self._offer(("timing", (t_monotonic, mission_time_s, lateness_us, work_us)))

    def event(self, t_monotonic: float, mission_time_s: float, text: str) -> None:
        self._offer(("event", (t_monotonic, mission_time_s, text)))

    # ------------------------------------------------------------------ the publisher
    def _publish(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                if self._closing.is_set():
                    return
                continue
            if item is None:
                return
            if self.error is not None:
                continue  # failed: drain what was queued before the loop saw it
            kind, args = item
            try:
                if any(ch.has_sinks() for ch in self._records.channels.values()):
                    getattr(self._records, kind)(*args)
                else:  # no client: nothing to encode; the clock moves on as the log's does (same log times)
                    t = args[0]["t_monotonic"] if kind == "cycle" else args[0]
                    with self._records._lock:
                        self._records._log_time(self._records._wall_ns(t))
            except Exception as exc:  # noqa: BLE001 - reported once; the flight goes on without the live view
                self.error = f"publishing stopped ({type(exc).__name__}: {exc})"
                self._on_error(f"live view: {self.error}; the flight goes on without it")

    def report(self) -> dict:
        return {"url": self.url, "published": self.published, "dropped": self.dropped, "error": self.error}

    def close(self) -> None:
        """Publish what is queued (at most ~2 s), then stop the server (its clients are disconnected)."""
        self._closing.set()
        try:
            self._queue.put_nowait(None)
        except queue.Full:
            pass  # the publisher ends when it has drained the queue
        self._thread.join(timeout=2.0)
        self._server.stop()
