"""Export bundles and the NumPy / ONNX Runtime policy: parity, verification, refusal of altered bundles."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from click.testing import CliRunner
from conftest import ROOT

from hypergnc.cli import main
from hypergnc.export.bake import export_bundle, torch_actions
from hypergnc.runtime import BundleError, Policy, load_golden
from hypergnc.train.config import preset
from hypergnc.train.evaluate import LoadedPolicy
from hypergnc.train.runner import Runner, latest_checkpoint

ROBOTS = ("intball2", "floating_platform")


def _checkpoint(tmp_path_factory, robot):
    run = tmp_path_factory.mktemp(f"run_{robot}")
    cfg = preset("hypergnc", robot)
    cfg.env.envs_per_task = 8
    cfg.ppo.num_mini_batches = 2
    cfg.ppo.num_learning_epochs = 1
    cfg.save_interval = 1
    runner = Runner(cfg, run)
    runner.learn(1)
    torch.manual_seed(5)
    with torch.no_grad():  # an untrained hypernet barely modulates: make the modulation matter for parity
        for layer in runner.alg.actor.mlp.layers:
            layer.heads.weight.normal_(std=0.05)
            layer.heads.bias.normal_(std=0.05)
    runner.iteration += 1
    runner.save()
    return latest_checkpoint(run)


@pytest.fixture(scope="module", params=ROBOTS)
def bundle(request, tmp_path_factory):
    ckpt = _checkpoint(tmp_path_factory, request.param)
    out = tmp_path_factory.mktemp(f"bundle_{request.param}")
    export_bundle(ckpt, out, embedding=(1.0, 1.0, 0.0, 1.0, 0.0), overwrite=True)
    return {"robot": request.param, "dir": out, "ckpt": ckpt}


def test_bundle_files_and_onnx_are_valid(bundle):
    files = {p.name for p in bundle["dir"].iterdir()}
    assert files == {"spec.json", "config.yaml", "weights.npz", "modulate.onnx", "policy.onnx", "policy_fixed.onnx",
                     "policy.h", "golden.npz", "manifest.json"}
    for name in ("modulate.onnx", "policy.onnx", "policy_fixed.onnx"):
        model = onnx.load(bundle["dir"] / name, load_external_data=False)
        onnx.checker.check_model(model, full_check=True)
        assert model.opset_import[0].version == 18
        meta = {p.key: p.value for p in model.metadata_props}
        assert meta["hypergnc_format_version"] == "1" and len(meta["spec_sha256"]) == 64
        for t in model.graph.initializer:
            assert t.data_location != onnx.TensorProto.EXTERNAL
    inputs = [i.name for i in onnx.load(bundle["dir"] / "policy.onnx").graph.input]
    assert inputs[0] == "obs" and "W0" in inputs and "b2" in inputs


@pytest.mark.parametrize("robot", ROBOTS)
def test_shipped_onnx_is_readable_in_netron(robot):
    """Every node named by its place and unique, inputs and outputs documented (the slot layout, the thrusters),
    the bundle's spec.json in the metadata."""

    bundle = ROOT / "models" / robot / "bundle"
    spec_text = (bundle / "spec.json").read_text()
    for name in ("modulate.onnx", "policy.onnx", "policy_fixed.onnx"):
        model = onnx.load(bundle / name)
        names = [n.name for n in model.graph.node]
        assert all(names) and len(set(names)) == len(names), name
        assert all("/" in n for n in names if n not in ("actions", "raw")), name
        assert all(v.doc_string for v in list(model.graph.input) + list(model.graph.output)), name
        meta = {p.key: p.value for p in model.metadata_props}
        assert meta["spec_json"] == spec_text
    obs_doc = onnx.load(bundle / "policy.onnx").graph.input[0].doc_string
    assert "goal_pos" in obs_doc and "prev_actions" in obs_doc
    assert "thruster 7" in onnx.load(bundle / "policy.onnx").graph.output[0].doc_string


def test_golden_parity_all_engines(bundle):
    result = CliRunner().invoke(main, ["verify", str(bundle["dir"])])
    assert result.exit_code == 0, result.output
    assert "numpy" in result.output and "onnxruntime_fixed" in result.output


def test_random_parity_torch_numpy_onnxruntime(bundle):
    policy = LoadedPolicy(bundle["ckpt"])
    rng = np.random.default_rng(0)
    obs = rng.normal(0, 1.5, size=(1000, policy.spec.obs_dim))
    engines = {e: Policy.load(bundle["dir"], engine=e) for e in ("numpy", "onnxruntime")}
    binary = policy.spec.action.kind == "binary"
    for _ in range(20):
        e = rng.uniform(0, 1, 5)
        raw_t, cmd_t = torch_actions(policy, obs, e)
        for name, p in engines.items():
            p.set_embedding(e)
            raw = np.stack([p.act_raw(o) for o in obs])
            assert np.abs(raw - raw_t).max() <= 1e-5, name
            if binary:
                cmd = np.stack([p.act(o) for o in obs[:200]])
                near = np.abs(raw_t[:200] - 0.5) <= 1e-5
                assert ((cmd == cmd_t[:200]) | near).all(), name


def test_runtime_imports_without_torch(bundle):
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import numpy as np\n"
        "from hypergnc.runtime import Policy\n"
        f"p = Policy.load({str(bundle['dir'])!r})\n"
        "print(p.act(np.zeros(p.obs_dim)).shape)\n"
        "assert 'torch' not in [m.split('.')[0] for m in sys.modules if sys.modules[m] is not None]\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "(8,)" in out.stdout


def test_flipped_byte_in_any_file_is_refused(bundle, tmp_path):
    for path in sorted(bundle["dir"].iterdir()):
        if path.name == "manifest.json":
            continue
        copy = tmp_path / path.name.replace(".", "_")
        shutil.copytree(bundle["dir"], copy)
        data = bytearray((copy / path.name).read_bytes())
        data[len(data) // 2] ^= 0x01
        (copy / path.name).write_bytes(bytes(data))
        with pytest.raises(BundleError, match=path.name):
            Policy.load(copy)


def test_missing_file_and_unknown_version_are_refused(bundle, tmp_path):
    copy = tmp_path / "b"
    shutil.copytree(bundle["dir"], copy)
    (copy / "weights.npz").unlink()
    with pytest.raises(BundleError, match="weights.npz: missing"):
        Policy.load(copy)
    shutil.rmtree(copy)
    shutil.copytree(bundle["dir"], copy)
    m = json.loads((copy / "manifest.json").read_text())
    m["format_version"] = 7
    (copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="unknown bundle format version 7"):
        Policy.load(copy)


def _shifted_golden(bundle, tmp_path, shift: float):
    from hypergnc.bundle import write_manifest

    copy = tmp_path / f"b{shift:g}"
    shutil.copytree(bundle["dir"], copy)
    g = load_golden(copy)
    g["raw"] = g["raw"] + shift
    np.savez(copy / "golden.npz", **g)
    m = json.loads((copy / "manifest.json").read_text())
    write_manifest(copy, list(m["files"]), m["source_checkpoint_sha256"])
    return copy


def test_verify_fails_on_wrong_golden(bundle, tmp_path):
    from hypergnc.export.verify import verify_bundle

    result = CliRunner().invoke(main, ["verify", str(_shifted_golden(bundle, tmp_path, 1e-3))])
    assert result.exit_code == 1 and "FAILED" in result.output
    # Each engine at its own tolerance: 3e-4 is over the float32 engines' 1e-4, 3e-5 only over the float64
    # runtime's 1e-5 (ONNX Runtime's float32 rounding is measured up to 3.2e-5 on a shipped policy).
    engines = verify_bundle(_shifted_golden(bundle, tmp_path, 3e-4))["engines"]
    assert set(engines) == {"numpy", "onnxruntime", "onnxruntime_fixed"}
    assert not any(r["ok"] for r in engines.values()), engines
    engines = verify_bundle(_shifted_golden(bundle, tmp_path, 3e-5))["engines"]
    assert not engines["numpy"]["ok"] and engines["onnxruntime"]["ok"] and engines["onnxruntime_fixed"]["ok"], engines


def test_invalid_embedding_and_observation(bundle):
    p = Policy.load(bundle["dir"])
    with pytest.raises(ValueError, match="embedding must have 5 values"):
        p.set_embedding([1, 0, 0])
    with pytest.raises(ValueError, match="embedding att is not finite"):
        p.set_embedding([1, float("nan"), 0, 0, 0])
    with pytest.raises(ValueError, match=r"embedding vel = 1.5 is outside \[0, 1\]"):
        p.set_embedding([1, 0, 1.5, 0, 0])
    with pytest.raises(ValueError, match="observation must have shape"):
        p.act(np.zeros(p.obs_dim + 1))
    bad = np.zeros(p.obs_dim)
    bad[p.spec.slot("goal_pos").offset] = np.inf
    with pytest.raises(ValueError, match="not finite.*goal_pos"):
        p.act(bad)


def test_set_embedding_recomputes_only_on_change_and_blends(bundle):
    p = Policy.load(bundle["dir"])
    n = p.embedding_updates
    assert p.set_embedding([1, 1, 0, 1, 0]) is True
    assert p.set_embedding([1, 1, 0, 1, 0]) is False
    assert p.embedding_updates == n + 1
    target = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    p.set_embedding(target, blend_steps=4)
    obs = np.zeros(p.obs_dim)
    p.act(obs)
    assert np.allclose(p.embedding, [0.75, 0.75, 0.25, 0.75, 0.0])
    for _ in range(3):
        p.act(obs)
    assert np.array_equal(p.embedding, target)
    ref = Policy.load(bundle["dir"])
    ref.set_embedding(target)
    np.testing.assert_allclose(p.act(obs), ref.act(obs), atol=1e-12)


def test_export_refuses_a_non_empty_directory(bundle, tmp_path):
    (tmp_path / "x").write_text("keep me")
    result = CliRunner().invoke(main, ["export", str(bundle["ckpt"]), "--out", str(tmp_path)])
    assert result.exit_code != 0 and "--force" in result.output
    assert (tmp_path / "x").read_text() == "keep me"


def test_demo_flies_a_mission_file(bundle, tmp_path):
    dim = 3 if bundle["robot"] == "intball2" else 2
    att = [1, 0, 0, 0] if dim == 3 else 0.5
    mission = {"phases": [{"task": "docking", "goal": [1.0] * dim, "goal_att": att, "duration_s": 2},
                          {"task": "stabilization", "duration_s": 1, "embedding": [1, 0, 1, 1, 0]}]}
    path = tmp_path / "mission.json"
    path.write_text(json.dumps(mission))
    out = tmp_path / "result.json"
    # This bundle was exported without an evaluation: its tasks are not validated and the flight side refuses them.
    result = CliRunner().invoke(main, ["demo", "--model", str(bundle["dir"]), "--mission", str(path)])
    assert result.exit_code != 0 and "never evaluated" in result.output
    result = CliRunner().invoke(main, ["demo", "--model", str(bundle["dir"]), "--mission", str(path),
                                       "--json", str(out), "--allow-unvalidated"])
    assert result.exit_code == 0, result.output
    phases = json.loads(out.read_text())["phases"]
    assert [p["task"] for p in phases] == ["docking", "stabilization"]
    assert phases[1]["embedding"] == [1, 0, 1, 1, 0] and "e_p" in phases[0]
    mission["phases"][0]["goal"] = [1.0]
    path.write_text(json.dumps(mission))
    result = CliRunner().invoke(main, ["demo", "--model", str(bundle["dir"]), "--mission", str(path)])
    assert result.exit_code != 0 and "mission phase 1.goal" in result.output


def _tiny_checkpoint(tmp_path, method, robot="intball2"):
    cfg = preset(method, robot)
    cfg.env.envs_per_task = 4
    cfg.ppo.num_mini_batches = 2
    cfg.ppo.num_learning_epochs = 1
    cfg.save_interval = 1
    runner = Runner(cfg, tmp_path / method)
    runner.learn(1)
    return latest_checkpoint(tmp_path / method)


def test_plain_mlp_policy_exports_and_verifies(tmp_path):
    out = tmp_path / "bundle"
    export_bundle(_tiny_checkpoint(tmp_path, "mtrl"), out)
    assert not (out / "modulate.onnx").exists()
    result = CliRunner().invoke(main, ["verify", str(out)])
    assert result.exit_code == 0, result.output
    p = Policy.load(out, engine="onnxruntime")
    assert p.act(np.zeros(p.obs_dim)).shape == (8,)


def test_export_refuses_actors_that_read_task_ids(tmp_path):
    result = CliRunner().invoke(main, ["export", str(_tiny_checkpoint(tmp_path, "mtrl_taskid")), "--out",
                                       str(tmp_path / "b")])
    assert result.exit_code != 0 and "mtrl_taskid" in result.output and "policy observation only" in result.output


@pytest.mark.parametrize("tamper", ["version_true", "empty_name", "entry_not_object", "fifo", "directory",
                                    "sha_not_string", "path_like_name"])
def test_tampered_manifests_are_refused_not_crashed(bundle, tmp_path, tamper):
    """Each of these crashed (IsADirectoryError, AttributeError) or blocked (a FIFO) Policy.load, or passed."""
    copy = tmp_path / "b"
    shutil.copytree(bundle["dir"], copy)
    m = json.loads((copy / "manifest.json").read_text())
    if tamper == "version_true":
        m["format_version"] = True
    elif tamper == "empty_name":
        m["files"][""] = {"sha256": "0" * 64}
    elif tamper == "entry_not_object":
        m["files"]["spec.json"] = 5
    elif tamper == "fifo":
        os.mkfifo(copy / "extra.bin")
        m["files"]["extra.bin"] = {"sha256": "0" * 64}
    elif tamper == "directory":
        (copy / "sub").mkdir()
        m["files"]["sub"] = {"sha256": "0" * 64}
    elif tamper == "sha_not_string":
        m["files"]["spec.json"] = {"sha256": 12345}
    elif tamper == "path_like_name":  # a name that walks out of the bundle to a file whose hash the attacker knows
        m["files"]["../outside.txt"] = {"sha256": "0" * 64}
        (tmp_path / "outside.txt").write_text("x")
    (copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError):
        Policy.load(copy)


@pytest.mark.parametrize("field,value,message", [("control_dt", 0.0, "control_dt"),
                                                 ("threshold", -1.0, "threshold"),
                                                 ("threshold", 1.0, "threshold")])
def test_spec_values_out_of_range_are_refused(bundle, field, value, message):
    from hypergnc.spec import PolicySpec, SpecError

    data = json.loads(Policy.load(bundle["dir"]).spec.to_json())
    if field == "threshold":
        data["action"]["threshold"] = value
    else:
        data[field] = value
    with pytest.raises(SpecError, match=message):
        PolicySpec.from_dict(data)


def test_signed_manifest_is_required_and_checked_with_a_key(bundle, tmp_path):
    """The manifest is integrity; with a lab key it is also authenticity: a re-hashed tampering is refused."""
    from hypergnc.bundle import sha256_bytes, sign_manifest

    key, other = os.urandom(32), os.urandom(32)
    copy = tmp_path / "b"
    shutil.copytree(bundle["dir"], copy)
    with pytest.raises(BundleError, match="manifest.sig: missing"):
        Policy.load(copy, key=key)
    sign_manifest(copy, key)
    assert Policy.load(copy, key=key).spec.robot == bundle["robot"]
    with pytest.raises(BundleError, match="does not match this key"):
        Policy.load(copy, key=other)
    # An attacker alters a file and regenerates its hash: integrity passes, the signature does not.
    m = json.loads((copy / "manifest.json").read_text())
    data = bytearray((copy / "weights.npz").read_bytes())
    data[-10] ^= 1
    (copy / "weights.npz").write_bytes(bytes(data))
    m["files"]["weights.npz"]["sha256"] = sha256_bytes(bytes(data))
    (copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="does not match this key"):
        Policy.load(copy, key=key)


@pytest.mark.parametrize("robot", ["intball2", "floating_platform"])
def test_the_actor_is_rebuilt_from_the_checkpoint_alone(robot, monkeypatch):
    """LoadedPolicy (eval's and export's actor) reads the config, spec and state dict: no simulator or env is
    built for it, and it acts as the shipped bundle does."""
    from hypergnc.envs import MultiTaskEnv

    def refuse(*a, **k):
        raise AssertionError("an env was built to rebuild the actor")

    monkeypatch.setattr(MultiTaskEnv, "__init__", refuse)
    root = Path(__file__).resolve().parents[2] / "models" / robot
    policy = LoadedPolicy(root / "checkpoint.pt")
    golden = np.load(root / "bundle" / "golden.npz")
    from hypergnc.export.bake import torch_actions

    raw, _ = torch_actions(policy, golden["observations"], golden["embeddings"][0])
    np.testing.assert_allclose(raw, golden["raw"][0], atol=1e-9)
