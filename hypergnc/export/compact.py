"""Compact bundles: only what a flight with a fixed set of task embeddings needs, no generators on the device.

``compact_bundle(full, out)`` derives it from a verified full bundle (NumPy + onnx, no torch, no checkpoint):
for each selected task (default: the validated ones) its embedding (the task's range mean, as ``hypergnc eval``
and the golden vectors use), every layer's four weight rank-1 vectors for it and its dynamic bias, computed in
float64 from the generators; the base weight matrices stay. On the device ``hgnc_set_embedding`` picks the baked
vectors and forms the dynamic weights (no generator runs).

Measured choice (Int-Ball2, 6 validated tasks, float32 flash): each task's dynamic weights would cost 3,664
numbers a task (88 KB for six); the eight rank-1 vectors of every layer 582 numbers a task over the 3,664 base
weights (an image of 33.6 KB, over the 32 KB budget); the weight vectors with the dynamic bias itself (a bias
is only out numbers: 2 out + 2 head values less) 496 numbers a task, base biases dropped: 31.1 KB. The full
generators are 209 KB.

bundle/  spec.json (the selected tasks only)  config.yaml  weights.npz  policy.onnx  policy.h  golden.npz
         manifest.json ("variant": "compact", the full bundle's manifest SHA-256)
"""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np

from hypergnc.bundle import BUNDLE_FORMAT_VERSION, MANIFEST, bundle_dir, read_verified, sha256_bytes, write_manifest
from hypergnc.errors import UserError
from hypergnc.export.c_header import header
from hypergnc.runtime.network import Network


class CompactError(UserError, ValueError):
    pass


def select_tasks(spec_dict: dict, tasks: str | list[str]) -> list[dict]:
    """``"validated"``, ``"all"`` or a list of task names (in the spec's order)."""
    known = [t["name"] for t in spec_dict["tasks"]]
    if tasks == "validated":
        chosen = [t for t in spec_dict["tasks"] if t.get("validated") is True]
        if not chosen:
            raise CompactError("the bundle marks no task validated (export it with --eval); name the tasks instead")
        return chosen
    if tasks == "all":
        return list(spec_dict["tasks"])
    unknown = sorted(set(tasks) - set(known))
    if unknown:
        raise CompactError(f"unknown task(s) {', '.join(unknown)}; the bundle has {', '.join(known)}")
    return [t for t in spec_dict["tasks"] if t["name"] in tasks]


def read_full_hypernet(source, error, what: str, refuse_int8: bool = False):
    """(source dir, manifest, files, spec dict, PolicySpec, weight arrays, Network) of a verified full hypernet
    bundle, the source of a compact or an int8 bundle; ``error`` (naming what is made) for any other kind."""
    from hypergnc.spec import PolicySpec

    source = bundle_dir(source)
    manifest, files = read_verified(source, required=("spec.json", "weights.npz", "golden.npz"))
    spec_dict = json.loads(files["spec.json"].decode())
    full_spec = PolicySpec.from_dict(spec_dict)
    with np.load(io.BytesIO(files["weights.npz"]), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    if refuse_int8 and "l0.qweight" in arrays:
        raise error(f"{source}: already an int8 bundle; quantize the full bundle it came from")
    net = Network(arrays, dict(spec_dict["network"]))
    if net.kind != "hyper" or net.compact:
        raise error(f"{source}: {what} bundle is made from a full hypernet bundle (this one is "
                    f"{'compact' if net.compact else net.kind})")
    return source, manifest, files, spec_dict, full_spec, arrays, net


def compact_bundle(source: str | Path, out_dir: str | Path, tasks: str | list[str] = "validated",
                   overwrite: bool = False) -> dict:
    """Write the compact bundle of ``source`` (a verified full hypernet bundle) into ``out_dir``; its manifest."""
    import onnx

    from hypergnc.export.onnx_writer import policy_model
    from hypergnc.spec import PolicySpec

    source, manifest, files, spec_dict, full_spec, arrays, net = read_full_hypernet(source, CompactError,
                                                                                    "a compact")
    chosen = select_tasks(spec_dict, tasks)
    by_name = {t.name: t for t in full_spec.tasks}
    embeddings = np.array([by_name[t["name"]].embedding_mean() for t in chosen], dtype=np.float64)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise CompactError(f"{out} is not empty; pass --force to replace it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)

    compact = {k: v for k, v in arrays.items() if not (".gen" in k or ".heads." in k)}
    compact["embeddings"] = embeddings
    for i, layer in enumerate(net.layers):
        o, n = layer.shape
        rows = []
        for e in embeddings:
            heads = layer.heads_weight @ _hidden(net, layer, e) + layer.heads_bias
            q_ws, k_ws, q_wa, k_wa, q_bs, k_bs, q_ba, k_ba = np.split(heads, np.cumsum([o, n, o, n, o, 1, o])[:])
            b_dyn = layer.bias * (1.0 + net.scale * q_bs * k_bs) + net.scale * q_ba * k_ba
            rows.append(np.concatenate([q_ws, k_ws, q_wa, k_wa, b_dyn]))
        compact[f"l{i}.vectors"] = np.stack(rows)
    # The vectors stay float64 (as computed) for the NumPy runtime; policy.h rounds them to float32 for the device.
    cnet = Network(compact, dict(spec_dict["network"]))

    spec_dict = dict(spec_dict, tasks=chosen)
    spec_text = PolicySpec.from_dict(spec_dict).to_json()
    (out / "spec.json").write_text(spec_text)
    if "config.yaml" in files:
        (out / "config.yaml").write_bytes(files["config.yaml"])
    buf = io.BytesIO()
    np.savez_compressed(buf, **compact)
    (out / "weights.npz").write_bytes(buf.getvalue())
    meta = {"hypergnc_format_version": str(BUNDLE_FORMAT_VERSION), "spec_sha256": sha256_bytes(spec_text.encode()),
            "robot": full_spec.robot, "spec_json": spec_text, "variant": "compact"}
    kind, thr = full_spec.action.kind, full_spec.action.threshold
    onnx.save_model(policy_model(cnet, kind, thr, meta), out / "policy.onnx")
    (out / "policy.h").write_text(header(cnet, kind, thr, len(full_spec.embedding_dims),
                                         f"hypergnc compact policy: {full_spec.robot}, tasks "
                                         f"{', '.join(t['name'] for t in chosen)}"))
    # Golden vectors: the full bundle's own rows for the baked embeddings (torch, float64, at export).
    with np.load(io.BytesIO(files["golden.npz"]), allow_pickle=False) as g:
        golden = {k: g[k] for k in g.files}
    rows = [int(np.argmin(np.abs(golden["embeddings"] - e).max(axis=1))) for e in embeddings]
    if any(np.abs(golden["embeddings"][r] - e).max() > 1e-9 for r, e in zip(rows, embeddings)):
        raise CompactError(f"{source}: golden.npz lacks a selected task's embedding")
    np.savez_compressed(out / "golden.npz", embeddings=embeddings, observations=golden["observations"],
                        raw=golden["raw"][rows], actions=golden["actions"][rows])
    names = ["spec.json", "weights.npz", "policy.onnx", "policy.h", "golden.npz"]
    names += ["config.yaml"] if "config.yaml" in files else []
    return write_manifest(out, names, manifest.get("source_checkpoint_sha256"),
                          extra={"variant": "compact",
                                 "full_bundle_manifest_sha256": sha256_bytes((source / MANIFEST).read_bytes())})


def _hidden(net: Network, layer, e: np.ndarray) -> np.ndarray:
    """A layer's generator output for embedding ``e`` (float64), the heads' input."""
    from hypergnc.runtime.network import ACTIVATIONS

    act = ACTIVATIONS[net.generator_activation]
    h = np.asarray(e, dtype=np.float64)
    for w, b in layer.gen:
        h = act(w @ h + b)
    return h
