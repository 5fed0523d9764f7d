"""Recipes in code and zero-shot hygiene: every shipped recipe is clean, the old shipped configs are not."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from hypergnc.envs.augment import AugmentCfg
from hypergnc.tasks import TRAINING_TASKS, ZERO_SHOT_TASKS
from hypergnc.train.config import load_yaml, to_yaml
from hypergnc.train.recipes import (
    MIN_ZERO_SHOT_DISTANCE,
    RECIPES,
    box,
    cfg_violations,
    hygiene_violations,
    linf_distance,
    recipe,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", list(RECIPES))
def test_every_recipe_keeps_zero_shot_hygiene(name):
    r = recipe(name)
    cfg = r.config(seed=1)
    assert cfg_violations(cfg) == [], cfg_violations(cfg)
    assert r.checkpoint == "final" and len(r.seeds) >= 3, "(c) and seeds: fixed before the run"
    assert cfg.recipe == name and cfg.robot == r.robot and cfg.seed == 1 and cfg.env.seed == 1
    assert cfg.iterations == r.iterations
    assert load_yaml(to_yaml(cfg)) == cfg, "the recipe is what config.yaml records"


def test_the_shipped_configs_of_earlier_versions_break_hygiene():
    # Navigation's att over U(0, 1) puts docking with obstacles inside its draws (a), decoys and obstacle-free
    # episodes reproduce the observations of docking with obstacles and point navigation (b).
    for robot in ("intball2", "floating_platform"):
        cfg = load_yaml((ROOT / "models" / robot / "config.yaml").read_text())
        found = cfg_violations(cfg)
        assert any(v.startswith("(a) docking_obstacles") and "navigation_obstacles" in v for v in found), found
        assert any(v.startswith("(b) docking_obstacles") for v in found), found
    ib2 = cfg_violations(load_yaml((ROOT / "models/intball2/config.yaml").read_text()))
    assert any(v.startswith("(b) point_navigation") for v in ib2), ib2
    fp = cfg_violations(load_yaml((ROOT / "models/floating_platform/config.yaml").read_text()))
    assert any(v.startswith("(a) point_navigation") for v in fp), "embedding_active_low 0.3 brings safe to 0.3"


def test_distances_by_hand():
    # point navigation [pos, brake] vs navigation [pos, brake, safe]: safe 0 against U(0.8, 1) -> 0.8
    assert linf_distance(box("point_navigation"), box("navigation_obstacles")) == pytest.approx(0.8)
    assert linf_distance(box("docking"), box("docking")) == 0.0
    assert linf_distance(([0.0, 0.0], [0.2, 0.2]), ([0.5, 0.1], [0.6, 0.1])) == pytest.approx(0.3)
    # the paper's table itself keeps every zero-shot task at 0.8 from every training range
    for z in ZERO_SHOT_TASKS:
        assert min(linf_distance(box(z), box(t)) for t in TRAINING_TASKS) == pytest.approx(0.8)
    assert hygiene_violations(TRAINING_TASKS, AugmentCfg()) == []


def test_each_rule_catches_its_own_leak():
    wide = AugmentCfg(embedding_train_ranges=("docking:safe:0:1",))  # docking draws safe over U(0, 1)
    found = hygiene_violations(TRAINING_TASKS, wide)
    assert any(v.startswith("(a) docking_obstacles") and "docking's" in v for v in found), found
    near = AugmentCfg(embedding_train_ranges=(f"docking:safe:0:{0.8 - MIN_ZERO_SHOT_DISTANCE + 0.05}",))
    assert any("docking_obstacles" in v for v in hygiene_violations(TRAINING_TASKS, near))
    far = AugmentCfg(embedding_train_ranges=(f"docking:safe:0:{0.8 - MIN_ZERO_SHOT_DISTANCE - 0.05}",))
    assert hygiene_violations(TRAINING_TASKS, far) == []
    free = AugmentCfg(obstacle_free_episodes=("navigation_obstacles:0.1",))
    assert [v[:20] for v in hygiene_violations(TRAINING_TASKS, free)] == ["(b) point_navigation"]
    decoy = AugmentCfg(observation_decoys=("navigation_obstacles:goal_att:0.2",))
    assert [v[:21] for v in hygiene_violations(TRAINING_TASKS, decoy)] == ["(b) docking_obstacles"]
    assert hygiene_violations(TRAINING_TASKS, AugmentCfg(priority_rewards=True)) == []


def test_train_recipe_records_it_and_refuses_conflicts(tmp_path):
    from hypergnc.cli import RECIPE_CHOICE, main
    from hypergnc.robots import ROBOTS

    assert set(RECIPE_CHOICE.choices) == set(RECIPES) == set(ROBOTS), "one recipe per robot, each a --recipe"
    run = tmp_path / "run"
    args = ["train", "--recipe", "floating_platform", "--num-envs", "8", "--iterations", "1", "--no-compile",
            "--run-dir", str(run)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["recipe"] == "floating_platform" and saved["env"]["augment"]["priority_rewards"] is True
    for extra, msg in ((["--method", "mtrl"], "drop --method"), (["--robot", "intball2"], "disagrees")):
        result = CliRunner().invoke(main, [*args[:-1], str(tmp_path / "other"), *extra])
        assert result.exit_code != 0 and msg in result.output, result.output
    # a plain hypergnc train is the robot's recipe
    plain = tmp_path / "plain"
    result = CliRunner().invoke(main, ["train", "--robot", "floating_platform", "--num-envs", "8", "--iterations",
                                       "1", "--no-compile", "--run-dir", str(plain)])
    assert result.exit_code == 0, result.output
    assert yaml.safe_load((plain / "config.yaml").read_text())["recipe"] == "floating_platform"


OPTION_FILE = '''"""A training-only option in one file: its field in the section and its code in the hook."""
from dataclasses import dataclass, field

import hypergnc.envs.augment as augment
import hypergnc.envs.config as envs_config


@dataclass
class AugmentCfg(augment.AugmentCfg):
    observation_gain: float = 1.0
    """Scale every training observation by this gain."""


class Augmentations(augment.Augmentations):
    observed = 0

    def observe(self, obs):
        super().observe(obs)
        if self.cfg.observation_gain != 1.0:
            type(self).observed += 1
            obs.mul_(self.cfg.observation_gain)


@dataclass
class EnvCfg(envs_config.EnvCfg):
    augment: AugmentCfg = field(default_factory=AugmentCfg)
'''


def test_a_new_training_option_and_a_new_recipe_are_picked_up_by_train(tmp_path, monkeypatch):
    """A training option (a field of the augment section and its hook, one file) and a recipe (one RECIPES entry)
    added through their registries alone: `train --help` lists the recipe, `train --recipe` trains it, the option's
    hook runs and config.yaml records both."""
    import importlib
    import sys

    import hypergnc.envs.multitask as multitask
    import hypergnc.train.config as config
    from hypergnc.cli import main
    from hypergnc.train.recipes import Recipe

    (tmp_path / "gain_option.py").write_text(OPTION_FILE)
    monkeypatch.syspath_prepend(str(tmp_path))
    option = importlib.import_module("gain_option")
    monkeypatch.delitem(sys.modules, "gain_option")
    # the registries: the env config's section type (presets, -o and config.yaml read it) and the env's hook object
    monkeypatch.setattr(config, "EnvCfg", option.EnvCfg)
    monkeypatch.setattr(multitask, "Augmentations", option.Augmentations)
    monkeypatch.setitem(RECIPES, "tiny_gain", Recipe(
        name="tiny_gain", robot="floating_platform", iterations=1, description="a test recipe",
        overrides=("env.augment.observation_gain=0.5", "save_interval=1")))

    assert cfg_violations(recipe("tiny_gain").config()) == []
    result = CliRunner().invoke(main, ["train", "--help"])
    assert result.exit_code == 0 and "tiny_gain" in result.output, result.output
    run = tmp_path / "run"
    result = CliRunner().invoke(main, ["train", "--recipe", "tiny_gain", "--num-envs", "8", "--no-compile",
                                       "--run-dir", str(run)])
    assert result.exit_code == 0, result.output
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["recipe"] == "tiny_gain" and saved["iterations"] == 1
    assert saved["env"]["augment"]["observation_gain"] == 0.5
    assert option.Augmentations.observed > 0, "the option's hook ran in the training env"
    assert list((run / "checkpoints").glob("model_*.pt"))
    result = CliRunner().invoke(main, ["train", "--recipe", "nope", "--run-dir", str(tmp_path / "x")])
    assert result.exit_code == 2 and "tiny_gain" in result.output, "an unknown recipe names the registry's"

