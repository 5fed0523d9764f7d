"""The shipped models: each bundle verifies, and flown through the NumPy runtime in the torch simulator on a fixed
seed it stays within a margin of its recorded metrics (models/<robot>/regression.json)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ("floating_platform", "intball2")
# The run is seeded and deterministic on one machine; the margins absorb float differences across CPUs and library
# builds, which change individual episodes. So each metric may move by what its own per-episode spread makes
# plausible over the recorded episodes (n >= 32): errors by max(5 %, 2σ/√n), success rates and collision fractions
# by max(one episode, 2·sqrt(p(1-p)/n)). A model whose docking error grows by a third fails.
REL = 0.05


@pytest.mark.parametrize("robot", ROBOTS)
def test_shipped_model_folder_is_complete_and_verifies(robot):
    from hypergnc.export.verify import verify_bundle

    folder = ROOT / "models" / robot
    for name in ("bundle/manifest.json", "checkpoint.pt", "config.yaml", "eval.json", "README.md",
                 "regression.json"):
        assert (folder / name).exists(), name
    assert (folder / "returns.png").exists() or (folder / "plots" / "returns.png").exists()
    report = verify_bundle(folder / "bundle")
    assert report["ok"], report
    # The bundle is the export of the shipped checkpoint, not of some other one.
    from hypergnc.bundle import sha256_file

    manifest = json.loads((folder / "bundle" / "manifest.json").read_text())
    assert manifest["source_checkpoint_sha256"] == sha256_file(folder / "checkpoint.pt")


def allowed(name: str, value: float, std: float | None, n: int) -> tuple[str, float]:
    """("max" | "min", the bound) a re-run's mean of metric ``name`` must respect."""
    if name == "sr":  # percent of episodes
        p = value / 100.0
        return "min", value - 100.0 * max(1.0 / n, 2.0 * (p * (1.0 - p) / n) ** 0.5) - 1e-6
    if name == "collided":  # fraction of episodes
        return "max", value + max(1.0 / n, 2.0 * (value * (1.0 - value) / n) ** 0.5) + 1e-6
    spread = 2.0 * (std or 0.0) / n ** 0.5
    return "max", value + max(REL * abs(value), spread) + 1e-6


def test_margins_catch_a_worse_model():
    n = 32
    # platform docking as recorded: 5.5 mm ± 3.2 mm per episode
    kind, bound = allowed("e_p", 0.0055, 0.0032, n)
    assert kind == "max" and 0.0057 < bound < 0.0068, bound
    assert allowed("sr", 100.0, None, n)[1] == pytest.approx(100.0 - 100.0 / n, abs=1e-5)  # one more failure
    assert allowed("collided", 0.0, None, n)[1] == pytest.approx(1.0 / n, abs=1e-5)


@pytest.mark.parametrize("robot", ROBOTS)
def test_shipped_model_keeps_its_recorded_metrics(robot):
    from hypergnc.twin.runner import run_task

    rec = json.loads((ROOT / "models" / robot / "regression.json").read_text())
    n = rec["episodes"]
    assert n >= 32, "record with benchmarks/record_regression.py (32 episodes per task)"
    from hypergnc.tasks import TASKS

    assert set(rec["tasks"]) == set(TASKS), "every task, trained and zero-shot, has recorded figures"
    failures = []
    for task, metrics in rec["tasks"].items():
        r = run_task(ROOT / "models" / robot / "bundle", task, n, rec["seed"], physics="sim")
        for name, value in metrics.items():
            if name.endswith("_std"):
                continue
            kind, bound = allowed(name, value, metrics.get(f"{name}_std"), n)
            got = r["metrics"][name]
            if (kind == "max" and got > bound) or (kind == "min" and got < bound):
                failures.append(f"{task}.{name}: {got:.5g}, recorded {value:.5g}, allowed {kind} {bound:.5g}")
    assert not failures, "; ".join(failures)


@pytest.mark.parametrize("robot", ROBOTS)
def test_shipped_slim_checkpoint_acts_as_its_bundle_and_resumes_for_fine_tuning(robot):
    import warnings

    import numpy as np
    import torch

    from hypergnc.runtime import Policy
    from hypergnc.train.evaluate import LoadedPolicy
    from hypergnc.train.runner import Runner, load_checkpoint

    folder = ROOT / "models" / robot
    lp = LoadedPolicy(folder / "checkpoint.pt")
    env = lp.make_env("docking", 16, seed=5)
    for _ in range(20):  # states off the reset distribution
        env.step(torch.rand(16, env.num_actions))
    obs = env.get_observations()
    ref = lp.act(obs).clamp(0.0, 1.0).numpy()
    pol = Policy.load(folder / "bundle")
    # ref is torch float32: its rounding on the shipped platform policy reaches 2.9e-5 on one of these states, as ONNX
    # Runtime's float32 does on a golden observation; the float64 runtime is held to the float32 engines' tolerance.
    from hypergnc.export.verify import FLOAT32_TOLERANCE

    for i in range(16):
        pol.set_embedding(obs["embedding"][i].tolist())
        np.testing.assert_allclose(pol.act_raw(obs["policy"][i].numpy()), ref[i], atol=FLOAT32_TOLERANCE, rtol=0)
    # a slim checkpoint has no env state: it resumes (fine-tuning) with a warning, models and optimizer intact
    ckpt = load_checkpoint(folder / "checkpoint.pt")
    assert "state" not in ckpt
    cfg = lp.cfg
    cfg.env.envs_per_task = 4
    runner = Runner(cfg, quiet=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        runner.load(folder / "checkpoint.pt")
    assert any("no env state" in str(w.message) for w in caught)
    assert runner.iteration == ckpt["iteration"] > 0
    for name, value in ckpt["alg"]["actor_state_dict"].items():
        torch.testing.assert_close(runner.alg.actor.state_dict()[name], value, rtol=0, atol=0)
