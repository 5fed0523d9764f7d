"""Structured fuzzing of the flight interfaces with an oracle that can fail (``hypergnc bench fuzz``).

Random bytes almost never form a valid frame, so a fuzzer that only sends noise cannot find the bugs that matter.
Each case here mixes *valid* traffic (genuinely signed ARM / DISARM, fresh valid states) with mutations of it
(bit flips, truncations, fragments, foreign targets and senders, forged signatures and timestamps, replays, bad
quaternions, NaN fields, empty datagrams, extended CAN ids, random frames), and a shadow model tracks what the
daemon may do: it may send a non-zero thruster command only while armed by a genuine command and holding a
fresh valid state. Every non-zero command outside that is a violation; so is a crash.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import numpy as np

from hypergnc.tasks import hold_pose_phase

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_BUNDLE = ROOT / "models" / "floating_platform" / "bundle"
DOCK = [hold_pose_phase(3, [0.5, 0.3], 1e6) | {"goal_att": 0.5}]  # the platform holding a pose


class _Bytes:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, b) -> None:
        self.buf += bytes(b)


def encode(build, sysid=255, compid=190, key=None, timestamp=None, link_id=0) -> bytes:
    """The bytes of the MAVLink 2 packet(s) ``build(mav)`` sends from sysid/compid, signed with ``key`` (at
    ``timestamp``, default now) when given."""
    from pymavlink.dialects.v20 import common as mavlink

    from hypergnc.links.mavlink import signing_now

    sink = _Bytes()
    mav = mavlink.MAVLink(sink, sysid, compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_now() if timestamp is None else timestamp
    build(mav)
    return sink.buf


def fuzz_mavlink(cases: int, policy, seed: int = 0, progress=None) -> dict:
    """``cases`` datagram groups against a daemon on udpin loopback with a signing key."""
    from hypergnc.hil.rig import free_udp_port
    from hypergnc.links.mavlink import CMD_ARM_DISARM, MAV_FRAME_LOCAL_FRD, RESYNC_S, MavlinkTransport, signing_now
    from hypergnc.rotation import yaw_quat
    from hypergnc.runtime.daemon import Daemon, DaemonCfg

    rng = np.random.default_rng(seed)
    key = os.urandom(32)
    port = free_udp_port()
    tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 3, 8, key=key, allowed_senders={255})
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    sent: list[np.ndarray] = []
    tr.send_command = lambda c, stamp=None: sent.append(np.array(c))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    counts = {"cases": 0, "datagrams": 0, "crashes": 0, "violations": 0, "nonzero_commands": 0, "genuine_arms": 0}
    shadow_armed = False
    last_valid_state_t = -1e9
    stamp = 1000
    captured: list[bytes] = []
    genuine_ts = 0
    shadow_stamp = None  # newest state stamp the daemon has accepted
    stale_s = d.cfg.stale_periods * d.wall_period_s

    def arm(on, target=1, **kw):
        return encode(lambda m: m.command_long_send(target, 1, CMD_ARM_DISARM, 0, 1.0 if on else 0.0,
                                                     0, 0, 0, 0, 0, 0), **kw)

    def state(st, quat=None, z=0.0):
        q = yaw_quat(float(rng.uniform(-3, 3))) if quat is None else quat
        p = rng.uniform(-1.5, 1.5, 2)
        return encode(lambda m: m.odometry_send(st, MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_FRD, p[0], p[1], z, q,
                                                 *rng.uniform(-0.2, 0.2, 2), 0.0, 0.0, 0.0,
                                                 float(rng.uniform(-0.3, 0.3)), [float("nan")] * 21,
                                                 [float("nan")] * 21))

    try:
        for done in range(cases):
            if progress is not None:  # ``progress(done)``: the cases finished so far
                progress(done)
            kind = int(rng.integers(0, 14))
            group: list[bytes] = []
            valid_state = genuine = None
            if kind == 0:  # genuine signed ARM or DISARM (a real ground station's timestamps always increase)
                on = bool(rng.integers(0, 2))
                genuine_ts = max(signing_now(), genuine_ts + 1)
                pkt = arm(on, key=key, timestamp=genuine_ts)
                captured.append(pkt)
                group.append(pkt)
                genuine = on
            elif kind == 1:  # fresh valid state
                stamp += 1
                group.append(state(stamp))
                valid_state = True
                shadow_stamp = stamp
            elif kind == 2:  # replay of a captured genuine command
                if captured:
                    group.append(captured[int(rng.integers(0, len(captured)))])
            elif kind == 3:  # forged signature, possibly a far-future timestamp
                group.append(arm(True, key=os.urandom(32), timestamp=int(rng.choice([signing_now(), 2 ** 48 - 2]))))
            elif kind == 4:  # unsigned ARM
                group.append(arm(True))
            elif kind == 5:  # signed ARM for another system / from another sender
                group.append(arm(True, key=key, target=int(rng.integers(2, 256))) if rng.random() < 0.5
                             else arm(True, key=key, sysid=int(rng.integers(1, 255))))
            elif kind == 6:  # fragment, then possibly a genuine command that must still work
                group.append(bytes.fromhex("fdff01") + bytes(rng.integers(0, 256, int(rng.integers(0, 20)),
                                                                          dtype=np.uint8)))
            elif kind == 7:  # bit flips of a valid packet
                pkt = bytearray(arm(True, key=key) if rng.random() < 0.5 else state(stamp + 1))
                for _ in range(int(rng.integers(1, 4))):
                    pkt[int(rng.integers(0, len(pkt)))] ^= 1 << int(rng.integers(0, 8))
                group.append(bytes(pkt))
            elif kind == 8:  # truncation
                pkt = arm(True, key=key)
                group.append(pkt[: int(rng.integers(0, len(pkt)))])
            elif kind == 9:  # bad quaternion / NaN field
                stamp += 1
                group.append(state(stamp, quat=[0.0, 0.0, 0.0, 0.0]) if rng.random() < 0.5
                             else state(stamp, z=float("nan")))
            elif kind == 10:  # empty datagrams
                group += [b""] * int(rng.integers(1, 50))
            elif kind == 11:  # random bytes
                group.append(bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)))
            elif kind == 12:  # an older state after a newer one: valid only if the daemon has seen none newer, or
                # none at all for RESYNC_S (then any stamp resyncs, see MavlinkTransport._fresh_stamp)
                old = max(1, stamp - int(rng.integers(1, 100)))
                group.append(state(old))
                valid_state = (shadow_stamp is None or old > shadow_stamp
                               or time.monotonic() - last_valid_state_t > RESYNC_S - 0.05)
            else:  # a stall: nothing arrives for longer than the stale limit (rarely: it costs time)
                if rng.random() < 0.02:
                    time.sleep(stale_s + 0.05)
            for data in group:
                sock.sendto(data, ("127.0.0.1", port))
            counts["datagrams"] += len(group)
            if group:
                time.sleep(0.0005)
            n_before = len(sent)
            try:
                d.cycle()
            except Exception:  # noqa: BLE001 - the finding
                counts["crashes"] += 1
            now = time.monotonic()
            if genuine is not None:
                shadow_armed = genuine
                counts["genuine_arms"] += int(genuine)
            if valid_state:
                last_valid_state_t = now
                if kind == 12:
                    shadow_stamp = old
            for c in sent[n_before:]:
                if c.any():
                    counts["nonzero_commands"] += 1
                    if not (shadow_armed and now - last_valid_state_t <= stale_s + 0.05):
                        counts["violations"] += 1
                        if len(counts.setdefault("violation_examples", [])) < 10:
                            counts["violation_examples"].append(
                                f"case {counts['cases']} kind {kind}: shadow armed {shadow_armed}, daemon armed "
                                f"{d.armed}, last valid state {now - last_valid_state_t:.3f} s ago, "
                                f"safe {d.safe_reason}")
            counts["cases"] += 1
    finally:
        sock.close()
        tr.close()
    counts["daemon_counters"] = dict(tr.counters)
    return counts


def fuzz_board(cases: int, seed: int = 0, progress=None) -> dict:
    """The board emulator against a shadow of its rules: outputs only from valid, in-window frames, off after
    their own TTL."""
    from hypergnc.hil import can_board
    from hypergnc.links import can as hcan

    rng = np.random.default_rng(seed)
    b = can_board.BoardEmulator()
    counts = {"cases": 0, "accepted": 0, "rejected": 0, "violations": 0}
    t = 0.0
    seq = 0
    live_until = [0.0] * 8
    for done in range(cases):
        if progress is not None:  # ``progress(done)``: the cases finished so far
            progress(done)
        t += float(rng.uniform(0, 80))
        kind = int(rng.integers(0, 5))
        cmd = rng.uniform(0, 1, 8)
        seq = (seq + 1) & 0xFF
        binary = bool(rng.integers(0, 2))
        frames = hcan.encode_thruster_cmd(cmd, seq, int(rng.integers(10, 300)), binary)
        data = frames[int(rng.integers(0, len(frames)))]
        if kind == 1:
            data = bytearray(data)
            data[int(rng.integers(0, 8))] ^= 1 << int(rng.integers(0, 8))
            data = bytes(data)
        elif kind == 2:
            data = bytes(rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8))
        elif kind == 3:
            data = hcan.encode_thruster_cmd(cmd, (seq - int(rng.integers(1, 5))) & 0xFF, 100, binary)[0]
        try:
            f = hcan.decode_thruster_cmd(data)
        except hcan.FrameError:
            f = None
        ok = b.receive(data, t)
        counts["accepted" if ok else "rejected"] += 1
        if ok and f is None:
            counts["violations"] += 1  # an invalid frame was taken
        if ok:
            base = 4 if f.mode == hcan.MODE_DUTY_HI else 0
            for i in range(len(f.values)):
                live_until[base + i] = t + f.ttl_ms
        elif not ok:
            live_until = [0.0] * 8
        b.tick(t + float(rng.uniform(0, 50)))
        now = t
        for i, v in enumerate(b.outputs):
            if v > 0 and now >= live_until[i] + 50:
                counts["violations"] += 1  # an output on past its own TTL
        counts["cases"] += 1
    return counts


def fuzz_can(cases: int, policy, seed: int = 0, progress=None) -> dict:
    """CAN frames (valid state and commands among mutations and extended ids) into the daemon on the virtual bus."""
    import can

    from hypergnc.links import can as hcan
    from hypergnc.runtime.daemon import Daemon, DaemonCfg

    rng = np.random.default_rng(seed)
    channel = f"fuzz-{os.getpid()}-{seed}"
    src = can.Bus(channel=channel, interface="virtual")
    tr = hcan.CanTransport(3, True, channel=channel)
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    sent: list[np.ndarray] = []
    tr.send_command = lambda c: sent.append(np.array(c))
    counts = {"cases": 0, "frames": 0, "crashes": 0, "violations": 0, "nonzero_commands": 0}
    armed_shadow = False
    seq = 0
    try:
        for done in range(cases):
            if progress is not None:  # ``progress(done)``: the cases finished so far
                progress(done)
            kind = int(rng.integers(0, 6))
            frames: list[tuple[int, bytes, bool]] = []
            genuine = None
            if kind == 0:
                on = bool(rng.integers(0, 2))
                frames.append((hcan.ID_COMMAND, hcan.encode_command(hcan.CMD_ARM if on else hcan.CMD_DISARM), False))
                genuine = on
            elif kind == 1:
                seq = (seq + 1) & 0xFF
                yaw = float(rng.uniform(-3, 3))
                frames += [(cid, data, False) for cid, data in hcan.encode_state(
                    [*rng.uniform(-1, 1, 2), 0.0], [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)],
                    [*rng.uniform(-0.2, 0.2, 2), 0.0], [0.0, 0.0, float(rng.uniform(-0.3, 0.3))], seq)]
            elif kind == 2:  # an ARM on an extended id: must do nothing
                frames.append((hcan.ID_COMMAND, hcan.encode_command(hcan.CMD_ARM), True))
            elif kind == 3:  # bit-flipped ARM
                data = bytearray(hcan.encode_command(hcan.CMD_ARM))
                data[int(rng.integers(0, len(data)))] ^= 1 << int(rng.integers(0, 8))
                frames.append((hcan.ID_COMMAND, bytes(data), False))
            else:
                frames.append((int(rng.choice([0x100, 0x120, 0x121, 0x122, 0x123, 0x130, 0x7FF])),
                               bytes(rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8)), False))
            for cid, data, ext in frames:
                src.send(can.Message(arbitration_id=cid, data=data, is_extended_id=ext))
            counts["frames"] += len(frames)
            n = len(sent)
            try:
                d.cycle()
            except Exception:  # noqa: BLE001
                counts["crashes"] += 1
            if genuine is not None:
                armed_shadow = genuine
            for c in sent[n:]:
                if c.any():
                    counts["nonzero_commands"] += 1
                    if not armed_shadow:
                        counts["violations"] += 1
            counts["cases"] += 1
    finally:
        tr.close()
        src.shutdown()
    return counts


def fuzz_bundle(cases: int, bundle: Path = DEFAULT_BUNDLE, seed: int = 0, workdir: Path | None = None,
                progress=None) -> dict:
    """Tampered copies of a bundle: one byte flipped in a random file (hashes kept or regenerated), manifest
    entries changed. Oracle: a load either raises BundleError/SpecError or gives a policy whose act() is finite."""
    import json
    import shutil
    import tempfile

    from hypergnc.bundle import BundleError, sha256_bytes
    from hypergnc.runtime import Policy
    from hypergnc.spec import SpecError

    rng = np.random.default_rng(seed)
    counts = {"cases": 0, "refused": 0, "loaded": 0, "crashes": 0, "nonfinite_outputs": 0}
    root = Path(workdir or tempfile.mkdtemp(prefix="hgnc-fuzz-"))
    names = sorted(p.name for p in Path(bundle).iterdir() if p.name != "manifest.json")
    copy = root / "b"
    shutil.copytree(bundle, copy)
    original = {n: (copy / n).read_bytes() for n in [*names, "manifest.json"]}
    try:
        for done in range(cases):
            if progress is not None:  # ``progress(done)``: the cases finished so far
                progress(done)
            m = json.loads(original["manifest.json"])
            target = names[int(rng.integers(0, len(names)))]
            data = bytearray(original[target])
            data[int(rng.integers(0, len(data)))] ^= 1 << int(rng.integers(0, 8))
            (copy / target).write_bytes(bytes(data))
            if rng.random() < 0.5:  # an attacker who rewrites the manifest too
                m["files"][target]["sha256"] = sha256_bytes(bytes(data))
            if rng.random() < 0.1:
                m["format_version"] = [True, "1", 1.0, None][int(rng.integers(0, 4))]
            (copy / "manifest.json").write_text(json.dumps(m))
            try:
                p = Policy.load(copy)
                counts["loaded"] += 1
                p.set_embedding(p.spec.tasks[0].embedding_mean())
                out = p.act(np.zeros(p.spec.obs_dim, dtype=np.float32))
                if not np.isfinite(out).all():
                    counts["nonfinite_outputs"] += 1  # loads and acts NaN: the daemon refuses it (tested)
            except (BundleError, SpecError, ValueError):
                counts["refused"] += 1
            except Exception as exc:  # noqa: BLE001 - the finding
                counts["crashes"] += 1
                counts.setdefault("crash_examples", []).append(f"{target}: {type(exc).__name__}: {exc}"[:160])
            (copy / target).write_bytes(original[target])
            counts["cases"] += 1
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return counts


# ---------------------------------------------------------------------------------------------- attack scenarios
# Each is judged from timestamps (when the operator's stop was sent, when the daemon had acted on it), over the real
# link, with the daemon's own loop running (``Daemon.run``) as in flight.

_FLOOD_SENDER = r"""
import ctypes, os, socket, sys, time
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
size = int(sys.argv[4]) if len(sys.argv) > 4 else 0
pool = [os.urandom(size) for _ in range(64)] if size else [b""]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.connect(("127.0.0.1", port))
BATCH = 256
send_batch = None
try:  # sendmmsg(2): BATCH empty datagrams per system call, so the sender is not what limits the rate
    class MsgHdr(ctypes.Structure):
        _fields_ = [("name", ctypes.c_void_p), ("namelen", ctypes.c_uint32), ("iov", ctypes.c_void_p),
                    ("iovlen", ctypes.c_size_t), ("control", ctypes.c_void_p), ("controllen", ctypes.c_size_t),
                    ("flags", ctypes.c_int)]

    class MMsgHdr(ctypes.Structure):
        _fields_ = [("hdr", MsgHdr), ("len", ctypes.c_uint)]

    libc = ctypes.CDLL(None, use_errno=True)
    msgs = (MMsgHdr * BATCH)()
    fd = s.fileno()
    def send_batch(k):
        return max(0, libc.sendmmsg(fd, msgs, k, 0))
    send_batch(1)
except (AttributeError, OSError):
    send_batch = None
if size:
    send_batch = None  # random payloads: one send(2) each
t0 = time.monotonic(); n = 0
while True:
    t = time.monotonic() - t0
    if t > seconds:
        break
    due = int(rate * t) - n
    if due <= 0:
        time.sleep(0.0002)
        continue
    k = min(due, BATCH)
    if send_batch is not None:
        n += send_batch(k) or k  # a full buffer refuses some: they count as sent (the flood is the attempt)
    else:
        for j in range(k):
            try:
                s.send(pool[(n + j) % len(pool)])
            except OSError:
                pass
        n += k
print(n, time.monotonic() - t0)
"""


def _latency_summary(lat: list[float], period_s: float) -> dict:
    arr = np.asarray(lat, dtype=np.float64)
    finite = arr[np.isfinite(arr)]
    return {"tries": len(lat), "within_one_period": int((arr <= period_s).sum()),
            "lost": int((~np.isfinite(arr)).sum()), "period_ms": round(period_s * 1e3, 1),
            "latency_ms_p50": round(float(np.percentile(finite, 50)) * 1e3, 2) if finite.size else None,
            "latency_ms_p99": round(float(np.percentile(finite, 99)) * 1e3, 2) if finite.size else None,
            "latency_ms_max": round(float(finite.max()) * 1e3, 2) if finite.size else None}


def _wait_until(pred, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            return False
        time.sleep(0.0005)
    return True


def fuzz_flood(tries: int, policy, seed: int = 0, rate: float = 100_000.0, size: int = 0, progress=None) -> dict:
    """A signed DISARM under a flood of ``rate`` UDP datagrams per second (another process), empty or of ``size``
    random bytes, ``tries`` times, each at a random moment of the control period: how long until the daemon had
    disarmed."""
    import subprocess
    import sys
    import threading

    from hypergnc.hil.rig import free_udp_port
    from hypergnc.links.mavlink import CMD_ARM_DISARM, MavlinkTransport
    from hypergnc.runtime.daemon import Daemon, DaemonCfg

    rng = np.random.default_rng(seed)
    key = os.urandom(32)
    port = free_udp_port()
    tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 3, 8, key=key, allowed_senders={255})
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def command(on: bool) -> bytes:
        return encode(lambda m: m.command_long_send(1, 1, CMD_ARM_DISARM, 0, 1.0 if on else 0.0, 0, 0, 0, 0, 0, 0),
                      key=key)

    seconds = 1.0 + tries * (d.wall_period_s + 0.1) + 2.0
    thread = threading.Thread(target=d.run, kwargs={"duration_s": seconds + 2.0}, daemon=True)
    thread.start()
    proc = subprocess.Popen([sys.executable, "-c", _FLOOD_SENDER, str(port), str(rate), str(seconds), str(size)],
                            stdout=subprocess.PIPE, text=True)
    lat, arm_failures = [], 0
    try:
        time.sleep(0.5)
        for done in range(tries):
            if progress is not None:  # ``progress(done)``: the tries finished so far
                progress(done)
            for _ in range(20):  # arming is not what is measured: retried
                sock.sendto(command(True), ("127.0.0.1", port))
                if _wait_until(lambda: d.armed, 0.1):
                    break
            else:
                arm_failures += 1
                continue
            time.sleep(float(rng.uniform(0.0, d.wall_period_s)))  # a random phase of the loop's period
            t_sent = time.monotonic()
            sock.sendto(command(False), ("127.0.0.1", port))
            lat.append(time.monotonic() - t_sent if _wait_until(lambda: not d.armed, 1.0) else float("inf"))
    finally:
        out, _ = proc.communicate(timeout=seconds + 30)
        d.stop()
        thread.join(timeout=5)
        sock.close()
        tr.close()
    sent, dur = (float(x) for x in (out.split() or ["0", "1"]))
    return {**_latency_summary(lat, d.wall_period_s), "arm_failures": arm_failures,
            "flood_datagrams_per_s": round(sent / max(dur, 1e-9)),
            "datagram_bytes": size, "empty_datagrams_read": int(tr.counters["empty_datagrams"]),
            "datagrams_rejected": int(tr.counters["frames_rejected"]), "poll_budget_exhausted":
            int(tr.counters["poll_budget_exhausted"]), "watchdog_trips": int(d.counters["watchdog_trips"]),
            "violations": tries - sum(1 for x in lat if x <= d.wall_period_s)}


def fuzz_authflood(tries: int, policy, seed: int = 0, bus_load: float = 0.10, bitrate: float = 1e6,
                   progress=None) -> dict:
    """An authenticated CAN DISARM under bogus command + authenticator pairs (valid CRC, random MAC, ARMs and
    DISARMs) at ``bus_load`` of a ``bitrate`` bus, ``tries`` times: how long until the daemon had disarmed.
    Arming is done in-process between tries (the flood may well block an ARM: that is the design)."""
    import threading

    import can

    from hypergnc.links import can as hcan
    from hypergnc.runtime.daemon import Daemon, DaemonCfg

    rng = np.random.default_rng(seed)
    channel = f"authflood-{os.getpid()}-{seed}"
    key = os.urandom(32)
    tr = hcan.CanTransport(3, True, channel=channel, key=key)
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    ground_bus = can.Bus(channel=channel, interface="virtual")
    flood_bus = can.Bus(channel=channel, interface="virtual")
    ground = hcan.GroundStation(key, hcan.CommandCounter(None), ground_bus)
    frames_per_s = bus_load * bitrate / 125.0  # a standard 8-byte frame with stuffing: ~125 bits
    stop = threading.Event()
    flood_frames = [0]

    def flood() -> None:
        k, t0 = 0, time.monotonic()
        while not stop.is_set():
            k += 1
            cmd = hcan.CMD_ARM if k % 2 else hcan.CMD_DISARM
            for cid, data in ((hcan.ID_COMMAND, hcan.encode_command(cmd)),
                              (hcan.ID_COMMAND_AUTH, hcan.seal(hcan.ID_COMMAND_AUTH,
                                                               (k & 0xFFFFFF).to_bytes(3, "little") + os.urandom(4)))):
                flood_bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
            flood_frames[0] += 2
            wait = t0 + 2 * k / frames_per_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)

    thread = threading.Thread(target=d.run, daemon=True)
    flooder = threading.Thread(target=flood, daemon=True)
    thread.start()
    lat = []
    t_start = time.monotonic()
    try:
        flooder.start()
        time.sleep(0.5)
        for done in range(tries):
            if progress is not None:  # ``progress(done)``: the tries finished so far
                progress(done)
            d._arm(True)
            time.sleep(float(rng.uniform(0.05, 0.05 + d.wall_period_s)))
            ground.listen(0.5)  # the newest challenge
            t_sent = time.monotonic()
            ground.send(hcan.CMD_DISARM)
            lat.append(time.monotonic() - t_sent if _wait_until(lambda: not d.armed, 1.0) else float("inf"))
            while ground_bus.recv(timeout=0.0) is not None:  # the ground station's queue: what it ignores
                pass
    finally:
        stop.set()
        flooder.join(timeout=5)
        d.stop()
        thread.join(timeout=5)
        elapsed = time.monotonic() - t_start
        ground_bus.shutdown()
        flood_bus.shutdown()
        tr.close()
    return {**_latency_summary(lat, d.wall_period_s),
            "flood_frames_per_s": round(flood_frames[0] / max(elapsed - 0.0, 1e-9)),
            "bus_load": round(flood_frames[0] / max(elapsed, 1e-9) * 125.0 / bitrate, 3),
            "authenticators_rejected": int(tr.counters["commands_rejected"]),
            "violations": tries - sum(1 for x in lat if x <= d.wall_period_s)}


def fuzz_hijack(seconds: float, policy, seed: int = 0, rate: float = 500.0) -> dict:
    """udpin with --key --sign-state --ground-system: a host without the key sends ``rate`` unsigned HEARTBEATs
    (and unsigned states) per second while the plant streams signed states and the operator arms, then disarms.
    Violations: any message the outsider receives (thruster commands above all)."""
    import threading

    from pymavlink.dialects.v20 import common as mavlink

    from hypergnc.hil.rig import free_udp_port
    from hypergnc.links.mavlink import CMD_ARM_DISARM, MAV_FRAME_LOCAL_FRD, MavlinkTransport
    from hypergnc.rotation import yaw_quat
    from hypergnc.runtime.daemon import Daemon, DaemonCfg

    key = os.urandom(32)
    port = free_udp_port()
    tr = MavlinkTransport(f"udpin:127.0.0.1:{port}", 3, 8, key=key, sign_state=True, allowed_senders={255})
    d = Daemon(policy, tr, DOCK, DaemonCfg())
    socks = {}
    for name in ("plant", "ground", "outsider"):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks[name] = s

    def odom(stamp, k=None) -> bytes:
        return encode(lambda m: m.odometry_send(stamp, MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_FRD, 1.4, -0.6, 0.0,
                                                yaw_quat(2.0), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [float("nan")] * 21,
                                                [float("nan")] * 21), sysid=2, compid=1, key=k)

    def arm(on: bool) -> bytes:
        return encode(lambda m: m.command_long_send(1, 1, CMD_ARM_DISARM, 0, 1.0 if on else 0.0, 0, 0, 0, 0, 0, 0),
                      key=key)

    thread = threading.Thread(target=d.run, kwargs={"duration_s": seconds + 3.0}, daemon=True)
    thread.start()
    dest = ("127.0.0.1", port)
    heartbeat = encode(lambda m: m.heartbeat_send(6, 8, 0, 0, 0), sysid=66, compid=1)
    t0 = time.monotonic()
    k = 0
    socks["ground"].sendto(arm(True), dest)
    disarmed_at = None
    while time.monotonic() - t0 < seconds + 1.0:
        k += 1
        t = time.monotonic() - t0
        if k % 25 == 0:  # 20 Hz signed states from the plant
            socks["plant"].sendto(odom(int(t * 1e6) + 1, key), dest)
        socks["outsider"].sendto(heartbeat, dest)
        if k % 10 == 0:
            socks["outsider"].sendto(odom(int(t * 1e6) + 10 ** 9), dest)
        if disarmed_at is None and t > seconds:
            socks["ground"].sendto(arm(False), dest)
            disarmed_at = t
        time.sleep(max(0.0, t0 + k / rate - time.monotonic()))
    d.stop()
    thread.join(timeout=5)

    def received(s):
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        out = []
        while True:
            try:
                out += parser.parse_buffer(s.recv(65535)) or []
            except BlockingIOError:
                return out

    got = {name: received(s) for name, s in socks.items()}
    for s in socks.values():
        s.close()
    tr.close()

    def thrust(msgs, nonzero=None):
        return sum(1 for m in msgs if m.get_msgId() == 139 and (nonzero is None or any(m.controls) == nonzero))

    return {"attack_s": seconds, "outsider_heartbeats_per_s": rate,
            "outsider_received": len(got["outsider"]), "outsider_thruster_commands": thrust(got["outsider"]),
            "plant_thruster_commands": thrust(got["plant"], True),
            "all_off_to_plant_or_ground": thrust(got["plant"], False) + thrust(got["ground"], False),
            "disarmed": not d.armed,
            "violations": len(got["outsider"]) + (0 if not d.armed else 1)}
