"""``hypergnc export``: bake a checkpoint into a verified bundle.

bundle/  spec.json  config.yaml  weights.npz  modulate.onnx  policy.onnx  [policy_fixed.onnx]  policy.h
         golden.npz  manifest.json
"""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import torch

from hypergnc.bundle import BUNDLE_FORMAT_VERSION, sha256_bytes, sha256_file, write_manifest
from hypergnc.errors import UserError
from hypergnc.runtime.network import Network
from hypergnc.spec import SPEC_VERSION, PolicySpec
from hypergnc.tasks import TASKS
from hypergnc.train.checkpoint import LoadedPolicy
from hypergnc.train.models import to_network


class ExportError(UserError, ValueError):
    pass


def extract(policy: LoadedPolicy) -> tuple[dict[str, np.ndarray], dict]:
    """NumPy arrays and the network description of a checkpoint's actor."""
    actor = policy.actor
    if list(policy.obs_groups["actor"]) != ["policy"]:
        raise ExportError(f"method {policy.cfg.method!r}: its actor reads {policy.obs_groups['actor']}; export "
                          "supports actors that read the policy observation only (hypergnc*, mtrl, single)")
    continuous = policy.spec.action.kind == "continuous"
    arrays, info = to_network(actor, policy.cfg.model.actor_activation, policy.cfg.model.generator_activation,
                              "beta" if continuous else "gaussian")
    return arrays, info


@torch.inference_mode()
def torch_actions(policy: LoadedPolicy, obs: np.ndarray, embedding: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The checkpoint's own torch actor (its rank-1 training forward, run in float64 so that the golden values
    carry no float32 rounding) on (M, obs_dim) observations with one embedding: (raw, command)."""
    import copy

    from tensordict import TensorDict

    if not hasattr(policy, "_actor64"):
        policy._actor64 = copy.deepcopy(policy.actor).double()
    m = obs.shape[0]
    o = torch.as_tensor(obs, dtype=torch.float64)
    td = TensorDict({"policy": o, "critic": o, "embedding": torch.as_tensor(embedding, dtype=torch.float64)
                     .expand(m, -1).clone()}, batch_size=[m])
    raw = policy._actor64(td).numpy()
    raw = np.clip(raw, 0.0, 1.0) if policy.spec.action.distribution == "gaussian" else raw
    cmd = (raw > policy.spec.action.threshold).astype(np.float64) if policy.spec.action.kind == "binary" else raw
    return raw, cmd


def sample_observations(policy: LoadedPolicy, per_task: int = 8, steps: int = 20, seed: int = 7) -> np.ndarray:
    """Realistic observations: every task's env flown by the policy for a few steps."""
    out = []
    for i, task in enumerate(TASKS):
        env = policy.make_env(task, per_task, seed=seed + i)
        obs = env.get_observations()
        with torch.inference_mode():
            for _ in range(steps):
                obs, *_ = env.step(policy.act(obs))
        out.append(obs["policy"].double().numpy())
    return np.concatenate(out)


def onnx_docs(spec: PolicySpec) -> dict[str, str]:
    """Doc strings of the ONNX inputs and outputs: the observation's slots, the embedding, the thrusters."""
    from hypergnc.robots import load_robot

    slots = "; ".join(f"[{s.offset}:{s.offset + s.size}] {s.name} ({s.unit}, {s.frame}): {s.description}"
                      for s in spec.obs_slots)
    robot = load_robot(spec.robot)
    thrusters = "; ".join(f"[{i}] thruster {i} at {tuple(round(x, 3) for x in p)} m pushing "
                          f"{tuple(round(x, 3) for x in d)}"
                          for i, (p, d) in enumerate(zip(robot.thruster_pos_b, robot.thruster_dir_b)))
    a = spec.action
    meaning = (f"valve open (1) or closed (0), {a.max_thrust:g} N when open" if a.kind == "binary" else
               f"thrust = command x {a.max_thrust:g} N")
    return {"obs": f"policy observation, {spec.obs_dim} numbers (zero where the task does not use a slot): {slots}",
            "embedding": f"mission embedding (1, {len(spec.embedding_dims)}) in [0, 1]: "
                         f"{', '.join(spec.embedding_dims)}",
            "actions": f"thruster command in [0, 1], one per thruster ({meaning}), body frame: {thrusters}",
            "graph": f"hypergnc {spec.method or ''} policy for {spec.robot} at {1 / spec.control_dt:g} Hz"}


def export_bundle(checkpoint: str | Path, out_dir: str | Path, embedding: tuple[float, ...] | None = None,
                  overwrite: bool = False, validated: dict[str, bool] | None = None) -> dict:
    """``validated``: {task: passed evaluation} (``tasks.validated_tasks`` of an eval JSON), written per task into
    spec.json; tasks not in it stay null (not evaluated)."""
    from hypergnc.export.c_header import header
    from hypergnc.export.onnx_writer import modulate_model, policy_model
    from hypergnc.runtime.policy import validate_embedding

    checkpoint = Path(checkpoint)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise ExportError(f"{out} is not empty; pass --force to replace it")
        shutil.rmtree(out)
    if embedding is not None:
        embedding = tuple(validate_embedding(embedding))
    policy = LoadedPolicy(checkpoint)
    arrays, info = extract(policy)
    spec_dict = policy.spec.to_dict()
    for t in spec_dict["tasks"]:
        t["validated"] = (validated or {}).get(t["name"])
    spec_dict["normalizer"] = {"mean": arrays["norm_mean"].tolist(), "std": arrays["norm_std"].tolist()}
    spec_dict.update(network=info, method=policy.cfg.method, iteration=policy.ckpt["iteration"],
                     normalizer_eps=float(arrays["norm_eps"]), version=SPEC_VERSION)
    spec = PolicySpec.from_dict(json.loads(json.dumps(spec_dict)))
    out.mkdir(parents=True, exist_ok=True)
    spec_text = spec.to_json()
    (out / "spec.json").write_text(spec_text)
    (out / "config.yaml").write_text(policy.ckpt["config_yaml"])
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    (out / "weights.npz").write_bytes(buf.getvalue())
    net = Network(arrays, info)
    meta = {"hypergnc_format_version": str(BUNDLE_FORMAT_VERSION), "spec_sha256": sha256_bytes(spec_text.encode()),
            "robot": spec.robot, "spec_json": spec_text}
    docs = onnx_docs(spec)
    files = ["spec.json", "config.yaml", "weights.npz", "policy.onnx", "policy.h", "golden.npz"]
    kind, thr = spec.action.kind, spec.action.threshold
    import onnx

    if net.kind == "hyper":
        onnx.save_model(modulate_model(net, meta, docs), out / "modulate.onnx")
        files.append("modulate.onnx")
    onnx.save_model(policy_model(net, kind, thr, meta, docs=docs), out / "policy.onnx")
    if embedding is not None:
        onnx.save_model(policy_model(net, kind, thr, dict(meta, embedding=json.dumps(list(embedding))),
                                     fixed=net.modulate(np.array(embedding)), docs=docs), out / "policy_fixed.onnx")
        files.append("policy_fixed.onnx")
    (out / "policy.h").write_text(header(net, kind, thr, len(spec.embedding_dims),
                                         f"hypergnc policy: {spec.robot}, method {policy.cfg.method}, "
                                         f"iteration {policy.ckpt['iteration']}"))
    # Golden vectors: every task's mean embedding (plus the baked one) on realistic observations.
    embeddings = [t.embedding_mean() for t in spec.tasks]
    if embedding is not None:
        embeddings.append(embedding)
    emb = np.array(embeddings, dtype=np.float64)
    obs = sample_observations(policy)
    raw, cmd = zip(*(torch_actions(policy, obs, e) for e in emb))
    np.savez_compressed(out / "golden.npz", embeddings=emb, observations=obs, raw=np.stack(raw), actions=np.stack(cmd))
    manifest = write_manifest(out, files, sha256_file(checkpoint))
    return manifest
