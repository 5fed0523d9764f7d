"""The MAVLink link's endpoints: a UDP socket read datagram by datagram with each one's kernel arrival time
(``_UdpEndpoint``, Linux ``recvmmsg`` batches through ``_RecvMmsg``), or a pymavlink byte stream (serial, TCP:
``_StreamEndpoint``). Where the output goes is the transport's rule (``MavlinkTransport._move_peer``); an endpoint
only keeps the peer it is given.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from hypergnc.links import LinkConfigError, LinkUnavailable


def _parse_udp_url(url: str) -> tuple[str, str, int] | None:
    """(mode, host, port) for udpin:/udp:/udpout: URLs, else None."""
    for prefix, mode in (("udpin:", "in"), ("udp:", "in"), ("udpout:", "out")):
        if url.startswith(prefix):
            host, _, port = url[len(prefix):].rpartition(":")
            try:
                return mode, host or "0.0.0.0", int(port)
            except ValueError:
                raise LinkConfigError(f"MAVLink URL {url!r}: the port must be a number") from None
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
        raise LinkConfigError(f"peer {text!r}: expected HOST:PORT") from None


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
            raise LinkUnavailable(f"cannot open MAVLink UDP {mode} {host}:{port} ({exc})") from None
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
                anc = []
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
    """Any other pymavlink URL (serial, TCP; ``conn`` its pymavlink connection): a byte stream; arrival time is the
    read time."""

    def __init__(self, conn) -> None:
        self.conn = conn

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
