"""firmware_ref/: the C policy against the NumPy runtime on the golden vectors, and the C thruster board against the
Python codec and board emulator. Builds with make (skipped where no C compiler is installed)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, STRICT

from hypergnc.hil import can_board
from hypergnc.links import can as hcan
from hypergnc.runtime import Policy
from hypergnc.runtime.policy import load_golden

FW = ROOT / "firmware_ref"
BUNDLES = {"floating_platform": ROOT / "models/floating_platform/bundle", "intball2": ROOT / "models/intball2/bundle"}

HAVE_CC = shutil.which("cc") is not None and shutil.which("make") is not None
if STRICT and not HAVE_CC:
    raise RuntimeError("make test needs a C compiler (cc) and make for the C policy and board tests")
pytestmark = pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler and make")


def _build(tmp: Path, bundle: Path, sanitize: bool = False) -> Path:
    build = tmp / "build"
    target = "sanitize" if sanitize else "all"
    proc = subprocess.run(["make", "-s", "-C", str(FW), target, f"BUNDLE={bundle}", f"BUILD={build}"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return Path(f"{build}-san") if sanitize else build


def _run(prog: Path, text: str) -> list[str]:
    proc = subprocess.run([str(prog)], input=text, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.splitlines()


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


@pytest.fixture(scope="module", params=sorted(BUNDLES))
def built(request, tmp_path_factory):
    bundle = BUNDLES[request.param]
    return bundle, _build(tmp_path_factory.mktemp(request.param), bundle)


def _parity_script(golden, n_obs=None) -> str:
    lines = []
    obs = golden["observations"][:n_obs]
    for e in golden["embeddings"]:
        lines.append("E " + _fmt(e))
        lines += ["O " + _fmt(o) for o in obs]
    return "\n".join(lines) + "\n"


def _parse(lines):
    sets, acts, raws = [], [], []
    for line in lines:
        tag, rc, *vals = line.split()
        if tag == "E":
            sets.append(int(rc))
        elif tag == "A":
            acts.append((int(rc), np.array(vals, dtype=np.float64)))
        elif tag == "R":
            raws.append((int(rc), np.array(vals, dtype=np.float64)))
    return sets, acts, raws


def test_c_policy_matches_the_numpy_runtime_on_the_golden_vectors(built):
    bundle, build = built
    golden = load_golden(bundle)
    policy = Policy.load(bundle)
    sets, acts, raws = _parse(_run(build / "policy_test", _parity_script(golden)))
    n_e, n_o = len(golden["embeddings"]), len(golden["observations"])
    assert sets == [0] * n_e and len(raws) == n_e * n_o
    c_raw = np.array([r for _, r in raws]).reshape(n_e, n_o, -1)
    c_act = np.array([a for _, a in acts]).reshape(n_e, n_o, -1)
    ref_raw = np.empty_like(c_raw)
    for i, e in enumerate(golden["embeddings"]):  # set_embedding included: every embedding from scratch
        policy.set_embedding(e)
        ref_raw[i] = [policy.act_raw(o) for o in golden["observations"]]
    assert np.abs(c_raw - ref_raw).max() <= 1e-5
    assert np.abs(c_raw - golden["raw"]).max() <= 1e-5
    if policy.binary:
        clear = np.abs(golden["raw"] - policy.threshold) > 1e-5  # not on the threshold itself
        assert np.array_equal(c_act[clear], golden["actions"][clear])
    else:
        assert np.abs(c_act - golden["actions"]).max() <= 1e-5


def test_invalid_embedding_is_refused_and_keeps_the_weights(built):
    bundle, build = built
    golden = load_golden(bundle)
    obs = "O " + _fmt(golden["observations"][3])
    e = "E " + _fmt(golden["embeddings"][1])
    bad_obs = "O " + " ".join(["nan"] + ["0"] * (golden["observations"].shape[1] - 1))
    lines = _run(build / "policy_test", "\n".join([
        obs, e, obs, "E 0.5 0.5 1.5 0 0", obs, "E nan 0 0 0 0", obs, "E -0.1 0 0 0 0", obs, bad_obs, "I"]) + "\n")
    sets, acts, raws = _parse(lines[:-1])
    assert acts[0][0] == -2 and not acts[0][1].any()  # not ready before the first embedding
    assert sets == [0, -1, -1, -1]
    assert all(np.array_equal(raws[k][1], raws[1][1]) for k in (2, 3, 4))  # previous weights kept
    assert acts[5][0] == -3 and not acts[5][1].any()  # non-finite observation: all off
    info = lines[-1].split()
    assert int(info[5]) <= 16 * 1024  # the context (dynamic weights) fits the 16 KB RAM budget


def _board_emulator_outputs(b: can_board.BoardEmulator):
    return [float(x) for x in b.outputs]


def test_board_decodes_the_python_codec_frames_like_the_emulator(tmp_path):
    build = _build(tmp_path, BUNDLES["floating_platform"])
    frames = []  # (now_ms, id, data)
    t = 0
    for seq in range(1, 40):
        cmd = np.random.default_rng(seq).uniform(0, 1, 8)
        if seq % 3 == 0:
            for d in hcan.encode_thruster_cmd(cmd, seq, 120, binary=False):
                frames.append((t, hcan.ID_THRUSTER_CMD, d))
        else:
            frames.append((t, hcan.ID_THRUSTER_CMD, hcan.encode_thruster_cmd(cmd, seq, 120, binary=True)[0]))
        t += 50 if seq != 20 else 400  # one gap longer than the time-to-live
        frames.append((t, None, None))  # tick
    frames.append((t, hcan.ID_THRUSTER_CMD, frames[0][2]))  # an old frame replayed: rejected
    frames.append((t, hcan.ID_STATE_POS, bytes(8)))  # not a board frame: ignored
    script, py = [], []
    emu = can_board.BoardEmulator()
    for now, can_id, data in frames:
        if can_id is None:
            script.append(f"T {now}")
            emu.tick(now)
            py.append(("T", emu.state, _board_emulator_outputs(emu)))
        else:
            script.append(f"F {now} {can_id:x} {data.hex()}")
            if can_id == hcan.ID_THRUSTER_CMD:
                rc = 1 if emu.receive(data, now) else -1
            else:
                rc = 0
            py.append(("F", emu.state, _board_emulator_outputs(emu), rc))
    script.append("S")
    lines = _run(build / "board_test", "\n".join(script) + "\n")
    expired_seen = False
    for line, ref in zip(lines[:-1], py):
        parts = line.split()
        if parts[0] == "F":
            rc, state, outs = int(parts[1]), int(parts[2]), [float(x) for x in parts[3:]]
            assert rc == ref[3] and state == ref[1]
        else:
            state, outs = int(parts[1]), [float(x) for x in parts[2:]]
            assert state == ref[1]
            expired_seen |= state == hcan.BOARD_EXPIRED
        assert np.allclose(outs, ref[2], atol=1e-6)
    assert expired_seen  # the long gap: time-to-live expired, all off
    status = bytes.fromhex(lines[-1].split()[1])
    st = hcan.decode_status(status)  # CRC checked by the Python codec
    assert st == emu.status() and st.rejected >= 1 and st.expired >= 1


def test_random_frames_never_set_outputs_unless_valid_and_sanitizers_run_clean(tmp_path):
    build = _build(tmp_path, BUNDLES["floating_platform"], sanitize=True)
    rng = np.random.default_rng(0)
    script, valid = [], []
    for k in range(3000):
        n = int(rng.integers(0, 9))
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        if k % 10 == 0 and n == 8:  # some frames with a correct CRC, so the other checks are exercised too
            data = hcan.seal(hcan.ID_THRUSTER_CMD, data[:7])
        script.append(f"F {k} 100 {data.hex() or '-'}")
        try:
            hcan.decode_thruster_cmd(data)
            valid.append(True)
        except hcan.FrameError:
            valid.append(False)
    lines = _run(build / "board_test", "\n".join(script) + "\n")
    emu = can_board.BoardEmulator()
    for k, line in enumerate(lines):
        parts = line.split()
        rc, outs = int(parts[1]), np.array(parts[3:], dtype=np.float64)
        accepted = emu.receive(bytes.fromhex(script[k].split()[3].replace("-", "")), k)
        assert (rc == 1) == accepted
        if not valid[k]:
            assert rc == -1 and not outs.any()
        assert np.allclose(outs, emu.outputs, atol=1e-6)
    # the policy under the sanitizers too
    golden = load_golden(BUNDLES["floating_platform"])
    sets, acts, raws = _parse(_run(build / "policy_test", _parity_script(golden, n_obs=8)))
    assert sets == [0] * len(golden["embeddings"])
    assert np.abs(np.array([r for _, r in raws]).reshape(len(golden["embeddings"]), 8, -1)
                  - golden["raw"][:, :8]).max() <= 1e-5


def test_c_board_per_output_ttl_restart_and_extended_ids(tmp_path):
    """Issue items 7, 9, 10 in the C board, frame for frame against the Python emulator: a duty half renews only its
    half; a restarted loop (seq from 1) is obeyed once every output is off; an extended id is ignored."""
    build = _build(tmp_path, BUNDLES["floating_platform"], sanitize=True)
    lo, hi = hcan.encode_thruster_cmd([1.0] * 8, 1, 100, binary=False)
    events = [(0, hcan.ID_THRUSTER_CMD, lo), (0, hcan.ID_THRUSTER_CMD, hi)]
    for k in range(2, 8):
        events += [(50 * (k - 1), hcan.ID_THRUSTER_CMD, hcan.encode_thruster_cmd([1.0] * 8, k, 100, False)[0]),
                   (50 * (k - 1), None, None)]
    events += [(2000, None, None),  # everything expires
               (2010, hcan.ID_THRUSTER_CMD, hcan.encode_thruster_cmd([1] * 8, 1, 100, True)[0]),  # restart: seq 1
               (2020, hcan.ID_THRUSTER_CMD | 0x80000000, hcan.encode_thruster_cmd([0] * 8, 2, 100, True)[0])]
    script, ref = [], []
    emu = can_board.BoardEmulator()
    for now, can_id, data in events:
        if can_id is None:
            script.append(f"T {now}")
            emu.tick(now)
            ref.append((emu.state, list(emu.outputs), None))
        else:
            script.append(f"F {now} {can_id:x} {data.hex()}")
            got = emu.receive(data, now, extended=bool(can_id & 0x80000000))
            ref.append((emu.state, list(emu.outputs), {True: 1, False: -1, None: 0}[got]))
    lines = _run(build / "board_test", "\n".join(script) + "\n")
    for line, (state, outs, rc) in zip(lines, ref):
        parts = line.split()
        if parts[0] == "F":
            assert int(parts[1]) == rc and int(parts[2]) == state, line
            vals = parts[3:]
        else:
            assert int(parts[1]) == state, line
            vals = parts[2:]
        assert np.allclose(np.array(vals, dtype=np.float64), outs, atol=1e-6), line
    assert ref[-2][1] == [1.0] * 8 and ref[-1][2] == 0  # restart obeyed; extended ignored, outputs unchanged
    half = ref[3]  # after the first tick with only the low half renewed
    assert half[1][:4] == [1.0] * 4


def test_c_policy_refuses_overflowing_observations(tmp_path):
    """Issue item 11: |obs| >= 1e38 is finite but overflows the first layer: the C policy returned HGNC_OK with
    NaN commands. Now HGNC_ERR_OUTPUT (-5) and all off; an ordinary observation after it acts again."""
    build = _build(tmp_path, BUNDLES["floating_platform"], sanitize=True)
    golden = load_golden(BUNDLES["floating_platform"])
    obs = np.array(golden["observations"][0], dtype=np.float64)
    huge = np.full_like(obs, 3e38)
    script = "E " + _fmt(golden["embeddings"][0]) + "\nO " + _fmt(huge) + "\nO " + _fmt(obs) + "\n"
    sets, acts, raws = _parse(_run(build / "policy_test", script))
    assert sets == [0]
    assert acts[0][0] == -5 and not acts[0][1].any() and np.isfinite(acts[0][1]).all()
    assert acts[1][0] == 0
