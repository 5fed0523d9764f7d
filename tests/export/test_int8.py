"""int8 bundles (``hypergnc export --quantize int8``): the quantizer, the NumPy / ONNX Runtime / C engines against
each other (bit for bit where the arithmetic is integer), the measured distance to the float bundle, the
closed-loop rule for the ``validated`` flags, and the Cortex-M images (M4F, M7, M3 and M0+ without FPU) under QEMU."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import ROOT
from test_firmware import HAVE_CC, MISSING_MCU, Program, _hex, _parse, _programs

from hypergnc.export import firmware as mcu
from hypergnc.export import quantize as Q
from hypergnc.runtime import Policy
from hypergnc.runtime.network import head
from hypergnc.runtime.policy import load_golden
from hypergnc.runtime.policy_int8 import Int8Network

BUNDLES = {"floating_platform": ROOT / "models/floating_platform/bundle", "intball2": ROOT / "models/intball2/bundle"}
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="needs a C compiler and make")
needs_mcu = pytest.mark.skipif(bool(MISSING_MCU), reason=f"needs {', '.join(MISSING_MCU)}")

# The int8 policy against the float bundle on the golden observations (every task's embedding, 56 observations):
# measured (commands in [0, 1]) Int-Ball2 median 0.0035, mean 0.0119, p99 0.125; Floating Platform (binary valves)
# mean 0.0154 and 50 of 3,136 valve decisions (1.6 %) changed, all where the float command is within 0.36 of the
# threshold. The bounds below leave ~25 % headroom; per-tensor scales (one scale per matrix instead of per row)
# measure 2-3x these and fail them.
FLOAT_PARITY = {"intball2": {"median": 0.0045, "mean": 0.015, "p99": 0.16},
                "floating_platform": {"mean": 0.02, "flip_share": 0.02}}


@pytest.fixture(scope="module")
def int8(tmp_path_factory):
    out = {}
    for name, bundle in BUNDLES.items():
        out[name] = tmp_path_factory.mktemp("int8") / name
        Q.int8_bundle(bundle, out[name])
    return out


def test_rows_are_quantized_per_output_channel():
    """Each row its own scale max|row| / 127: its largest weight is +-127 and every weight within half a step;
    a row of small weights keeps its resolution next to a row of large ones (one scale per matrix would not)."""
    rng = np.random.default_rng(3)
    w = rng.normal(0, 1, (6, 40)) * np.array([1e-3, 0.1, 1, 3, 10, 30])[:, None]
    w[2] = 0.0  # an all-zero row: scale 1, zeros
    q, s = Q.quantize_rows(w)
    assert q.dtype == np.int8 and s.dtype == np.float32 and s.shape == (6,)
    nonzero = [0, 1, 3, 4, 5]
    assert (np.abs(q[nonzero]).max(axis=1) == 127).all() and not q[2].any() and s[2] == 1.0
    err = np.abs(w - q * s.astype(np.float64)[:, None])
    assert (err <= s.astype(np.float64)[:, None] * 0.5 * (1 + 1e-6)).all()
    assert err[0].max() <= 1e-3 * 5 / 127  # the 1e-3 row keeps ~3 digits, not a 30/127 step


def test_int8_bundle_verifies_and_reports_its_float_parity(int8):
    from hypergnc.export.verify import verify_bundle

    for path in int8.values():
        report = verify_bundle(path)
        assert report["ok"] and report["variant"] == "int8", report
        assert report["engines"]["numpy"]["max_abs_diff"] == 0.0
        # ONNX Runtime's QDQ graph: measured 6.8e-7 (float32 dequantized products; no rounding edge is hit)
        assert report["engines"]["onnxruntime"]["max_abs_diff"] <= 1e-4, report
        manifest = json.loads((path / "manifest.json").read_text())
        assert manifest["variant"] == "int8" and manifest["quantization"]["weights"] == "symmetric per output channel"
        npz = np.load(path / "weights.npz")
        assert npz["l0.qweight"].dtype == np.int8 and npz["l0.qweight"].shape[0] == len(npz["embeddings"])
        header = (path / "policy.h").read_text()
        assert "gen0" not in header and "int8_t hgnc_l0_qweight" in header
        spec = Policy.load(path).spec
        assert all(t.validated is None for t in spec.tasks)  # no closed-loop check here: nothing marked validated


@pytest.mark.parametrize("name", sorted(BUNDLES))
def test_int8_policy_stays_within_the_measured_distance_of_the_float_bundle(int8, name):
    """The int8 runtime (not the golden file) against the float bundle's own runtime, every baked task."""
    full, small = Policy.load(BUNDLES[name]), Policy.load(int8[name])
    obs = load_golden(BUNDLES[name])["observations"]
    d, flips, n = [], 0, 0
    for t in small.spec.tasks:
        full.set_embedding(t.embedding_mean())
        small.set_embedding(t.embedding_mean())
        f = np.array([full.act_raw(o) for o in obs])
        q = np.array([small.act_raw(o) for o in obs])
        d.append(np.abs(f - q).ravel())
        if full.binary:
            flips += int(((f > full.threshold) != (q > full.threshold)).sum())
            n += f.size
            assert np.array_equal(np.array([small.act(o) for o in obs]), (q > small.threshold).astype(float))
    d = np.concatenate(d)
    bound = FLOAT_PARITY[name]
    assert d.mean() <= bound["mean"], d.mean()
    if "median" in bound:
        assert np.median(d) <= bound["median"] and np.percentile(d, 99) <= bound["p99"]
    if "flip_share" in bound:
        assert flips / n <= bound["flip_share"], flips


def test_per_tensor_scales_would_break_the_bound(monkeypatch):
    """The test above fails a broken quantizer: one scale per matrix (a common mistake) misses the bound."""
    net = Policy.load(BUNDLES["intball2"]).network
    spec = Policy.load(BUNDLES["intball2"]).spec
    obs = load_golden(BUNDLES["intball2"])["observations"]
    emb = np.array([t.embedding_mean() for t in spec.tasks])
    info = {"activation": "tanh", "output": "beta", "num_layers": 3}

    per_row = Q.quantize_rows

    def per_tensor(w):
        q, s = per_row(np.asarray(w).reshape(1, -1))
        return q.reshape(np.shape(w)), np.full(np.shape(w)[0], s[0], dtype=np.float32)

    def mean_diff():
        qn = Int8Network(Q.quantize_network(net, emb, obs), info)
        return np.mean([np.abs(qn.act(k, obs) - head(Q._float_raw(net, e, obs), "beta", "continuous", 0.5)).mean()
                        for k, e in enumerate(emb)])

    good = mean_diff()
    monkeypatch.setattr(Q, "quantize_rows", per_tensor)
    assert good <= FLOAT_PARITY["intball2"]["mean"] < mean_diff()


def test_int8_bundle_refuses_what_it_did_not_bake_and_bad_sources(int8, tmp_path):
    policy = Policy.load(int8["intball2"])
    o = load_golden(BUNDLES["intball2"])["observations"][0]
    before = policy.act_raw(o)
    with pytest.raises(ValueError, match="not baked into this int8 bundle"):
        policy.set_embedding([0.5, 0.5, 0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="int8 bundle flies its baked embeddings only"):
        policy.set_embedding(policy.spec.tasks[1].embedding_mean(), blend_steps=5)
    assert np.array_equal(policy.act_raw(o), before)
    with pytest.raises(ValueError, match="not finite"):
        policy.act(np.full_like(o, np.nan))
    with pytest.raises(Q.QuantizeError, match="already an int8 bundle"):
        Q.int8_bundle(int8["intball2"], tmp_path / "a")
    with pytest.raises(Q.QuantizeError, match="unknown task"):
        Q.int8_bundle(BUNDLES["intball2"], tmp_path / "b", ["docking", "orbiting"])
    with pytest.raises(Q.QuantizeError, match="not empty"):
        Q.int8_bundle(BUNDLES["intball2"], int8["intball2"])


def test_a_tampered_int8_weight_file_is_refused_with_its_name(int8, tmp_path):
    import shutil

    from hypergnc.bundle import BundleError, write_manifest

    bad = tmp_path / "bad"
    shutil.copytree(int8["floating_platform"], bad)
    arrays = dict(np.load(bad / "weights.npz"))
    arrays["l1.qweight"] = arrays["l1.qweight"].astype(np.float32)  # re-signed with the wrong dtype
    np.savez(bad / "weights.npz", **arrays)
    manifest = json.loads((bad / "manifest.json").read_text())
    write_manifest(bad, list(manifest["files"]), None)
    with pytest.raises(BundleError, match="l1.qweight must be int8"):
        Policy.load(bad)


def test_closed_loop_flags_follow_the_int8_result(int8, tmp_path):
    """A task keeps ``validated`` only when the float bundle validated it and the int8 policy passed in closed loop;
    a task the float bundle did not validate stays unvalidated whatever the int8 result."""
    full = Policy.load(BUNDLES["floating_platform"]).spec
    verdict = {t.name: {"passed": t.name != "docking"} for t in full.tasks}

    def validate(qnet, net, spec, tasks):
        assert list(tasks) == [t.name for t in full.tasks] and len(qnet.embeddings) == len(tasks)
        return verdict

    Q.int8_bundle(BUNDLES["floating_platform"], tmp_path / "q", validate=validate)
    flags = {t.name: t.validated for t in Policy.load(tmp_path / "q").spec.tasks}
    assert flags == {t.name: bool(t.validated) and t.name != "docking" for t in full.tasks}
    assert json.loads((tmp_path / "q" / "closed_loop.json").read_text()) == verdict
    assert "closed_loop.json" in json.loads((tmp_path / "q" / "manifest.json").read_text())["files"]


def test_closed_loop_flies_both_policies_on_the_same_episodes():
    """The real closed loop, short (one task, one seed of 4 episodes; two 300-step rollouts, the slowest test here):
    both policies at the baked embedding meet docking's criteria and the int8 one pays a measured precision cost
    (docking e_p 0.0099 m against 0.0008 m float over 32 episodes). A broken quantizer (weights rounded down, per
    matrix scales) fails the parity tests above first."""
    from hypergnc.export.closed_loop import validate

    policy = Policy.load(BUNDLES["intball2"])
    net, spec = policy.network, policy.spec
    obs = load_golden(BUNDLES["intball2"])["observations"]
    e = np.array([next(t for t in spec.tasks if t.name == "docking").embedding_mean()])
    qnet = Int8Network(Q.quantize_network(net, e, obs), {"activation": "tanh", "output": "beta", "num_layers": 3})
    r = validate(qnet, net, spec, ["docking"], seeds=1, episodes=4)["docking"]
    assert r["float_passed"] and r["passed"] and r["episodes"] == 4, r
    assert r["float"]["e_p"] < r["int8"]["e_p"] <= 0.05 and r["delta"]["e_p"] > 0


def test_cli_exports_and_verifies_an_int8_bundle(tmp_path):
    from hypergnc.cli import main

    out = tmp_path / "q"
    r = CliRunner().invoke(main, ["export", str(BUNDLES["intball2"]), "--out", str(out), "--quantize", "int8",
                                  "--embeddings", "docking,stabilization", "--closed-loop-seeds", "0"])
    assert r.exit_code == 0, r.output
    assert [t.name for t in Policy.load(out).spec.tasks] == ["docking", "stabilization"]
    r = CliRunner().invoke(main, ["verify", str(out)])
    assert r.exit_code == 0 and "int8 bundle" in r.output and "int8 vs float" in r.output, r.output
    r = CliRunner().invoke(main, ["export", str(out), "--out", str(tmp_path / "r"), "--quantize", "int8"])
    assert r.exit_code != 0 and "already an int8 bundle" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["export", str(BUNDLES["intball2"]), "--out", str(tmp_path / "s"),
                                  "--quantize", "int8", "--embedding", "1,1,0,1,0"])
    assert r.exit_code != 0 and "is for full bundles" in r.output


# ---- C (firmware_ref, HGNC_INT8) on the host and under QEMU ----

C_TARGETS = ["host"] + [pytest.param(t, marks=needs_mcu) for t in ("m4f", "m7", "m3", "m0p")]


@needs_cc
@pytest.mark.parametrize("name", sorted(BUNDLES))
@pytest.mark.parametrize("target", C_TARGETS)
def test_int8_c_policy_matches_the_numpy_runtime(int8, name, target, tmp_path):
    """Every baked embedding and golden observation: the C command equals the NumPy int8 runtime's to float32
    rounding of the head (the hidden activations are bit-identical integers; measured max 8e-8, 0 for the
    platform's clipped head); any other embedding is refused (-1) and keeps the previous one."""
    bundle = int8[name]
    golden = load_golden(bundle)
    if target == "host":
        program = _programs(tmp_path, bundle, "host")[0]
    else:
        build = mcu.build(bundle, tmp_path / "mcu", targets=(target,), programs=("policy_test",))
        program = Program(build, "policy_test", target)
    policy = Policy.load(bundle)
    lines = []
    for e in golden["embeddings"]:
        lines.append("E " + _hex(e))
        lines += ["O " + _hex(o) for o in golden["observations"]]
    lines += ["E " + _hex([0.5] * 5), "O " + _hex(golden["observations"][0]), "I"]
    out = program("\n".join(lines) + "\n")
    sets, acts, raws = _parse(out[:-1])
    n_e, n_o = len(golden["embeddings"]), len(golden["observations"])
    assert sets == [0] * n_e + [-1]
    c_raw = np.array([r for _, r in raws])
    ref = golden["raw"].reshape(n_e * n_o, -1)
    assert np.abs(c_raw[:-1] - ref).max() <= 1e-6
    assert np.array_equal(c_raw[-1], c_raw[(n_e - 1) * n_o])  # refused: the last baked embedding still flies
    c_act = np.array([a for _, a in acts])[:-1]
    if policy.binary:
        assert np.array_equal(c_act, golden["actions"].reshape(n_e * n_o, -1))
    info = out[-1].split()
    assert info[-1] == "1" and int(info[5]) <= 64  # int8; the context is the embedding choice, no weights in RAM


@needs_mcu
def test_soft_float_images_and_budgets(int8, tmp_path):
    """The M0+ image is ARMv6-M code with no FPU instruction and no double-precision routine; deterministic figures
    (instruction counts under -icount, linked sizes): set_embedding is a table look-up (< 2,000 instructions), the
    Int-Ball2 int8 image fits 48 KB of flash and 2 KB of RAM on the M0+, and its act costs fewer instructions than
    the float compact bundle's soft-float one on the same M0+ (measured 6.9x fewer)."""
    from hypergnc.export.compact import compact_bundle

    flag = mcu.bench_embedding_cflag(load_golden(int8["intball2"])["embeddings"][0])
    b = mcu.build(int8["intball2"], tmp_path / "q", ("m0p",), programs=("bench",), extra_cflags=flag)
    q = mcu.measure("m0p", b)
    assert q["int8"] and mcu.double_precision_symbols(b / "m0p" / "bench.elf") == []
    attrs = subprocess.run(["arm-none-eabi-readelf", "-A", str(b / "m0p" / "hgnc_policy.o")], capture_output=True,
                           text=True).stdout
    assert "v6S-M" in attrs and "VFP" not in attrs, attrs
    assert q["instructions_set_embedding"] < 2000 and q["flash_bytes"] <= 48 * 1024 and q["ram_bytes"] <= 2048, q
    compact_bundle(BUNDLES["intball2"], tmp_path / "c")
    c = mcu.measure("m0p", mcu.build(tmp_path / "c", tmp_path / "cb", ("m0p",), programs=("bench",),
                                     extra_cflags=flag))
    assert q["instructions_act"] < c["instructions_act"] / 4 and q["ram_bytes"] < c["ram_bytes"] / 8, (q, c)
