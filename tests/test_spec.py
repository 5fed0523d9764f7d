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
