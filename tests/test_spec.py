import json

import pytest

from hypergnc.envs import EnvCfg, build_spec
from hypergnc.spec import PolicySpec, SpecError


@pytest.mark.parametrize("robot", ["intball2", "floating_platform"])
def test_spec_json_round_trip(robot, tmp_path):
    spec = build_spec(EnvCfg(robot=robot))
    path = tmp_path / "spec.json"
    spec.save(path)
    again = PolicySpec.load(path)
    assert again == spec
    assert again.obs_dim == (64 if robot == "intball2" else 42)
    assert again.action.kind == ("continuous" if robot == "intball2" else "binary")


def test_spec_errors_name_the_field():
    data = build_spec(EnvCfg()).to_dict()
    bad = dict(data, version=99)
    with pytest.raises(SpecError, match=r"spec\.version: unknown format version 99"):
        PolicySpec.from_dict(bad)
    bad = json.loads(json.dumps(data))
    del bad["action"]["max_thrust"]
    with pytest.raises(SpecError, match=r"spec\.action\.max_thrust: missing"):
        PolicySpec.from_dict(bad)
    bad = json.loads(json.dumps(data))
    bad["obs_slots"][2]["offset"] = 0
    with pytest.raises(SpecError, match=r"spec\.obs_slots\[2\]\.offset"):
        PolicySpec.from_dict(bad)
    bad = json.loads(json.dumps(data))
    bad["tasks"][0]["embedding_low"] = [0.1]
    with pytest.raises(SpecError, match=r"spec\.tasks\[0\]\.embedding_low"):
        PolicySpec.from_dict(bad)
    with pytest.raises(SpecError, match="not valid JSON"):
        PolicySpec.from_json("{oops")


@pytest.mark.parametrize("robot", ["intball2", "floating_platform"])
def test_the_spec_alone_rebuilds_the_env_it_describes(robot):
    """spec → JSON → env config → spec is the identity, task parameters included (a changed task parameter and the
    platform's randomization survive): what `twin run` relies on instead of config.yaml."""
    import dataclasses

    from hypergnc.envs.config import env_cfg_from_spec
    from hypergnc.tasks import TASKS

    cfg = EnvCfg(robot=robot, episode_length_s=45.0)
    insp = dataclasses.replace(TASKS["inspection"].cfg_cls(), reach_distance=0.2, num_goals=(3, 4))
    nav = TASKS["navigation_obstacles"].cfg_cls()
    nav = dataclasses.replace(nav, obstacles=dataclasses.replace(nav.obstacles, max_obstacles=5))
    cfg.task_cfgs = {"inspection": insp, "navigation_obstacles": nav}
    if robot == "floating_platform":
        from hypergnc.randomization import RandomizationCfg

        cfg.randomization = RandomizationCfg.paper()
    spec = PolicySpec.from_json(build_spec(cfg).to_json())
    rebuilt = env_cfg_from_spec(spec)
    assert rebuilt.task_cfgs["inspection"] == insp and rebuilt.task_cfgs["navigation_obstacles"] == nav
    assert rebuilt.randomization == cfg.randomization and rebuilt.episode_length_s == 45.0
    assert PolicySpec.from_json(build_spec(rebuilt).to_json()) == spec


def test_version_1_specs_still_read():
    """A bundle exported before the typed fields: extra.network / method / iteration map onto them."""
    data = json.loads(build_spec(EnvCfg()).to_json())
    for key in ("randomization", "episode_length_s", "network", "method", "iteration", "normalizer_eps"):
        data.pop(key, None)
    for t in data["tasks"]:
        t.pop("params")
    net = {"kind": "hyper", "num_layers": 3, "output": "beta", "activation": "tanh", "head_scale": 1.0}
    data.update(version=1, extra={"network": net, "method": "hypergnc", "iteration": 7, "note": "kept"})
    spec = PolicySpec.from_dict(data)
    assert spec.network.kind == "hyper" and spec.method == "hypergnc" and spec.iteration == 7
    assert spec.extra == {"note": "kept"} and spec.version == 2
    bad = dict(data, version=2, network=dict(net, kind="cnn"))
    with pytest.raises(SpecError, match=r"spec\.network\.kind"):
        PolicySpec.from_dict(bad)
    with pytest.raises(SpecError, match=r"spec\.randomization: unknown field"):
        PolicySpec.from_dict(dict(data, version=2, randomization={"mass": 1.0}))
