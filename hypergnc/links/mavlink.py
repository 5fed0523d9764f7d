"""MAVLink 2 link (pymavlink, common dialect): the control loop's end (``MavlinkTransport``; the harness's plant end
is ``hypergnc.hil.mavlink_plant``).

Control loop (``MavlinkTransport``):

- state in: ``ODOMETRY`` (331; position in ``frame_id`` MAV_FRAME_LOCAL_FRD, velocity in the world frame when
  ``child_frame_id`` is MAV_FRAME_LOCAL_FRD, in the body frame when MAV_FRAME_BODY_FRD; body rates), or
  ``ATT_POS_MOCAP`` (138; velocities by finite differences of successive samples);
- commands out: ``SET_ACTUATOR_CONTROL_TARGET`` (139), ``controls[i]`` = thruster i command in [0, 1]
  (``time_usec`` = the ``time_usec`` of the state it was computed from);
- ``HEARTBEAT`` at 1 Hz, type MAV_TYPE_SPACECRAFT_ORBITER, MAV_MODE_FLAG_SAFETY_ARMED when armed, system status
  ACTIVE / STANDBY / CRITICAL (armed but safe); ``ACTUATOR_OUTPUT_STATUS`` (375) every cycle; ``STATUSTEXT`` for
  events and rejections;
- requests in by ``COMMAND_LONG``, answered with ``COMMAND_ACK`` (and a STATUSTEXT giving the reason when denied):

  =================================  ==========================================================================
  MAV_CMD_COMPONENT_ARM_DISARM (400)  param1 = 1 arm, 0 disarm
  MAV_CMD_USER_1 (31010)              set mission: param1-5 the embedding [pos, att, vel, brake, safe] in [0, 1],
                                      param6 the task index in spec.json's ``tasks`` (-1 keeps the task)
  MAV_CMD_USER_2 (31011)              go to mission phase param1 (0-based)
  =================================  ==========================================================================

- signing (MAVLink 2): with a key file (32 raw bytes or 64 hex characters) outgoing messages are signed and an
  unsigned or badly signed ``COMMAND_LONG`` is dropped and counted; state messages may be unsigned (motion-capture
  bridges rarely sign) unless ``sign_state`` is set. Signatures and replays are checked here (``verify_signature``,
  ``SigningState``), not by pymavlink, which records a packet's timestamp before checking its signature.
- ``COMMAND_LONG`` must be addressed to this system / component (``target_system`` = our system id,
  ``target_component`` = ours or 0) and, with ``allowed_senders``, come from one of those system ids. Unknown
  commands are answered MAV_RESULT_UNSUPPORTED.
- UDP (``udpin:`` / ``udpout:``): each datagram is parsed on its own and stamped with its kernel arrival time. Other
  pymavlink URLs (serial, TCP) are byte streams: parsed as a stream and stamped when read.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from hypergnc.rotation import quat_rotate as _rotate
from hypergnc.rotation import quat_yaw
from hypergnc.runtime.transport import ArmRequest, MissionRequest, StampOrder, StateSample, Transport

os.environ.setdefault("MAVLINK20", "1")

CMD_ARM_DISARM = 400
CMD_SET_MISSION = 31010
CMD_GO_TO_PHASE = 31011
MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_BODY_FRD = 12


def _mavutil():
    try:
        from pymavlink import mavutil
    except ImportError:
        raise RuntimeError("the MAVLink link needs pymavlink (pip install hypergnc[hil])") from None
    mavutil.set_dialect("common")
    return mavutil


def connect(url: str, source_system: int, source_component: int = 1):
    mavutil = _mavutil()
    try:
        return mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                          dialect="common", autoreconnect=True)
    except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds
        raise RuntimeError(f"cannot open MAVLink link {url!r} ({exc})") from None


def _setup_signing(conn, key: bytes | None, allow_unsigned) -> None:
    if key is None:
        return
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)


class _MocapDiff:
    """Velocities from successive ATT_POS_MOCAP samples (first-order low-pass on the differences), over the
    samples' arrival times. None until two samples less than ``max_gap_s`` apart have arrived (after a gap the
    velocity is unknown, not zero)."""

    def __init__(self, alpha: float = 0.5, max_gap_s: float = 0.5) -> None:
        self.alpha = alpha
        self.max_gap_s = max_gap_s
        self.prev = None
        self.v: np.ndarray | None = None
        self.w: np.ndarray | None = None

    def update(self, t: float, pos: np.ndarray, q: np.ndarray):
        out = (None, None)
        if self.prev is not None:
            t0, p0, q0 = self.prev
            dt = t - t0
            if dt > self.max_gap_s or dt <= 1e-4:
                self.v = self.w = None  # a gap (or two samples at once): start over
            else:
                v = (pos - p0) / dt
                dq = np.array([q0[0] * q[0] + q0[1:] @ q[1:],
                               *(q0[0] * q[1:] - q[0] * q0[1:] - np.cross(q0[1:], q[1:]))])  # q0* ⊗ q
                if dq[0] < 0:
                    dq = -dq
                w = 2.0 * dq[1:] / dt
                self.v = v if self.v is None else self.alpha * v + (1 - self.alpha) * self.v
                self.w = w if self.w is None else self.alpha * w + (1 - self.alpha) * self.w
                out = (self.v.copy(), self.w.copy())
        self.prev = (t, pos, q)
        return out


MAX_DATAGRAMS_PER_POLL = 4096  # a flood cannot hold the loop: at most this many datagrams ...
POLL_BUDGET_S = 0.005  # ... or this much of the loop thread's CPU time per poll; the rest waits for the next cycle
# (their arrival time is kept). CPU time, not wall time: the budget bounds the work a flood costs, and a loop
# thread preempted by another process must not leave the operator's DISARM behind one datagram it already read
RESYNC_S = 1.0  # [s] after this long without an accepted state, a backwards time_usec is taken (source restart)
PLANAR_LIMITS = {"z": 10.0, "vz": 5.0, "tilt": 0.2, "roll_pitch_rate": 5.0}  # [m, m/s, rad, rad/s] 3-DOF sanity
MAX_COMMANDS_PER_POLL = 8  # COMMAND_LONGs acted on per poll; more are dropped and counted (never a DISARM)
MAX_QUEUED_STATES = 64  # states kept between two polls (the newest is flown); older ones are dropped
MAX_FRAMES_PER_DATAGRAM = 64  # frames decoded from one datagram; the rest of it is dropped and counted
MAX_SKIPS_PER_DATAGRAM = 8  # bytes-that-are-not-a-frame skipped per datagram; junk past that is dropped unread
MAX_PASSED_PER_DATAGRAM = 256  # frames the link does not act on, passed over on their headers, per datagram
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
    """A small state file, read with a bound (``hypergnc.bundle.read_bounded``); ValueError naming it otherwise."""
    from hypergnc.bundle import read_bounded

    return read_bounded(path, max_bytes, what)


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
            raise ValueError(f"replay state {self.path} is unreadable ({type(exc).__name__}: {exc})"[:300]) from None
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


def _parse_udp_url(url: str):
    """(mode, host, port) for udpin:/udp:/udpout: URLs, else None."""
    for prefix, mode in (("udpin:", "in"), ("udp:", "in"), ("udpout:", "out")):
        if url.startswith(prefix):
            host, _, port = url[len(prefix):].rpartition(":")
            try:
                return mode, host or "0.0.0.0", int(port)
            except ValueError:
                raise RuntimeError(f"MAVLink URL {url!r}: the port must be a number") from None
    return None


RECV_BUFFER_BYTES = 8 << 20  # asked of the kernel (capped at net.core.rmem_max): a flood's backlog fits in it
BATCH_DATAGRAMS = 64  # recvmmsg(2) reads up to this many datagrams per system call (Linux) ...
BATCH_DATAGRAM_BYTES = 8192  # ... each of at most this size (a larger one is dropped and counted; MAVLink over UDP
#                              is one or a few frames a datagram, under the 1500-byte MTU)


class _RecvMmsg:
    """Linux recvmmsg(2) through ctypes: a batch of datagrams, their sizes, kernel receive times and senders in
    one system call, so a flood of empty datagrams costs the loop a few microseconds per hundred. The sizes are
    looked at with numpy (no Python work per empty datagram). ``None`` where the platform lacks it."""

    MSGHDR, MMSGHDR = 56, 64  # struct sizes on 64-bit Linux (x86_64, aarch64)

    @classmethod
    def make(cls, sock):
        import ctypes
        import struct

        if not sys.platform.startswith("linux") or struct.calcsize("P") != 8:
            return None
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            fn = libc.recvmmsg
        except (OSError, AttributeError):
            return None
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
        return cls(sock, fn, ctypes)

    def __init__(self, sock, fn, ctypes) -> None:
        n, size = BATCH_DATAGRAMS, BATCH_DATAGRAM_BYTES
        self.sock, self.fn, self.n = sock, fn, n
        self.data = ctypes.create_string_buffer(n * size)
        self.names = ctypes.create_string_buffer(n * 16)  # sockaddr_in
        self.ctrl = ctypes.create_string_buffer(n * 32)  # CMSG_SPACE(sizeof(struct timespec))
        self.iov = ctypes.create_string_buffer(n * 16)  # struct iovec
        self.hdrs = ctypes.create_string_buffer(n * self.MMSGHDR)
        base = lambda b: ctypes.addressof(b)  # noqa: E731
        iov = np.frombuffer(self.iov, dtype=np.uint64).reshape(n, 2)
        iov[:, 0] = base(self.data) + np.arange(n, dtype=np.uint64) * size
        iov[:, 1] = size
        h = np.frombuffer(self.hdrs, dtype=np.uint8).reshape(n, self.MMSGHDR)
        self._u64 = lambda off: h[:, off:off + 8].view(np.uint64)[:, 0]  # noqa: E731
        self._u32 = lambda off: h[:, off:off + 4].view(np.uint32)[:, 0]  # noqa: E731
        self._u64(0)[:] = base(self.names) + np.arange(n, dtype=np.uint64) * 16
        self._u64(16)[:] = base(self.iov) + np.arange(n, dtype=np.uint64) * 16
        self._u64(24)[:] = 1
        self._u64(32)[:] = base(self.ctrl) + np.arange(n, dtype=np.uint64) * 32
        self.namelen, self.ctrllen, self.flags, self.lens = self._u32(8), self._u64(40), self._u32(48), self._u32(56)
        self.size = size
        self.addr = self.hdrs_addr = base(self.hdrs)

    def read(self, max_n: int, want_stamps: bool):
        """(count, indices of non-empty datagrams) of one batch; count 0 when the socket is empty."""
        import ctypes

        k = max(1, min(self.n, max_n))
        self.namelen[:k] = 16
        self.ctrllen[:k] = 32 if want_stamps else 0
        got = self.fn(self.sock.fileno(), self.addr, k, 0x40, None)  # MSG_DONTWAIT
        if got < 0:
            err = ctypes.get_errno()
            if err in (11, 4):  # EAGAIN, EINTR
                return 0, ()
            raise OSError(err, os.strerror(err))
        return got, np.flatnonzero(self.lens[:got])

    def datagram(self, i: int, want_stamps: bool):
        """(bytes, arrival on time.monotonic(), (host, port)) of datagram ``i`` of the last batch, or None when it
        was larger than the batch buffer (dropped)."""
        import socket

        size = int(self.lens[i])
        if size > self.size or int(self.flags[i]) & 0x20:  # MSG_TRUNC
            return None
        data = self.data.raw[i * self.size:i * self.size + size]
        name = self.names.raw[i * 16:i * 16 + 8]
        addr = (socket.inet_ntoa(name[4:8]), int.from_bytes(name[2:4], "big"))
        t = time.monotonic()
        if want_stamps and int(self.ctrllen[i]) >= 32:
            c = self.ctrl.raw[i * 32:i * 32 + 32]
            if int.from_bytes(c[8:12], "little") == 1 and int.from_bytes(c[12:16], "little") == 35:
                sec, nsec = int.from_bytes(c[16:24], "little", signed=True), int.from_bytes(c[24:32], "little",
                                                                                          signed=True)
                t -= max(0.0, time.time() - (sec + nsec * 1e-9))
        return data, t, addr


def parse_peer(text: str) -> tuple[str, int]:
    """HOST:PORT (an IPv4 address or a name) of the operator's chosen output peer."""
    host, _, port = str(text).rpartition(":")
    try:
        if not host or not 0 < int(port) < 65536:
            raise ValueError
        return host, int(port)
    except ValueError:
        raise ValueError(f"peer {text!r}: expected HOST:PORT") from None


class _UdpEndpoint:
    """One UDP socket. Every datagram is read with its kernel arrival time (SO_TIMESTAMPNS), so a datagram read late
    (a loop stall, a flood ahead of it) keeps the age it really has. Where commands and replies go is
    ``MavlinkTransport``'s rule (``_move_peer``): a fixed peer (``udpout``, or ``peer``) never moves."""

    def __init__(self, mode: str, host: str, port: int, peer: tuple[str, int] | None = None) -> None:
        import socket

        self.socket_mod = socket
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:  # a large receive buffer: a flood between two reads must not push the operator's DISARM out
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
        except OSError:
            pass
        # Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS = 35); Python's socket module does not name it. Elsewhere the
        # arrival time is the read time (a backlog then reads fresher than it is; documented in docs/safety.md).
        self._so_ts = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
        self.kernel_stamps = False
        if self._so_ts is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, self._so_ts, 1)
                self.kernel_stamps = True
            except OSError:
                pass
        self.peer = None
        try:
            if mode == "in":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((host, port))
            else:
                self.peer = (host, port)
        except OSError as exc:
            self.sock.close()
            raise RuntimeError(f"cannot open MAVLink UDP {mode} {host}:{port} ({exc})") from None
        if peer is not None:
            self.peer = peer
        self.fixed_peer = mode == "out" or peer is not None
        self._buf = bytearray(65535)
        self._mmsg = _RecvMmsg.make(self.sock)
        self._batch: list[int] = []  # non-empty datagrams of the last recvmmsg batch not handed out yet
        self.too_long = 0

    def recv(self):
        """One datagram (data, arrival time on time.monotonic(), address) or None when the socket is empty."""
        socket = self.socket_mod
        try:
            if self.kernel_stamps:
                data, anc, _flags, addr = self.sock.recvmsg(65535, socket.CMSG_SPACE(16))
            else:
                data, addr = self.sock.recvfrom(65535)
                anc = ()
        except (BlockingIOError, InterruptedError):
            return None
        t = self._arrival(anc)
        return data, t, addr

    def _arrival(self, anc) -> float:
        """The kernel's receive time (SO_TIMESTAMPNS ancillary data) on time.monotonic(); the read time without."""
        socket = self.socket_mod
        t = time.monotonic()
        for level, kind, raw in anc:
            if level == socket.SOL_SOCKET and kind == self._so_ts and len(raw) >= 16:
                sec, nsec = int.from_bytes(raw[:8], "little", signed=True), int.from_bytes(raw[8:16], "little",
                                                                                         signed=True)
                t = t - max(0.0, time.time() - (sec + nsec * 1e-9))  # age since arrival, on the monotonic clock
        return t

    def recv_nonempty(self, max_n: int, t_end: float):
        """Read up to ``max_n`` datagrams, stopping at the first non-empty one, an empty socket or ``t_end``:
        (that datagram as ``recv`` gives it or None, empty datagrams skipped, datagrams read, budget hit). Empty
        datagrams cost one system call each and nothing else: a flood of them is drained at the kernel's pace."""
        if self._mmsg is not None:
            return self._recv_batch(max_n, t_end)
        sock, buf = self.sock, self._buf
        anc_size = self.socket_mod.CMSG_SPACE(16) if self.kernel_stamps else 0
        n = 0
        while n < max_n:
            if n and time.thread_time() > t_end:
                return None, n, n, True
            try:
                size, anc, _flags, addr = sock.recvmsg_into((buf,), anc_size)
            except (BlockingIOError, InterruptedError):
                return None, n, n, False
            n += 1
            if size:
                return (bytes(buf[:size]), self._arrival(anc), addr), n - 1, n, False
        return None, n, n, False

    def _recv_batch(self, max_n: int, t_end: float):
        n = empty = 0
        while True:
            while self._batch:
                got = self._mmsg.datagram(self._batch.pop(0), self.kernel_stamps)
                if got is not None:
                    return got, empty, n, False
                self.too_long += 1
            if n >= max_n:
                return None, empty, n, False
            if n and time.thread_time() > t_end:
                return None, empty, n, True
            count, full = self._mmsg.read(max_n - n, self.kernel_stamps)
            if not count:
                return None, empty, n, False
            n += count
            empty += count - len(full)
            self._batch = [int(i) for i in full]

    def accept_peer(self, addr) -> None:
        if not self.fixed_peer:
            self.peer = addr

    def readable(self, timeout: float) -> bool:
        import select

        r, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
        return bool(r)

    def write(self, buf) -> None:
        if self.peer is not None:
            self.sock.sendto(bytes(buf), self.peer)

    def close(self) -> None:
        self.sock.close()


class _StreamEndpoint:
    """Any other pymavlink URL (serial, TCP): a byte stream; arrival time is the read time."""

    def __init__(self, url: str, system_id: int) -> None:
        self.conn = connect(url, system_id, 1)

    def recv(self):
        data = self.conn.recv(4096)
        return (bytes(data), time.monotonic(), None) if data else None

    def recv_nonempty(self, max_n: int, t_end: float):
        got = self.recv()
        return got, 0, int(got is not None), False

    fixed_peer = True  # a byte stream has one peer

    def accept_peer(self, addr) -> None:
        pass

    def write(self, buf) -> None:
        self.conn.write(bytes(buf))

    def close(self) -> None:
        self.conn.close()


class MavlinkTransport(Transport):
    """The control loop's end of a MAVLink link.

    Trust nothing on the link: each UDP datagram is parsed on its own (a fragment cannot swallow the next datagram),
    a state's age is its kernel arrival time (a backlog is not fresh), states whose ``time_usec`` goes backwards are
    dropped, a ``COMMAND_LONG`` acts only if it is addressed to this system and component, comes from an allowed
    sender, and (with a key) carries a valid signature that is not a replay — checked before anything is recorded.
    """

    name = "mavlink"

    def __init__(self, url: str, dof: int, num_thrusters: int = 8, key: bytes | None = None,
                 sign_state: bool = False, system_id: int = 1, target_system: int = 0,
                 clock_synced: bool = False, component_id: int = 1, allowed_senders=None,
                 signing_state_path: str | Path | None = None, peer: str | None = None,
                 new_key: bool = False) -> None:
        super().__init__()
        if num_thrusters > 8:
            raise ValueError("SET_ACTUATOR_CONTROL_TARGET carries 8 controls")
        for what, v in (("system id", system_id), ("component id", component_id)):
            if not 1 <= int(v) <= 255:
                raise ValueError(f"MAVLink {what} must be in 1..255, got {v}")
        mavutil = _mavutil()
        self.mavlink = mavutil.mavlink
        self.enums = mavutil.mavlink
        self.dof = dof
        self.n = num_thrusters
        self.target_system = target_system
        self.system_id, self.component_id = int(system_id), int(component_id)
        self.allowed_senders = None if allowed_senders is None else {int(x) for x in allowed_senders}
        self.clock_synced = clock_synced  # time_usec is on our time.monotonic() clock: check the state's age too
        self.key = key
        self.signed = key is not None
        self.sign_state = sign_state
        udp = _parse_udp_url(url)
        fixed = parse_peer(peer) if peer else None
        if fixed is not None and udp is None:
            raise ValueError("--peer is for UDP links (udpin:/udpout:)")
        self.signing = SigningState(signing_state_path, key, new_key) if key is not None else None
        self.endpoint = _UdpEndpoint(*udp, peer=fixed) if udp else _StreamEndpoint(url, system_id)
        self.datagrams = udp is not None
        self._stream_parser = None if udp else self._new_parser()
        self._known_ids = frozenset(self.mavlink.mavlink_map)
        signed = [self.mavlink.MAVLINK_MSG_ID_COMMAND_LONG]
        if sign_state:
            signed += [self.mavlink.MAVLINK_MSG_ID_ODOMETRY, self.mavlink.MAVLINK_MSG_ID_ATT_POS_MOCAP]
        self._signed_ids = frozenset(signed)
        self._wanted_ids = frozenset((self.mavlink.MAVLINK_MSG_ID_COMMAND_LONG, self.mavlink.MAVLINK_MSG_ID_ODOMETRY,
                                      self.mavlink.MAVLINK_MSG_ID_ATT_POS_MOCAP))  # what _checked_event acts on
        self.mav = self.mavlink.MAVLink(self.endpoint, self.system_id, self.component_id)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = max(signing_now(), self.signing.tx_timestamp + 1)
        self.warnings: list[str] = []
        if key is None:
            self.warnings.append("MAVLink commands are not authenticated (no --key): anyone on this link can arm")
        if self.allowed_senders is None:
            self.warnings.append("MAVLink commands are accepted from any system id (no --ground-system)")
        if not self.endpoint.fixed_peer:
            self.warnings.append(
                "udpin without --peer: thruster commands and replies go to " + (
                    "the sender of the last valid signed message" if key is not None else
                    "the first sender of an accepted message, for good (no key: nothing else can be trusted)"))
        if self.signing is not None and self.signing.lost:
            self.warnings.append(f"ARM refused for this run: {self.signing.arm_refusal()}")
        self._queued: list = []  # events taken from the socket while the loop waited (``wait``)
        self._queued_commands = 0
        self.states = StampOrder(RESYNC_S, restart_jump=10_000_000)
        self._mocap = _MocapDiff()
        self._lock = threading.Lock()
        self._last_heartbeat = 0.0
        self._stamp = 0
        self.heartbeat_period_s = 1.0
        self._commands_this_poll = 0

    def _new_parser(self):
        parser = self.mavlink.MAVLink(None)
        parser.robust_parsing = True
        return parser

    # ------------------------------------------------------------------ in
    def poll(self) -> list:
        """Commands first, then states: what ``wait`` queued, then at most MAX_DATAGRAMS_PER_POLL datagrams or
        POLL_BUDGET_S more."""
        self._drain(MAX_DATAGRAMS_PER_POLL, POLL_BUDGET_S)
        events, self._queued, self._queued_commands = self._queued, [], 0
        self._commands_this_poll = 0
        return [e for e in events if not isinstance(e, StateSample)] + [e for e in events if isinstance(e, StateSample)]

    def wait(self, timeout: float, stop) -> bool:
        """Read the socket until ``timeout`` passes: the kernel's buffer never fills between two cycles, however
        fast a flood comes. True as soon as a command is queued."""
        if not self.datagrams:
            return super().wait(timeout, stop)
        end = time.monotonic() + timeout
        while not stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                break
            if self.endpoint.readable(min(left, 0.05)):
                self._drain(MAX_DATAGRAMS_PER_POLL, POLL_BUDGET_S, count_budget=False)
                if self._queued_commands:
                    return True
        return self._queued_commands > 0

    def _drain(self, max_datagrams: int, budget_s: float, count_budget: bool = True) -> None:
        t_end = time.thread_time() + budget_s  # the loop thread's CPU time (see POLL_BUDGET_S)
        k = handled = 0  # datagrams read from the socket / datagrams parsed (a batch's leftovers are read already)
        while k < max_datagrams:
            if handled and time.thread_time() > t_end:
                if count_budget:
                    self.count("poll_budget_exhausted")
                break
            try:
                got, empty, n, budget_hit = self.endpoint.recv_nonempty(max_datagrams - k, t_end)
            except Exception as exc:  # noqa: BLE001 - socket errors: counted, not fatal
                self.count("link_errors", str(exc))
                break
            k += n
            if empty:
                self.counters["empty_datagrams"] += empty
            if getattr(self.endpoint, "too_long", 0):
                self.counters["datagrams_too_long"] += self.endpoint.too_long
                self.endpoint.too_long = 0
            if got is None:
                if budget_hit and count_budget:
                    self.count("poll_budget_exhausted")
                break
            data, t_rx, addr = got
            handled += 1
            msgs = self._parse_datagram(data) if self.datagrams else self._parse_stream(data)
            for msg in msgs:
                ev = self._checked_event(msg, t_rx, addr)
                if ev is None:
                    continue
                if isinstance(ev, StateSample):
                    states = [e for e in self._queued if isinstance(e, StateSample)]
                    if len(states) >= MAX_QUEUED_STATES:  # only the newest is flown: drop the oldest queued
                        self._queued.remove(states[0])
                        self.count("states_superseded")
                else:
                    self._queued_commands += 1
                self._queued.append(ev)

    def _parse_stream(self, data: bytes) -> list:
        try:
            return self._stream_parser.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds on garbage
            self.count("frames_rejected", f"undecodable bytes: {exc}")
            return []

    def _frame_at(self, data: bytes, i: int) -> tuple[int, int]:
        """(length, message id) of the MAVLink frame a header at ``i`` declares, or (0, -1) when the bytes there
        cannot start a frame of our dialect: wrong magic, undefined incompatibility flags, an unknown message id, or
        a frame that would run past the datagram. O(1): random bytes are rejected here, never fed to the parser
        byte by byte (a flood of 100 such 8 KB datagrams a second held the loop past its period)."""
        n = len(data)
        if data[i] == 0xFD and i + 10 <= n:
            inc = data[i + 2]
            size, msgid = 12 + data[i + 1] + (13 if inc & 0x01 else 0), int.from_bytes(data[i + 7:i + 10], "little")
            ok = inc in (0, 1)
        elif data[i] == 0xFE and i + 6 <= n:
            size, msgid, ok = 8 + data[i + 1], data[i + 5], True
        else:
            return 0, -1
        return (size, msgid) if ok and msgid in self._known_ids and i + size <= n else (0, -1)

    def _parse_datagram(self, data: bytes) -> list:
        """Every message of one datagram that the link acts on, each frame found by its header and parsed on its
        own.

        A MAVLink datagram is whole frames back to back from its first byte: one that does not start with a
        magic byte is not MAVLink and is dropped unread (random datagrams, O(1) each). Frames of messages the
        link does not act on (HEARTBEAT and the rest) are passed over on their header alone (their declared
        length), never decoded. Bytes that cannot start a frame (a stray magic byte or a truncated frame in
        front of a real one) are skipped to the next magic byte, so they never swallow a genuine DISARM behind
        them, at most MAX_SKIPS_PER_DATAGRAM times. With a key, a command (or, with sign_state, a state) whose
        signature does not check out on its raw bytes is rejected before it is decoded. At most
        MAX_FRAMES_PER_DATAGRAM frames are decoded."""
        out: list = []
        n = len(data)
        if not data or data[0] not in (0xFD, 0xFE):
            self.count("frames_rejected", "datagram does not start with a MAVLink frame")
            return out
        i, frames, skips, passed = 0, 0, 0, 0
        while i < n:
            size, msgid = self._frame_at(data, i)
            if size and msgid in self._wanted_ids:
                msgs = self._decode_frame(data[i:i + size], msgid)
                if msgs is not None:
                    out += msgs
                    frames += 1
                    i += size
                    if frames >= MAX_FRAMES_PER_DATAGRAM and i < n:
                        self.count("frames_rejected", f"datagram holds more than {MAX_FRAMES_PER_DATAGRAM} frames")
                        return out
                    continue
            elif size:  # a frame the link does not act on (HEARTBEAT, telemetry): passed over on its header
                passed += 1
                if passed > MAX_PASSED_PER_DATAGRAM:
                    self.count("frames_rejected", f"datagram holds more than {MAX_PASSED_PER_DATAGRAM} other frames")
                    return out
                i += size
                continue
            else:
                skips += 1
                if skips > MAX_SKIPS_PER_DATAGRAM:
                    self.count("frames_rejected", "datagram: too much that is not a frame")
                    return out
            nxt = [k for k in (data.find(b"\xfd", i + 1), data.find(b"\xfe", i + 1)) if k >= 0]
            i = min(nxt) if nxt else n
        if skips:
            self.count("frames_rejected", "datagram: bytes that are not a frame (skipped)")
        return out

    def _decode_frame(self, frame: bytes, msgid: int):
        """The messages of one structurally whole frame (a list, empty when the link rejects it on its raw
        bytes), or None when the parser does not take it (bad CRC: not a frame after all)."""
        if self.key is not None:
            if msgid in self._signed_ids and not verify_signature(self.key, frame)[0]:
                self.count("unsigned_rejected", f"message {msgid}: unsigned or bad signature")
                self.count("frames_rejected", f"message {msgid}: unsigned or bad signature")
                return []
        parser = self._new_parser()
        try:
            msgs = parser.parse_buffer(frame) or []
        except Exception:  # noqa: BLE001 - pymavlink raises many kinds on garbage
            return None
        if parser.buf_len() or any(m.get_type() == "BAD_DATA" for m in msgs) or not msgs:
            return None
        return msgs

    def _checked_event(self, msg, t_rx: float, addr=None):
        """The event (or None) after the link checks; counts every rejection. Only a sender that proved itself
        moves the output peer (``_move_peer``)."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.count("frames_rejected", getattr(msg, "reason", "bad data"))
            return None
        is_command = kind == "COMMAND_LONG"
        is_state = kind in ("ODOMETRY", "ATT_POS_MOCAP")
        signed_ok = False
        if self.key is not None and (is_command or (is_state and self.sign_state)):
            buf = bytes(msg.get_msgbuf())
            ok, link_id, ts = verify_signature(self.key, buf)
            if not ok:
                self.count("unsigned_rejected", f"{kind}: unsigned or bad signature")
                self.count("frames_rejected", f"{kind}: unsigned or bad signature")
                return None
            fresh, why = self.signing.accept(link_id, msg.get_srcSystem(), msg.get_srcComponent(), ts)
            if not fresh:
                self.count("replays_rejected", f"{kind}: {why}")
                self.count("frames_rejected", f"{kind}: {why}")
                return None
            signed_ok = True
        stop = is_command and msg.command == CMD_ARM_DISARM and msg.param1 == 0.0
        if is_command:
            if msg.target_system != self.system_id or msg.target_component not in (self.component_id, 0):
                self.count("foreign_target", f"COMMAND_LONG for {msg.target_system}/{msg.target_component}")
                return None
            if self.allowed_senders is not None and msg.get_srcSystem() not in self.allowed_senders:
                self.count("foreign_sender", f"COMMAND_LONG from system {msg.get_srcSystem()}")
                return None
            self._commands_this_poll += 1
            if self._commands_this_poll > MAX_COMMANDS_PER_POLL and not stop:  # a stop is never rate-limited
                self.count("commands_throttled")
                return None
            if signed_ok and not stop:
                # Saved before the command can act. A stop is not saved (a replayed DISARM is safe, and a slow
                # or failing disk must not delay it); a failed save refuses an ARM, loudly, but drops nothing.
                try:
                    self.signing.save()
                except OSError as exc:
                    self.count("state_save_failed", f"replay state not saved: {exc}")
        if not (is_command or is_state):
            return None  # HEARTBEAT and the rest: never a reason to send anyone the thrusters' stream
        if is_command and addr is not None:  # passed every check: its ACK (even UNSUPPORTED) must reach the sender
            self._move_peer(addr, signed_ok)
        try:
            ev = self._event(kind, msg, t_rx)
            if is_state and addr is not None and ev is not None:  # a state only once its content passed too
                self._move_peer(addr, signed_ok)
            if isinstance(ev, ArmRequest) and ev.arm and self.signing is not None:
                ev.refused = self.signing.arm_refusal()
            return ev
        except (ValueError, TypeError, IndexError) as exc:
            self.count("frames_rejected", f"{kind}: {exc}")
            return None

    def _move_peer(self, addr, authenticated: bool) -> None:
        """Where thruster commands and replies go. A fixed peer (udpout, ``peer``) never moves. With a key, only a
        message with a valid signature that is not a replay moves it: unsigned traffic (HEARTBEAT, unsigned
        states) from anyone never does. Without a key nothing can be told apart, so the first sender of an
        accepted message keeps it for good (a later stranger cannot take the thrusters' stream away)."""
        if self.endpoint.fixed_peer:
            return
        if self.key is not None:
            if authenticated:
                self.endpoint.accept_peer(addr)
        elif self.endpoint.peer is None:
            self.endpoint.accept_peer(addr)

    def _fresh_stamp(self, stamp: int, t_rx: float) -> bool:
        """States whose time_usec goes backwards are old: dropped (the shared rule, ``StampOrder``). A jump back
        of more than 10 s (a restarted source), or any stamp once no state has been accepted for RESYNC_S (a
        forged future stamp must not hold the real stream out for long), starts over."""
        last = self.states.last
        if not self.states.newer(stamp, t_rx):
            self.count("old_states_dropped", f"time_usec {stamp} after {last}")
            return False
        return True

    def _quat(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if not np.isfinite(q).all() or abs(float(np.linalg.norm(q)) - 1.0) > 0.05:
            raise ValueError("attitude quaternion not unit")
        return q

    def _event(self, kind: str, msg, t_rx: float):
        if kind == "ODOMETRY":
            if msg.frame_id != MAV_FRAME_LOCAL_FRD or msg.child_frame_id not in (MAV_FRAME_LOCAL_FRD,
                                                                                 MAV_FRAME_BODY_FRD):
                raise ValueError(f"frame_id {msg.frame_id} / child_frame_id {msg.child_frame_id}: expected "
                                 f"MAV_FRAME_LOCAL_FRD ({MAV_FRAME_LOCAL_FRD}) / LOCAL_FRD or BODY_FRD")
            fields = np.array([msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed,
                               msg.yawspeed], dtype=np.float64)
            if not np.isfinite(fields).all():
                raise ValueError("non-finite ODOMETRY field")
            q = self._quat(msg.q)
            pos, vel, rate = fields[:3], fields[3:6], fields[6:]
            if self.dof == 3:
                # The planar robot ignores z, vz, roll and pitch: a source that reports them wildly is broken.
                lim = PLANAR_LIMITS
                tilt = 2.0 * math.asin(min(1.0, math.hypot(q[1], q[2]) / float(np.linalg.norm(q))))
                if abs(pos[2]) > lim["z"] or abs(vel[2]) > lim["vz"] or tilt > lim["tilt"] \
                        or max(abs(rate[0]), abs(rate[1])) > lim["roll_pitch_rate"]:
                    raise ValueError(f"3-DOF state out of plane (z {pos[2]:.3g} m, vz {vel[2]:.3g} m/s, tilt "
                                     f"{tilt:.3g} rad, roll/pitch rate {max(abs(rate[0]), abs(rate[1])):.3g} rad/s)")
            if msg.child_frame_id == MAV_FRAME_BODY_FRD:
                vel = _rotate(q, vel)
            if not self._fresh_stamp(int(msg.time_usec), t_rx):
                return None
            return self._sample(pos, q, vel, rate, msg.time_usec, t_rx)
        if kind == "ATT_POS_MOCAP":
            pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
            if not np.isfinite(pos).all():
                raise ValueError("non-finite ATT_POS_MOCAP position")
            q = self._quat(msg.q)
            if not self._fresh_stamp(int(msg.time_usec), t_rx):
                return None
            # Velocities by differences over the samples' *arrival* times: the sender's stamps are not trusted.
            vel, rate = self._mocap.update(t_rx, pos, q)
            if vel is None:
                return None
            return self._sample(pos, q, vel, rate, msg.time_usec, t_rx)
        if kind == "COMMAND_LONG":
            token = (msg.command, msg.get_srcSystem(), msg.get_srcComponent())
            if msg.command == CMD_ARM_DISARM:
                if msg.param1 not in (0.0, 1.0):
                    self.reply(token, False, f"arm/disarm param1 must be 1 or 0, got {msg.param1:g}")
                    return None
                return ArmRequest(msg.param1 == 1.0, token)
            if msg.command == CMD_SET_MISSION:
                emb = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5)
                task = None if msg.param6 < 0 or not math.isfinite(msg.param6) else int(msg.param6)
                return MissionRequest(embedding=emb, task_index=task, token=token)
            if msg.command == CMD_GO_TO_PHASE:
                if not math.isfinite(msg.param1):
                    self.reply(token, False, "phase index is not finite")
                    return None
                return MissionRequest(phase_index=int(msg.param1), token=token)
            self.reply(token, None, f"command {msg.command} is not supported")
            return None
        return None

    def _sample(self, pos, q, vel, rate, stamp, t_rx) -> StateSample:
        t_src = stamp * 1e-6 if self.clock_synced else None
        if self.dof == 3:
            return StateSample(pos[:2], quat_yaw(q), vel[:2], rate[2:3], stamp, t_rx, t_src)
        return StateSample(pos, q, vel, rate, stamp, t_rx, t_src)

    # ------------------------------------------------------------------ out
    def send_command(self, command: np.ndarray, stamp: int | None = None) -> None:
        controls = [0.0] * 8
        controls[: self.n] = [float(c) for c in command]
        with self._lock:
            try:
                self.mav.set_actuator_control_target_send(int(stamp if stamp is not None else self._stamp), 0,
                                                          self.target_system, 0, controls)
            except OSError as exc:
                self.count("link_errors", f"send failed: {exc}")

    def set_stamp(self, stamp) -> None:
        self._stamp = int(stamp)

    def send_status(self, status: dict) -> None:
        now = time.monotonic()
        e = self.enums
        with self._lock:
            try:
                cmd = status.get("command")
                if cmd is not None:
                    act = [0.0] * 32
                    act[: len(cmd)] = [float(c) for c in cmd]
                    self.mav.actuator_output_status_send(int(time.time() * 1e6), (1 << len(cmd)) - 1, act)
                if now - self._last_heartbeat >= self.heartbeat_period_s:
                    self._last_heartbeat = now
                    armed = status.get("armed", False)
                    mode = e.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (e.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
                    if not armed:
                        sys_status = e.MAV_STATE_STANDBY
                    elif status.get("safe"):
                        sys_status = e.MAV_STATE_CRITICAL
                    else:
                        sys_status = e.MAV_STATE_ACTIVE
                    self.mav.heartbeat_send(e.MAV_TYPE_SPACECRAFT_ORBITER, e.MAV_AUTOPILOT_GENERIC, mode,
                                            int(status.get("phase", 0)), sys_status)
                    if self.signing is not None:
                        self.signing.tx_timestamp = self.mav.signing.timestamp
            except OSError as exc:
                self.count("link_errors", f"send failed: {exc}")

    def reply(self, token, accepted: bool | None, reason: str = "") -> None:
        """COMMAND_ACK: accepted, denied, or (accepted None) unsupported."""
        if token is None:
            return
        command, sysid, compid = token
        e = self.enums
        result = e.MAV_RESULT_ACCEPTED if accepted else (e.MAV_RESULT_UNSUPPORTED if accepted is None
                                                         else e.MAV_RESULT_DENIED)
        with self._lock:
            try:
                self.mav.command_ack_send(command, result, 0, 0, sysid, compid)
                if not accepted and reason:
                    self.mav.statustext_send(e.MAV_SEVERITY_WARNING, f"denied: {reason}"[:50].encode())
            except OSError as exc:
                self.count("link_errors", f"send failed: {exc}")

    def text(self, message: str, severity: int = 6) -> None:
        with self._lock:
            try:
                self.mav.statustext_send(severity, message[:50].encode())
            except OSError:
                self.count("link_errors")

    def close(self) -> None:
        if self.signing is not None:
            self.signing.tx_timestamp = max(self.signing.tx_timestamp, self.mav.signing.timestamp)
            try:
                self.signing.save()
            except OSError:
                pass
        try:
            self.endpoint.close()
        except Exception:  # noqa: BLE001
            pass
