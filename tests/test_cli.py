import json
import subprocess
import sys

from click.testing import CliRunner

from hypergnc import __version__
from hypergnc.cli import main


def test_help_and_version():
    runner = CliRunner()
    result = runner.invoke(main, ["--help"])
    assert result.exit_code == 0 and "bench" in result.output
    result = runner.invoke(main, ["--version"])
    assert result.exit_code == 0 and __version__ in result.output


def test_help_does_not_import_torch():
    code = "import sys; from hypergnc.cli import main; sys.argv=['hypergnc','--help']\n" \
           "try:\n    main()\nexcept SystemExit:\n    pass\nassert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_bench_sim_writes_json(tmp_path):
    out = tmp_path / "sim.json"
    result = CliRunner().invoke(main, ["bench", "sim", "--robot", "floating_platform", "--num-envs", "64",
                                       "--steps", "3", "--json", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert set(data) >= {"robot", "num_envs", "control_steps_per_s", "substeps", "device"}
    assert data["num_envs"] == 64 and data["substeps"] == 12 and data["control_steps_per_s"] > 0


def test_bench_env_writes_json(tmp_path):
    out = tmp_path / "env.json"
    result = CliRunner().invoke(main, ["bench", "env", "--robot", "floating_platform", "--num-envs", "16",
                                       "--steps", "3", "--eager", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["env_steps_per_s"] > 0


def test_bad_robot_is_a_clear_error():
    result = CliRunner().invoke(main, ["bench", "sim", "--robot", "nope"])
    assert result.exit_code != 0 and "nope" in result.output


def test_scripted_demo_runs():
    result = CliRunner().invoke(main, ["demo", "--scripted"])
    assert result.exit_code == 0, result.output
    assert result.output.count("final: e_p") == 2
