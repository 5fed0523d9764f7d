"""The shipped models: each bundle verifies, and flown through the NumPy runtime in the torch simulator on a fixed
seed it stays within a margin of its recorded metrics (models/<robot>/regression.json)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ("floating_platform", "intball2")
# Margin on the errors: 25 % of the recorded value + 2 mm (or 0.002 of the metric's unit). The run is seeded and
# deterministic on one machine; the margin absorbs float differences across CPUs and library builds only.
REL, ABS = 0.25, 0.002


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
    from hypergnc.export.manifest import sha256_file

    manifest = json.loads((folder / "bundle" / "manifest.json").read_text())
    assert manifest["source_checkpoint_sha256"] == sha256_file(folder / "checkpoint.pt")


@pytest.mark.parametrize("robot", ROBOTS)
def test_shipped_model_keeps_its_recorded_metrics(robot):
    from hypergnc.twin.runner import run_task

    rec = json.loads((ROOT / "models" / robot / "regression.json").read_text())
    for task, metrics in rec["tasks"].items():
        r = run_task(ROOT / "models" / robot / "bundle", task, rec["episodes"], rec["seed"], physics="sim")
        for name, value in metrics.items():
            got = r["metrics"][name]
            if name == "return":
                assert got >= value - REL * abs(value), (task, name, got, value)
            elif name == "sr":  # percent of episodes: at most one more of the 8 may fail
                assert got >= value - 100.0 / rec["episodes"] - 1e-6, (task, name, got, value)
            elif name == "collided":  # fraction of episodes: at most one more of the 8 may collide
                assert got <= value + 1.0 / rec["episodes"] + 1e-6, (task, name, got, value)
            else:
                assert got <= value * (1 + REL) + ABS, (task, name, got, value)
