"""``hypergnc verify``: the manifest, then the golden vectors through every available engine (tier 0 + ORT)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hypergnc.bundle import bundle_dir, read_verified

TOLERANCE = 1e-5
FLOAT32_TOLERANCE = 1e-4
"""ONNX Runtime runs the policy in float32: its rounding on a trained policy's raw outputs (in [-1, 1]) is measured up
to 3.2e-5 (the platform bundle, one golden observation where the network is steep; 9e-6 elsewhere and for the C
float32 inference), so 1e-5 would fail a correct export. A wrong weight, bias or activation moves them by far more."""


INT8_TOLERANCE = 1e-5
"""The NumPy runtime on an int8 bundle against its golden file (computed by the same integer arithmetic at export):
only the Beta head's float64 transcendental functions are left, measured 0."""
INT8_ONNX_TOLERANCE = 1e-2
INT8_ONNX_MEDIAN = 1e-6
"""ONNX Runtime's QDQ graph against the int8 golden file: it dequantizes the weights and multiplies in float32
where the bundle sums integers and rounds once, so a hidden activation on a rounding edge could land one step
(1/127) away and move that observation's command by ~1e-3 (measured on the shipped bundles' golden vectors: no such
edge, 6.8e-7 at most); the median must stay at float32 rounding. A wrong scale, weight or rounding moves most
commands by 1e-2 and more."""


def _compare(raw: np.ndarray, cmd: np.ndarray, g_raw: np.ndarray, g_cmd: np.ndarray, threshold: float,
             binary: bool, tol: float = TOLERANCE) -> dict:
    d_raw = float(np.abs(raw - g_raw).max())
    if binary:
        # A binary command may differ only where the continuous value sits on the threshold (within tolerance).
        differ = cmd != g_cmd
        ambiguous = np.abs(g_raw - threshold) <= tol
    else:
        differ = np.abs(cmd - g_cmd) > tol
        ambiguous = np.zeros_like(differ)
    return {"max_abs_diff": d_raw, "tolerance": tol, "command_mismatches": int((differ & ~ambiguous).sum()),
            "ok": d_raw <= tol and not (differ & ~ambiguous).any()}


def verify_bundle(bundle: str | Path) -> dict:
    from hypergnc.runtime.policy import Policy, load_golden

    bundle = bundle_dir(bundle)  # a model folder (models/floating_platform) is its bundle/
    manifest, files = read_verified(bundle, required=("golden.npz",))
    golden = load_golden(bundle)
    report = {"bundle": str(bundle), "manifest": "ok", "files": len(manifest["files"]),
              "variant": manifest.get("variant", "full"), "engines": {}}
    engines = ["numpy"]
    try:
        import onnxruntime  # noqa: F401

        engines.append("onnxruntime")
    except ImportError:
        report["skipped"] = ["onnxruntime (not installed)"]
    policies = {}
    int8 = report["variant"] == "int8"
    for engine in engines:
        policy = policies[engine] = Policy.load(bundle, engine=engine)
        thr = policy.threshold
        raw = np.zeros_like(golden["raw"])
        cmd = np.zeros_like(golden["actions"])
        for k, e in enumerate(golden["embeddings"]):
            policy.set_embedding(e)
            for j, o in enumerate(golden["observations"]):
                raw[k, j] = policy.act_raw(o)
                cmd[k, j] = policy.act(o)
        tol = FLOAT32_TOLERANCE if engine == "onnxruntime" else TOLERANCE
        if int8:
            tol = INT8_ONNX_TOLERANCE if engine == "onnxruntime" else INT8_TOLERANCE
        r = report["engines"][engine] = _compare(raw, cmd, golden["raw"], golden["actions"], thr, policy.binary, tol)
        if int8 and engine == "onnxruntime":
            # the tolerance is for a few rounding edges: the typical command must agree at float32 rounding
            r["median_abs_diff"] = float(np.median(np.abs(raw - golden["raw"])))
            r["ok"] = r["ok"] and r["median_abs_diff"] <= INT8_ONNX_MEDIAN
    if int8 and "float_raw" in golden:
        d = np.abs(golden["raw"] - golden["float_raw"])
        report["float_parity"] = {"max_abs_diff": float(d.max()), "p99_abs_diff": float(np.percentile(d, 99)),
                                  "median_abs_diff": float(np.median(d)), "mean_abs_diff": float(d.mean()),
                                  "valve_flips": int((golden["actions"] != golden["float_actions"]).sum())
                                  if policies["numpy"].binary else None}
    if "modulate.onnx" in files and "onnxruntime" in engines:
        policy = policies["onnxruntime"]
        worst = 0.0
        for e in golden["embeddings"]:
            onnx_w = policy.modulate_onnx(e)
            for i, (w, b) in enumerate(policy.network.modulate(e)):
                scale = max(1.0, float(np.abs(w).max()))
                worst = max(worst, float(np.abs(onnx_w[f"W{i}"] - w).max()) / scale,
                            float(np.abs(onnx_w[f"b{i}"] - b).max()) / scale)
        report["modulate_onnx"] = {"max_rel_diff": worst, "ok": worst <= TOLERANCE}
    if "policy_fixed.onnx" in files and "onnxruntime" in engines:
        import onnxruntime as ort

        sess = ort.InferenceSession(files["policy_fixed.onnx"], providers=["CPUExecutionProvider"])
        meta = sess.get_modelmeta().custom_metadata_map
        e = np.array(json.loads(meta["embedding"]))
        k = int(np.argmin(np.abs(golden["embeddings"] - e).sum(-1)))
        actions, raw = sess.run(["actions", "raw"], {"obs": golden["observations"].astype(np.float32)})
        ref = policies["numpy"]
        report["engines"]["onnxruntime_fixed"] = _compare(raw, actions, golden["raw"][k], golden["actions"][k],
                                                          ref.threshold, ref.binary, FLOAT32_TOLERANCE)
    report["ok"] = all(r["ok"] for r in report["engines"].values()) and report.get("modulate_onnx", {}).get("ok", True)
    return report
