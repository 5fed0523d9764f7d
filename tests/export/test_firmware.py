"""firmware_ref/: the C policy against the NumPy runtime on the golden vectors, and the C thruster board against the
Python codec and board emulator, on the host and on Cortex-M4F / Cortex-M7 under qemu-system-arm (semihosting).
Builds with make (skipped where no C compiler or ARM toolchain is installed; ``make test`` installs them)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, STRICT

from hypergnc.export import firmware as mcu
from hypergnc.export.verify import FLOAT32_TOLERANCE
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
MISSING_MCU = mcu.toolchain_missing()
if STRICT and MISSING_MCU:
    raise RuntimeError(f"make test needs {', '.join(MISSING_MCU)} for the Cortex-M tests (Debian packages "
                       f"{' '.join(mcu.DEBIAN_PACKAGES)}; `make test` installs them as root)")
needs_mcu = pytest.mark.skipif(bool(MISSING_MCU), reason=f"needs {', '.join(MISSING_MCU)}")
TARGETS = ["host", pytest.param("m4f", marks=needs_mcu), pytest.param("m7", marks=needs_mcu)]


def _build(tmp: Path, bundle: Path, sanitize: bool = False) -> Path:
    build = tmp / "build"
    target = "sanitize" if sanitize else "all"
    proc = subprocess.run(["make", "-s", "-C", str(FW), target, f"BUNDLE={bundle}", f"BUILD={build}"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return Path(f"{build}-san") if sanitize else build


class Program:
    """One test driver (policy_test or board_test) on the host or on a Cortex-M target under QEMU."""

    def __init__(self, build: Path, name: str, target: str = "host") -> None:
        self.target = target
        self.path = build / name if target == "host" else build / target / f"{name}.elf"

    def __call__(self, text: str) -> list[str]:
        if self.target != "host":
            return mcu.run(self.target, self.path, text).splitlines()
        proc = subprocess.run([str(self.path)], input=text, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout.splitlines()


_BUILDS: dict = {}


def _programs(tmp: Path, bundle: Path, target: str, sanitize: bool = False) -> tuple[Program, Program]:
    """(policy_test, board_test) for ``target``; the host build with the sanitizers if asked. Built once per
    (bundle, target) per session."""
    key = (bundle, target, sanitize)
    if key not in _BUILDS:
        if target == "host":
            build = _build(tmp, bundle, sanitize)
        else:
            build = mcu.build(bundle, tmp / "mcu", targets=(target,))
        _BUILDS[key] = build
    build = _BUILDS[key]
    return Program(build, "policy_test", target), Program(build, "board_test", target)


def _hex(values) -> str:
    """float32 bit patterns, the drivers' exact number format (firmware_ref/test/hexio.h)."""
    return " ".join(f"{b:08x}" for b in np.asarray(values, dtype=np.float32).reshape(-1).view(np.uint32))


def _unhex(words) -> np.ndarray:
    return np.array([int(w, 16) for w in words], dtype=np.uint32).view(np.float32).astype(np.float64)


@pytest.fixture(scope="module", params=[(b, t) for b in sorted(BUNDLES) for t in ("host", "m4f", "m7")],
                ids=lambda p: f"{p[0]}-{p[1]}")
def built(request, tmp_path_factory):
    name, target = request.param
    if target != "host" and MISSING_MCU:
        pytest.skip(f"needs {', '.join(MISSING_MCU)}")
    bundle = BUNDLES[name]
    return bundle, _programs(tmp_path_factory.mktemp(f"{name}-{target}"), bundle, target)[0]


def _parity_script(golden, n_obs=None) -> str:
    lines = []
    obs = golden["observations"][:n_obs]
    for e in golden["embeddings"]:
        lines.append("E " + _hex(e))
        lines += ["O " + _hex(o) for o in obs]
    return "\n".join(lines) + "\n"


def _parse(lines):
    sets, acts, raws = [], [], []
    for line in lines:
        tag, rc, *vals = line.split()
        if tag == "E":
            sets.append(int(rc))
        elif tag == "A":
            acts.append((int(rc), _unhex(vals)))
        elif tag == "R":
            raws.append((int(rc), _unhex(vals)))
    return sets, acts, raws


def test_c_policy_matches_the_numpy_runtime_on_the_golden_vectors(built):
    """Every golden embedding from scratch and every golden observation: the raw command within float32's bound
    (FLOAT32_TOLERANCE, as ONNX Runtime's float32 path) of the NumPy runtime (float64) and of the golden file.

    The C policy is single precision throughout, set_embedding included (no soft-float on a single-precision FPU);
    measured: 3.1e-5 (Floating Platform, one steep golden observation; p99 2.9e-6) and 4.5e-6 (Int-Ball2), alike on
    the host and under QEMU. A wrong weight, bias, activation or fold moves the outputs by 1e-2 and more."""
    bundle, program = built
    golden = load_golden(bundle)
    policy = Policy.load(bundle)
    sets, acts, raws = _parse(program(_parity_script(golden)))
    n_e, n_o = len(golden["embeddings"]), len(golden["observations"])
    assert sets == [0] * n_e and len(raws) == n_e * n_o
    c_raw = np.array([r for _, r in raws]).reshape(n_e, n_o, -1)
    c_act = np.array([a for _, a in acts]).reshape(n_e, n_o, -1)
    ref_raw = np.empty_like(c_raw)
    for i, e in enumerate(golden["embeddings"]):  # set_embedding included: every embedding from scratch
        policy.set_embedding(e)
        ref_raw[i] = [policy.act_raw(o) for o in golden["observations"]]
    assert np.abs(c_raw - ref_raw).max() <= FLOAT32_TOLERANCE
    assert np.abs(c_raw - golden["raw"]).max() <= FLOAT32_TOLERANCE
    assert np.median(np.abs(c_raw - ref_raw)) <= 1e-6  # the bound is for a few steep points, not the typical one
    if policy.binary:
        clear = np.abs(golden["raw"] - policy.threshold) > FLOAT32_TOLERANCE  # not on the threshold itself
        assert np.array_equal(c_act[clear], golden["actions"][clear])
    else:
        assert np.abs(c_act - golden["actions"]).max() <= FLOAT32_TOLERANCE


def test_invalid_embedding_is_refused_and_keeps_the_weights(built):
    bundle, program = built
    golden = load_golden(bundle)
    obs = "O " + _hex(golden["observations"][3])
    e = "E " + _hex(golden["embeddings"][1])
    bad_obs = "O " + _hex([np.nan] + [0.0] * (golden["observations"].shape[1] - 1))
    lines = program("\n".join([obs, e, obs, "E " + _hex([0.5, 0.5, 1.5, 0, 0]), obs, "E " + _hex([np.nan, 0, 0, 0, 0]),
                                obs, "E " + _hex([-0.1, 0, 0, 0, 0]), obs, bad_obs, "I"]) + "\n")
    sets, acts, raws = _parse(lines[:-1])
    assert acts[0][0] == -2 and not acts[0][1].any()  # not ready before the first embedding
    assert sets == [0, -1, -1, -1]
    assert all(np.array_equal(raws[k][1], raws[1][1]) for k in (2, 3, 4))  # previous weights kept
    assert acts[5][0] == -3 and not acts[5][1].any()  # non-finite observation: all off
    info = lines[-1].split()
    assert int(info[5]) <= 16 * 1024  # the context (dynamic weights) fits the 16 KB RAM budget


def test_c_policy_refuses_overflowing_observations(built):
    """Issue item 11: |obs| >= 1e38 is finite but overflows the first layer: the C policy returned HGNC_OK with
    NaN commands. Now HGNC_ERR_OUTPUT (-5) and all off; an ordinary observation after it acts again."""
    bundle, program = built
    golden = load_golden(bundle)
    obs = np.array(golden["observations"][0], dtype=np.float64)
    huge = np.full_like(obs, 3e38)
    script = "E " + _hex(golden["embeddings"][0]) + "\nO " + _hex(huge) + "\nO " + _hex(obs) + "\n"
    sets, acts, raws = _parse(program(script))
    assert sets == [0]
    assert acts[0][0] == -5 and not acts[0][1].any() and np.isfinite(acts[0][1]).all()
    assert acts[1][0] == 0


@needs_mcu
def test_m4f_image_links_no_double_precision_routine(tmp_path):
    """On a single-precision FPU every double operation is a soft-float call (the double-precision set_embedding
    linked 13 of them, ~17 M instructions a call): the linked Cortex-M4F images have none."""
    build = _programs(tmp_path, BUNDLES["intball2"], "m4f")[0].path.parent
    for elf in ("policy_test.elf", "bench.elf"):
        assert mcu.double_precision_symbols(build / elf) == [], elf
    # the check itself sees them: a double multiply in a test translation unit links __aeabi_dmul
    src = tmp_path / "d.c"
    src.write_text("volatile double x = 3.0, y;\nint main(void) { y = x * x; return 0; }\n")
    elf = tmp_path / "d.elf"
    subprocess.run([mcu.ARM_CC, "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16",
                    "--specs=nosys.specs", str(src), "-o", str(elf)], check=True, capture_output=True)
    assert "__aeabi_dmul" in mcu.double_precision_symbols(elf)


def _board_emulator_outputs(b: can_board.BoardEmulator):
    return [float(x) for x in b.outputs]


@pytest.fixture(scope="module", params=TARGETS)
def board(request, tmp_path_factory):
    """board_test on each target (the host build under AddressSanitizer + UBSan)."""
    target = request.param
    return _programs(tmp_path_factory.mktemp(f"board-{target}"), BUNDLES["floating_platform"], target,
                     sanitize=target == "host")[1]


def _board_emulator_outputs(b: can_board.BoardEmulator):
    return [float(x) for x in b.outputs]


def test_board_decodes_the_python_codec_frames_like_the_emulator(board):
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
    lines = board("\n".join(script) + "\n")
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


def test_random_frames_never_set_outputs_unless_valid(board):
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
    lines = board("\n".join(script) + "\n")
    emu = can_board.BoardEmulator()
    assert len(lines) == len(script)
    for k, line in enumerate(lines):
        parts = line.split()
        rc, outs = int(parts[1]), np.array(parts[3:], dtype=np.float64)
        accepted = emu.receive(bytes.fromhex(script[k].split()[3].replace("-", "")), k)
        assert (rc == 1) == accepted
        if not valid[k]:
            assert rc == -1 and not outs.any()
        assert np.allclose(outs, emu.outputs, atol=1e-6)


def test_policy_runs_clean_under_the_sanitizers(tmp_path):
    golden = load_golden(BUNDLES["floating_platform"])
    program = _programs(tmp_path, BUNDLES["floating_platform"], "host", sanitize=True)[0]
    sets, acts, raws = _parse(program(_parity_script(golden, n_obs=8)))
    assert sets == [0] * len(golden["embeddings"])
    assert np.abs(np.array([r for _, r in raws]).reshape(len(golden["embeddings"]), 8, -1)
                  - golden["raw"][:, :8]).max() <= FLOAT32_TOLERANCE


def test_c_board_per_output_ttl_restart_and_extended_ids(board):
    """Issue items 7, 9, 10 in the C board, frame for frame against the Python emulator: a duty half renews only its
    half; a restarted loop (seq from 1) is obeyed once every output is off; an extended id is ignored."""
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
    lines = board("\n".join(script) + "\n")
    assert len(lines) == len(ref)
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


# ---- compact bundles (hypergnc export --embeddings validated): no generators on the device ----


@pytest.fixture(scope="module")
def compact(tmp_path_factory):
    from hypergnc.export.compact import compact_bundle

    out = {}
    for name, bundle in BUNDLES.items():
        out[name] = tmp_path_factory.mktemp("compact") / name
        compact_bundle(bundle, out[name])
    return out


def test_compact_bundle_verifies_and_flies_like_the_full_one(compact):
    from hypergnc.export.verify import verify_bundle

    for name, path in compact.items():
        report = verify_bundle(path)
        assert report["ok"] and report["variant"] == "compact", report
        full, small = Policy.load(BUNDLES[name]), Policy.load(path)
        assert [t.name for t in small.spec.tasks] == [t.name for t in full.spec.tasks if t.validated]
        assert not small.network.layers[0].gen and "gen0" not in (path / "policy.h").read_text()
        obs = load_golden(BUNDLES[name])["observations"]
        for t in small.spec.tasks:
            full.set_embedding(t.embedding_mean())
            small.set_embedding(t.embedding_mean())
            assert max(np.abs(full.act_raw(o) - small.act_raw(o)).max() for o in obs) <= 1e-9


def test_compact_bundle_refuses_an_embedding_it_did_not_bake(compact):
    from hypergnc.export.compact import CompactError, compact_bundle

    policy = Policy.load(compact["intball2"])
    before = policy.act_raw(load_golden(BUNDLES["intball2"])["observations"][0])
    unvalidated = next(t for t in Policy.load(BUNDLES["intball2"]).spec.tasks if not t.validated)
    with pytest.raises(ValueError, match="not baked into this compact bundle"):
        policy.set_embedding(unvalidated.embedding_mean())
    with pytest.raises(ValueError, match="cannot blend"):
        policy.set_embedding(policy.spec.tasks[1].embedding_mean(), blend_steps=10)
    assert np.array_equal(policy.act_raw(load_golden(BUNDLES["intball2"])["observations"][0]), before)
    with pytest.raises(CompactError, match="unknown task"):
        compact_bundle(BUNDLES["intball2"], compact["intball2"].parent / "x", ["docking", "orbiting"])
    with pytest.raises(CompactError, match="full hypernet bundle"):
        compact_bundle(compact["intball2"], compact["intball2"].parent / "y")


@pytest.mark.parametrize("target", TARGETS)
def test_compact_c_policy_matches_the_numpy_runtime(compact, target, tmp_path):
    """The compact policy.h in C: the golden vectors of its baked embeddings; any other embedding refused (-1)."""
    bundle = compact["intball2"]
    golden = load_golden(bundle)
    program = _programs(tmp_path, bundle, target)[0]
    policy = Policy.load(bundle)
    other = "E " + _hex([0.5, 0.5, 0.5, 0.5, 0.5])
    sets, acts, raws = _parse(program(_parity_script(golden) + other + "\n"))
    n_e, n_o = len(golden["embeddings"]), len(golden["observations"])
    assert sets == [0] * n_e + [-1]
    c_raw = np.array([r for _, r in raws]).reshape(n_e, n_o, -1)
    for i, e in enumerate(golden["embeddings"]):
        policy.set_embedding(e)
        assert np.abs(c_raw[i] - [policy.act_raw(o) for o in golden["observations"]]).max() <= FLOAT32_TOLERANCE
    assert np.abs(c_raw - golden["raw"]).max() <= FLOAT32_TOLERANCE


@needs_mcu
def test_m4f_budgets_set_embedding_instructions_and_compact_flash(compact, tmp_path):
    """Deterministic figures (instruction counts under qemu -icount, linked sizes), not times: the full
    Int-Ball2 set_embedding on the Cortex-M4F stays under 1 M instructions (it was ~17 M in double precision) and
    the compact Int-Ball2 image (policy, libm, startup, driver) fits 32 KB of flash."""
    full = mcu.measure("m4f", mcu.build(BUNDLES["intball2"], tmp_path / "full", ("m4f",), programs=("bench",)))
    assert 1e5 < full["instructions_set_embedding"] <= 1_000_000, full
    assert full["instructions_per_tick"] == 40  # 25 MHz SysTick, 1 ns an instruction: the calibration holds
    flag = mcu.bench_embedding_cflag(load_golden(compact["intball2"])["embeddings"][0])
    small = mcu.measure("m4f", mcu.build(compact["intball2"], tmp_path / "compact", ("m4f",), programs=("bench",),
                                         extra_cflags=flag))
    assert small["compact"] and small["flash_bytes"] <= 32 * 1024, small
    assert small["instructions_set_embedding"] < full["instructions_set_embedding"] / 4
