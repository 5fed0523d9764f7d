"""MAVLink 2 signing for the MAVLink link: the signature check on a packet's raw bytes (``verify_signature``) and
the replay protection that survives restarts (``SigningState``, its sealed state file).

Checked here, not by pymavlink, which records a packet's timestamp before checking its signature: nothing is
recorded for a packet whose signature fails, so a forged packet cannot block later genuine ones.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from hypergnc.links import LinkConfigError

SIGNING_WINDOW = 6000 * 1000  # [10 µs] a new signing stream may be at most 1 minute behind our clock
_SIGNING_EPOCH = 1420070400.0  # MAVLink 2 signing timestamps: 10 µs units since 2015-01-01 00:00 UTC


def signing_now() -> int:
    return int((time.time() - _SIGNING_EPOCH) * 1e5)


def verify_signature(key: bytes, msgbuf: bytes) -> tuple[bool, int, int]:
    """(valid, link_id, timestamp) of a signed MAVLink 2 packet: SHA-256(key ‖ packet without the last 6 bytes),
    first 6 bytes, must equal the packet's last 6 bytes. Checks nothing else (replay is ``SigningState``'s)."""
    import hashlib
    import hmac

    if len(msgbuf) < 12 + 13 or msgbuf[0] != 0xFD or not (msgbuf[2] & 0x01):
        return False, -1, -1
    link_id = msgbuf[-13]
    timestamp = int.from_bytes(msgbuf[-12:-6], "little")
    digest = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
    return hmac.compare_digest(digest, bytes(msgbuf[-6:])), link_id, timestamp


STATE_FILE_MAX_BYTES = 1 << 20  # a replay-state file larger than this is not ours: refused, never read whole


def read_small_file(path: Path, what: str, max_bytes: int = STATE_FILE_MAX_BYTES) -> bytes:
    """A small state file, read with a bound (``hypergnc.bundle.read_bounded``); LinkConfigError naming it otherwise."""
    from hypergnc.bundle import read_bounded

    return read_bounded(path, max_bytes, what, LinkConfigError)


def _stamp48(value, what: str) -> int:
    if type(value) is not int or not 0 <= value < 1 << 48:  # also refuses 1e999, true and "12"
        raise ValueError(f"{what} must be an integer in 0..2^48-1, got {value!r}"[:120])
    return value


class SigningState:
    """Replay protection for signed MAVLink 2 that survives restarts.

    A stream is (link_id, system, component). A signed packet is accepted only after its signature checks out, and
    only if its timestamp is newer than the newest accepted on that stream and not older than when this daemon
    started, on every stream (a command captured before a restart is old, whatever the file says: a rolled-back copy
    of the file reopens nothing); a new stream may also be at most a minute behind our clock. Nothing is recorded
    for a packet whose signature fails, so a forged packet cannot block later genuine ones. With ``path`` the table
    and our outgoing timestamp are written atomically after every accepted command and on close, sealed with an HMAC
    of ``key``, so a command captured before a restart is still a replay after it even when our clock went back.

    A missing, empty, unreadable or unsealed file (deleted, reset by hand, another key's) sets ``lost``: the link
    then refuses every ARM, and says why, unless ``new_key`` (the operator's word that this key was never used).
    """

    def __init__(self, path: str | Path | None = None, key: bytes | None = None, new_key: bool = False,
                 start: int | None = None) -> None:
        self.path = Path(path) if path else None
        self.key = key
        self.streams: dict[tuple[int, int, int], int] = {}
        self.tx_timestamp = 0
        self.start = signing_now() if start is None else int(start)
        self.lost = ""  # why the replay state cannot be trusted (ARM refused while set)
        self.save_error = ""  # the last save's failure (ARM refused until a save works again)
        if self.path is None:
            return
        try:
            problem = self._load()
        except ValueError as exc:
            problem = str(exc)
        if problem and not new_key:
            self.lost = problem
        elif problem:
            self.streams, self.tx_timestamp = {}, 0

    def _seal(self, body: str) -> str:
        import hashlib
        import hmac

        return hmac.new(self.key or b"", b"HGNC-REPLAY-STATE" + body.encode(), hashlib.sha256).hexdigest()

    def _load(self) -> str:
        """'' when the file holds a sealed table, else why not (the table is left empty)."""
        import hmac
        import json

        assert self.path is not None  # loaded only when the state has a file
        if not self.path.exists() and not self.path.is_symlink():
            return f"replay state {self.path} is missing"
        raw = read_small_file(self.path, "replay state")
        try:
            data = json.loads(raw.decode())
            if not isinstance(data, dict):
                raise TypeError("not a JSON object")
            body, mac = data.get("body"), data.get("hmac")
            if not isinstance(body, str) or not isinstance(mac, str):
                return f"replay state {self.path} is not sealed (empty, reset or written by hand)"
            if self.key is not None and not hmac.compare_digest(mac, self._seal(body)):
                return f"replay state {self.path} is not sealed with this key (altered, or another key's)"
            table = json.loads(body)
            if not isinstance(table, dict) or not isinstance(table.get("streams", {}), dict):
                raise TypeError("no streams table")
            tx = _stamp48(table.get("tx_timestamp", 0), "tx_timestamp")
            streams = {}
            for k, v in table.get("streams", {}).items():
                link, sysid, compid = (int(x) for x in str(k).split(":"))
                streams[(link, sysid, compid)] = _stamp48(v, f"stream {k}")
        except (ValueError, TypeError, AttributeError, UnicodeDecodeError, RecursionError) as exc:
            why = f"replay state {self.path} is unreadable ({type(exc).__name__}: {exc})"
            raise LinkConfigError(why[:300]) from None
        if not streams and not tx:
            return f"replay state {self.path} is empty"
        self.streams, self.tx_timestamp = streams, tx
        return ""

    def floor(self) -> int:
        """Our clock for the new-stream rule: never behind what we have seen or sent."""
        newest = max(self.streams.values(), default=0)
        return max(signing_now(), self.tx_timestamp, newest)

    def accept(self, link_id: int, sysid: int, compid: int, timestamp: int) -> tuple[bool, str]:
        key = (link_id, sysid, compid)
        last = self.streams.get(key)
        if last is not None and timestamp <= last:
            return False, "replayed or old signing timestamp"
        if last is None and timestamp + SIGNING_WINDOW < self.floor():
            return False, "signing timestamp more than a minute old"
        if timestamp < self.start:  # every stream, not only a new one: a rolled-back file reopens none
            return False, "signing timestamp from before this daemon started"
        self.streams[key] = timestamp
        return True, ""

    def arm_refusal(self) -> str:
        """Why an ARM must be refused now ('' when it may act)."""
        if self.lost:
            return (f"{self.lost}: a captured command could be replayed; restart with --new-key only if this key "
                    "was never used (or re-key)")
        if self.save_error:
            return f"replay state cannot be saved ({self.save_error})"
        return ""

    def save(self) -> None:
        """Write the sealed table atomically; OSError when it cannot (``save_error`` says why until one works)."""
        if self.path is None or self.lost:
            return  # a lost table is not rewritten: the next start must still know it was lost
        import json

        body = json.dumps({"tx_timestamp": self.tx_timestamp,
                           "streams": {f"{a}:{b}:{c}": v for (a, b, c), v in self.streams.items()}})
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()  # never written through: a link planted there would point our write elsewhere
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(json.dumps({"body": body, "hmac": self._seal(body)}))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            self.save_error = exc.strerror or str(exc)
            raise
        self.save_error = ""
