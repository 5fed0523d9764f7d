"""int8 bundles (``hypergnc export BUNDLE_OR_CHECKPOINT --out DIR --quantize int8 [--embeddings ...]``): NumPy +
onnx, no torch for the bundle itself (the closed-loop check in ``closed_loop`` flies it in the torch simulator).

What is quantized, and why (figures: ``firmware_ref/README.md``, measured on both shipped bundles):

- **Weights**: for each selected task's embedding (its range mean, as the golden vectors and the compact bundle
  use) every layer's dynamic weights are formed in float64 from the generators and quantized to int8,
  symmetric, one scale per output channel (row): s = max|W_row| / 127, q = round(W / s). The generators stay
  off the device: quantizing them and forming the dynamic weights on board would need floating-point
  set_embedding arithmetic (soft-float on an M0+/M3) and a second rounding whose ties float32 and float64
  resolve differently, so NumPy and C would no longer agree bit for bit.
- **Activations**: integers as well, so that every multiply-accumulate of ``hgnc_act`` is an integer one (the
  point on an M0+/M3 without FPU). The input is the normalized observation as **int16**, one step per observation
  number (per feature: the normalizer already is a per-feature affine map, so this costs nothing on the device),
  calibrated on the bundle's golden observations (every task flown 20 steps) as headroom x max|x| / 32767; the
  layer-0 weights carry the steps (W diag(step)) before their per-row quantization. An int8 input was measured
  first: a step of 1/127 of the calibration range is a dead band around the goal (Int-Ball2 docking in closed
  loop: e_p 0.019 m with int8 inputs, 0.0099 m with int16, 0.0008 m float), and int16 x int8 products cost the same
  on a Cortex-M (one 32-bit multiply-accumulate). One step per tensor instead of per feature was measured worse
  (``compare_input_scales``: 2x the largest golden deviation). Hidden activations are tanh outputs, in [-1, 1]:
  int8 at step 1/127, no calibration.
- **Kept in float32**: the biases, the per-row multipliers, the per-output epilogue y = acc * m + b (80 numbers
  a call on Int-Ball2) and the head (Beta mean / clip / threshold): a few hundred float operations a call,
  against the ~3,600 integer multiply-accumulates.

bundle/  spec.json (the selected tasks; ``validated`` per task only where the float bundle validated it and the
         int8 policy passed the same criteria in closed loop)  config.yaml  weights.npz  policy.onnx (QDQ)
         policy.h (int8)  golden.npz (int8 reference + the float bundle's outputs)  [closed_loop.json]
         manifest.json ("variant": "int8", the measured parity to the float bundle, the full bundle's hash)
"""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np

from hypergnc.bundle import BUNDLE_FORMAT_VERSION, MANIFEST, sha256_bytes, write_manifest
from hypergnc.errors import UserError
from hypergnc.export.compact import CompactError, read_full_hypernet, select_tasks
from hypergnc.runtime.network import Network
from hypergnc.runtime.policy_int8 import LEVELS, TANH_THRESHOLDS, Int8Network

HEADROOM = 1.25
"""Input calibration: the step covers 1.25x the largest normalized value seen in the golden observations (20 steps
into each task's episodes), so larger errors at an episode's start saturate later; measured in closed loop."""

SCHEMES = ("int8",)


class QuantizeError(UserError, ValueError):
    pass


def quantize_rows(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric int8 per output channel: (q (out, in) int8 in [-127, 127], scale (out,) float32) with
    w ≈ q * scale[:, None]; an all-zero row gets scale 1."""
    w = np.asarray(w, dtype=np.float64)
    peak = np.abs(w).max(axis=1)
    scale = np.where(peak > 0, peak / LEVELS, 1.0).astype(np.float32)
    q = np.clip(np.rint(w / scale.astype(np.float64)[:, None]), -LEVELS, LEVELS).astype(np.int8)
    return q, scale


def input_steps(net: Network, observations: np.ndarray, headroom: float = HEADROOM,
                per_feature: bool = True, bits: int = 16) -> np.ndarray:
    """The normalized input's quantization step per observation number (obs_dim,), from calibration
    observations (M, obs_dim)."""
    x = (np.asarray(observations, dtype=np.float64) - net.norm_mean) / (net.norm_std + net.norm_eps)
    peak = np.abs(x).max(axis=0) if per_feature else np.full(x.shape[1], np.abs(x).max())
    peak = np.where(peak > 0, peak, 1.0)  # a number always zero in calibration: step 1/127 of one std
    return (headroom * peak / ((1 << (bits - 1)) - 1)).astype(np.float32)


def quantize_network(net: Network, embeddings: np.ndarray, calibration: np.ndarray, headroom: float = HEADROOM,
                     per_feature: bool = True, input_bits: int = 16) -> dict[str, np.ndarray]:
    """The int8 ``weights.npz`` arrays (``hypergnc.runtime.policy_int8``) of a full hypernet for ``embeddings``."""
    if net.kind != "hyper" or net.compact:
        raise QuantizeError("int8 bundles are made from a full hypernet bundle (generators included)")
    if net.activation != "tanh":
        raise QuantizeError(f"int8 export quantizes tanh hidden layers (step 1/127); this policy uses "
                            f"{net.activation!r}")
    step = input_steps(net, calibration, headroom, per_feature, input_bits)
    step64 = step.astype(np.float64)
    gain = (1.0 / ((net.norm_std + net.norm_eps) * step64)).astype(np.float32)
    offset = (-net.norm_mean.astype(np.float32) * gain).astype(np.float32)
    arrays: dict[str, np.ndarray] = {
        "embeddings": np.asarray(embeddings, dtype=np.float64), "input_gain": gain, "input_offset": offset,
        "input_scale": step, "input_bits": np.int32(input_bits), "hidden_scale": np.float32(1.0 / LEVELS),
        "tanh_thresholds": TANH_THRESHOLDS.copy()}
    layers: list[dict[str, list]] = [{"qweight": [], "weight_scale": [], "multiplier": [], "bias": []}
                                     for _ in net.layers]
    for e in arrays["embeddings"]:
        for i, (w, b) in enumerate(net.modulate(e)):
            if i == 0:
                w = w * step64[None, :]  # its input is x_q: the steps folded in before the row quantization
            q, s = quantize_rows(w)
            m = s if i == 0 else (s.astype(np.float64) / LEVELS).astype(np.float32)
            for name, value in (("qweight", q), ("weight_scale", s), ("multiplier", m),
                                ("bias", np.asarray(b, dtype=np.float32))):
                layers[i][name].append(value)
    for i, layer in enumerate(layers):
        for name, values in layer.items():
            arrays[f"l{i}.{name}"] = np.stack(values)
    return arrays


def compare_input_scales(net: Network, embeddings: np.ndarray, observations: np.ndarray) -> dict:
    """max |raw_int8 - raw_float| on ``observations`` for per-feature and per-tensor input steps (the choice above)."""
    out = {}
    info = {"activation": net.activation, "output": net.output, "num_layers": len(net.layers)}
    for label, per_feature in (("per_feature", True), ("per_tensor", False)):
        q = Int8Network(quantize_network(net, embeddings, observations, per_feature=per_feature), info)
        out[label] = max(float(np.abs(q.raw(k, observations) - _float_raw(net, e, observations)).max())
                         for k, e in enumerate(embeddings))
    return out


def _float_raw(net: Network, e: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """The float bundle's last-layer output (B, out) in float64."""
    x = (np.asarray(obs, dtype=np.float64) - net.norm_mean) / (net.norm_std + net.norm_eps)
    dyn = net.modulate(e)
    for i, (w, b) in enumerate(dyn):
        x = x @ w.T + b
        if i < len(dyn) - 1:
            x = np.tanh(x)
    return x


def parity(qnet: Int8Network, net: Network, observations: np.ndarray, kind: str, threshold: float) -> dict:
    """The int8 network against the float one on ``observations`` for every baked embedding: the command
    (head output, in [0, 1]) and, for binary thrusters, how many valve decisions differ."""
    from hypergnc.runtime.network import head

    d_cmd, flips, n = 0.0, 0, 0
    for k, e in enumerate(qnet.embeddings):
        f = head(_float_raw(net, e, observations), net.output, "continuous", threshold)
        q = qnet.act(k, observations)
        d_cmd = max(d_cmd, float(np.abs(f - q).max()))
        if kind == "binary":
            flips += int(((f > threshold) != (q > threshold)).sum())
        n += f.size
    return {"max_abs_command_diff": d_cmd, "valve_flips": flips, "commands": n}


def int8_bundle(source: str | Path, out_dir: str | Path, tasks: str | list[str] = "all", overwrite: bool = False,
                validate=None, headroom: float = HEADROOM) -> dict:
    """Write the int8 bundle of ``source`` (a verified full hypernet bundle) into ``out_dir``; its manifest.

    ``validate(qnet, net, spec, tasks) -> {task: {"passed": bool, ...}}`` (``closed_loop.validate``) flies the
    int8 and the float policy; a task keeps ``validated: true`` only if it passed. Without it every task's flag
    becomes null (not evaluated as int8): the flight side then refuses the tasks unless told otherwise."""
    import onnx

    from hypergnc.export.c_header import int8_header
    from hypergnc.export.onnx_writer import int8_policy_model
    from hypergnc.runtime.network import head
    from hypergnc.spec import PolicySpec

    source, manifest, files, spec_dict, full_spec, _, net = read_full_hypernet(source, QuantizeError, "an int8",
                                                                                refuse_int8=True)
    try:
        chosen = select_tasks(spec_dict, tasks)
    except CompactError as exc:
        raise QuantizeError(str(exc)) from None
    by_name = {t.name: t for t in full_spec.tasks}
    embeddings = np.array([by_name[t["name"]].embedding_mean() for t in chosen], dtype=np.float64)
    with np.load(io.BytesIO(files["golden.npz"]), allow_pickle=False) as g:
        golden = {k: g[k] for k in g.files}
    rows = [int(np.argmin(np.abs(golden["embeddings"] - e).max(axis=1))) for e in embeddings]
    if any(np.abs(golden["embeddings"][r] - e).max() > 1e-9 for r, e in zip(rows, embeddings)):
        raise QuantizeError(f"{source}: golden.npz lacks a selected task's embedding")
    obs = golden["observations"]
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise QuantizeError(f"{out} is not empty; pass --force to replace it")
        shutil.rmtree(out)

    qarrays = quantize_network(net, embeddings, obs, headroom)
    qnet = Int8Network(qarrays, dict(spec_dict["network"]))
    kind, thr = full_spec.action.kind, full_spec.action.threshold
    golden_parity = parity(qnet, net, obs, kind, thr)
    closed = validate(qnet, net, full_spec, [t["name"] for t in chosen]) if validate else None
    chosen = [dict(t) for t in chosen]
    for t in chosen:
        t["validated"] = (bool(t.get("validated")) and bool(closed[t["name"]]["passed"])) if closed else None

    out.mkdir(parents=True, exist_ok=True)
    spec_text = PolicySpec.from_dict(dict(spec_dict, tasks=chosen)).to_json()
    (out / "spec.json").write_text(spec_text)
    names = ["spec.json", "weights.npz", "policy.onnx", "policy.h", "golden.npz"]
    if "config.yaml" in files:
        (out / "config.yaml").write_bytes(files["config.yaml"])
        names.append("config.yaml")
    buf = io.BytesIO()
    np.savez_compressed(buf, **qarrays)
    (out / "weights.npz").write_bytes(buf.getvalue())
    meta = {"hypergnc_format_version": str(BUNDLE_FORMAT_VERSION), "spec_sha256": sha256_bytes(spec_text.encode()),
            "robot": full_spec.robot, "spec_json": spec_text, "variant": "int8"}
    onnx.save_model(int8_policy_model(qnet, kind, thr, meta), out / "policy.onnx")
    (out / "policy.h").write_text(int8_header(qnet, kind, thr, len(full_spec.embedding_dims),
                                              f"hypergnc int8 policy: {full_spec.robot}, tasks "
                                              f"{', '.join(t['name'] for t in chosen)}"))
    raw = np.stack([qnet.raw(k, obs).astype(np.float64) for k in range(len(embeddings))])
    cmd = np.stack([head(r, net.output, kind, thr) for r in raw])
    np.savez_compressed(out / "golden.npz", embeddings=embeddings, observations=obs, raw=head(
        raw, net.output, "continuous", thr), actions=cmd, float_raw=golden["raw"][rows],
        float_actions=golden["actions"][rows])
    if closed is not None:
        (out / "closed_loop.json").write_text(json.dumps(closed, indent=1) + "\n")
        names.append("closed_loop.json")
    extra = {"variant": "int8", "full_bundle_manifest_sha256": sha256_bytes((source / MANIFEST).read_bytes()),
             "quantization": {"scheme": "int8", "weights": "symmetric per output channel",
                              "activations": "int8: input per feature (calibrated on golden.npz, headroom "
                                             f"{headroom:g}), hidden 1/127", "headroom": headroom,
                              "golden_parity_to_float": golden_parity,
                              "closed_loop": "closed_loop.json" if closed is not None else None}}
    return write_manifest(out, names, manifest.get("source_checkpoint_sha256"), extra=extra)
