"""The shipped models: each bundle verifies, and flown through the NumPy runtime in the torch simulator on a fixed
seed it stays within a margin of its recorded metrics (models/<robot>/regression.json)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ("floating_platform", "intball2")
REL, ABS = 0.25, 0.01  # margin: 25 % of the recorded value + 1 cm (or 0.01 of the metric's unit)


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


@pytest.mark.parametrize("robot", ROBOTS)
def test_shipped_model_keeps_its_recorded_metrics(robot):
    from hypergnc.twin.runner import run_task

    rec = json.loads((ROOT / "models" / robot / "regression.json").read_text())
    for task, metrics in rec["tasks"].items():
        r = run_task(ROOT / "models" / robot / "bundle", task, rec["episodes"], rec["seed"], physics="sim")
        for name, value in metrics.items():
            if name in ("sr", "collided", "return"):  # discrete or not an error: the errors are held
                continue
            assert r["metrics"][name] <= value * (1 + REL) + ABS, (task, name, r["metrics"][name], value)
