import json
import re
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
    assert result.output.startswith("[1/1] num_envs=64: compiling, then 3 timed steps\n"), result.output


def test_bench_env_writes_json(tmp_path):
    out = tmp_path / "env.json"
    result = CliRunner().invoke(main, ["bench", "env", "--robot", "floating_platform", "--num-envs", "16",
                                       "--steps", "3", "--no-compile", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["env_steps_per_s"] > 0
    assert result.output.startswith("eager, then 3 timed env steps\n"), result.output


def test_bench_fuzz_prints_its_progress_as_lines(tmp_path):
    """Not a terminal: a line at the first case and at the last (a 30 s rhythm between), then the counts."""
    out = tmp_path / "fuzz.json"
    result = CliRunner().invoke(main, ["bench", "fuzz", "--cases", "20", "--interface", "board", "--json", str(out)])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    counts = next(i for i, line in enumerate(lines) if line.startswith("board    cases 20"))
    assert re.fullmatch(r"fuzz board 1/20  ETA \?", lines[0]), lines
    assert re.fullmatch(r"fuzz board 20/20  ETA 0m00s", lines[counts - 1]), lines
    assert json.loads(out.read_text())["board"]["cases"] == 20


def test_bad_robot_is_a_clear_error():
    result = CliRunner().invoke(main, ["bench", "sim", "--robot", "nope"])
    assert result.exit_code != 0 and "nope" in result.output


def test_scripted_demo_runs():
    result = CliRunner().invoke(main, ["demo", "--scripted"])
    assert result.exit_code == 0, result.output
    assert result.output.count("final: e_p") == 2


def test_bench_train_times_methods_against_the_bare_reference_and_profiles(tmp_path):
    import json
    import math

    out = tmp_path / "train.json"
    args = ["bench", "train", "--robot", "floating_platform", "--num-envs", "16", "--iterations", "1", "--no-compile",
            "--precision", "fp32"]
    result = CliRunner().invoke(main, [*args, "--json", str(out)])
    assert result.exit_code == 0, result.output
    rows = json.loads(out.read_text())
    assert [r["method"] for r in rows] == ["hypergnc", "mtrl", "bare_ppo_fp32"]
    assert all(r["precision"] == "fp32" and r["env_steps_per_s"] > 0 for r in rows)
    assert rows[0]["vs_reference"] == rows[0]["env_steps_per_s"] / rows[2]["env_steps_per_s"]
    assert "the bare reference" in result.output and "hypergnc costs" in result.output
    # progress, one plain line per iteration: the three warm-up ones have no ETA, the timed one ends the run
    for k, method in enumerate(("hypergnc", "mtrl", "bare_ppo_fp32")):
        head = f"bench train [{k + 1}/3] {method} fp32"
        assert f"3 warm-up iterations, then 1 timed\n{head} 1/4 " in result.output, result.output
        assert re.search(rf"^{re.escape(head)} 3/4  [\d,]+ env steps/s  ETA \?$", result.output, re.M)
        assert re.search(rf"^{re.escape(head)} 4/4  [\d,]+ env steps/s  ETA 0m00s$", result.output, re.M)
    prof = tmp_path / "profile.json"
    result = CliRunner().invoke(main, [*args, "--profile", "--json", str(prof)])
    assert result.exit_code == 0, result.output
    p = json.loads(prof.read_text())
    assert {"simulator", "actor (act)", "critic (values)"} <= set(p["rollout"])
    named = {"forward: actor network (with generators)", "forward: critic", "backward: actor network",
             "backward: critic", "backward: losses and distribution", "Adam", "gradient clipping",
             "KL (adaptive schedule)", "minibatch gather", "normalizer updates"}
    assert named <= set(p["update"])
    assert math.isclose(sum(p["rollout"].values()), p["rollout_s"], rel_tol=1e-9)
    assert math.isclose(sum(p["update"].values()), p["update_s"], rel_tol=1e-9)
    assert all(p["update"][k] > 0 for k in named), p["update"]  # each piece was timed inside the real update
    assert p["rollout"]["simulator"] > 0 and p["cpu"] and "cpu_family" in p
    assert all(r["cpu"] == p["cpu"] for r in rows), "every speed figure names its CPU"


def test_resume_refuses_flags_that_would_change_the_run(tmp_path):
    """--resume continues exactly: --seed, -o, --num-envs, --method given with it are an error, not ignored."""
    for extra in (["--seed", "3"], ["-o", "ppo.learning_rate=1e-3"], ["--num-envs", "64"], ["--method", "mtrl"]):
        result = CliRunner().invoke(main, ["train", "--resume", "--run-dir", str(tmp_path), *extra])
        assert result.exit_code != 0 and "would change it" in result.output, (extra, result.output)
    result = CliRunner().invoke(main, ["train", "--resume", "--run-dir", str(tmp_path)])
    assert result.exit_code != 0 and "config.yaml not found" in result.output


def test_resume_honours_no_compile(tmp_path):
    """--no-compile with --resume runs eager (it was once ignored: a resumed run compiled anyway)."""
    run = tmp_path / "run"
    base = ["train", "--robot", "floating_platform", "--num-envs", "8", "--run-dir", str(run), "--no-compile"]
    result = CliRunner().invoke(main, [*base, "--iterations", "1", "--save-interval", "1"])
    assert result.exit_code == 0, result.output
    cfg = run / "config.yaml"
    cfg.write_text(cfg.read_text().replace("compile_models: false", "compile_models: true"))
    result = CliRunner().invoke(main, ["train", "--resume", "--run-dir", str(run), "--iterations", "2",
                                       "--no-compile"])
    assert result.exit_code == 0, result.output
    # "<precision> eager" in the progress line: bf16 where the CPU has bf16 units, fp32 elsewhere
    assert "not compiled" in result.output and " eager)" in result.output, result.output
    # not a terminal: the warm-up notice, then the training log's line for the one iteration run (ETA: none left)
    assert "iteration 2/2: first iteration (warm-up)" in result.output, result.output
    assert re.search(r"^it +2/2 +[\d,]+ steps/s \(\w+ eager\)  lr \S+  return: .*  ETA 0m00s$", result.output,
                     re.MULTILINE), result.output


def test_init_fine_tunes_a_checkpoint_with_changed_options(tmp_path):
    """--init: a new run from a full checkpoint with -o changes; the iteration count, weights and the changed option
    carry over; what cannot fit is refused with a message that names it."""
    import torch
    import yaml

    src = tmp_path / "src"
    base = ["train", "--robot", "floating_platform", "--num-envs", "8", "--no-compile"]
    result = CliRunner().invoke(main, [*base, "--run-dir", str(src), "--iterations", "2", "--save-interval", "1"])
    assert result.exit_code == 0, result.output
    ckpt = src / "checkpoints" / "model_000002.pt"
    ft = tmp_path / "ft"
    result = CliRunner().invoke(main, ["train", "--init", str(ckpt), "--run-dir", str(ft), "--iterations", "3",
                                       "--no-compile", "-o", "env.embedding_sampling=episode",
                                       "-o", "ppo.entropy_coef=0.001"])
    assert result.exit_code == 0, result.output
    assert "fine-tuning from" in result.output and "(iteration 2)" in result.output
    cfg = yaml.safe_load((ft / "config.yaml").read_text())
    assert cfg["env"]["embedding_sampling"] == "episode" and cfg["ppo"]["entropy_coef"] == 0.001
    assert cfg["env"]["envs_per_task"] == 2  # from the checkpoint's config, not the preset's
    assert sorted(p.name for p in (ft / "checkpoints").glob("model_*.pt")) == ["model_000003.pt"]
    start = torch.load(ckpt, weights_only=False)["alg"]["actor_state_dict"]
    tuned = torch.load(ft / "checkpoints" / "model_000003.pt", weights_only=False)
    assert len(tuned["history"]) == 3
    drift = max((tuned["alg"]["actor_state_dict"][k] - v).abs().max().item() for k, v in start.items()
                if k.startswith("mlp."))
    assert 0 < drift < 0.1  # one more update from the checkpoint's weights, not a fresh network

    def refused(*extra):
        r = CliRunner().invoke(main, ["train", "--init", str(ckpt), "--no-compile", *extra])
        assert r.exit_code != 0 and "Traceback" not in r.output, r.output
        return r.output

    assert "final iteration number" in refused("--run-dir", str(tmp_path / "a"), "--iterations", "2")
    assert "do not fit this config" in refused("--run-dir", str(tmp_path / "b"), "--iterations", "3",
                                               "-o", "model.actor_hidden=[16,16]")
    assert "has shape" in refused("--run-dir", str(tmp_path / "c"), "--iterations", "3", "--num-envs", "16")
    assert "needs --run-dir" in refused("--iterations", "3")
    assert "a fine-tune keeps it" in refused("--run-dir", str(tmp_path / "d"), "--method", "mtrl")
    assert "pick one" in refused("--resume", "--run-dir", str(src))


def test_resume_and_init_keep_the_task_parameters_the_checkpoint_trained_with(tmp_path):
    """A run trained before a task default changed (inspection's goal count 6-10 became 6-9) resumes and fine-tunes
    with its own parameters: the env state it restores has their shapes (this once refused the shipped run)."""
    import torch

    from hypergnc.spec import PolicySpec
    from hypergnc.tasks.inspection import InspectionCfg
    from hypergnc.train.config import preset
    from hypergnc.train.runner import Runner

    cfg = preset("hypergnc", "floating_platform")
    cfg.env.envs_per_task, cfg.save_interval, cfg.compile_models, cfg.env.sim.compile = 2, 1, False, False
    cfg.env.task_cfgs = {"inspection": InspectionCfg(num_goals=(6, 10))}
    run = tmp_path / "run"
    Runner(cfg, run).learn(1)
    for args in (["--resume", "--run-dir", str(run), "--iterations", "2", "--no-compile"],
                 ["--init", str(run / "checkpoints" / "model_000002.pt"), "--run-dir", str(tmp_path / "ft"),
                  "--iterations", "3", "--no-compile"]):
        result = CliRunner().invoke(main, ["train", *args])
        assert result.exit_code == 0, result.output
        assert "inspection: keeps the checkpoint's num_goals (6, 10) (default now (6, 9))" in result.output
    tuned = torch.load(tmp_path / "ft" / "checkpoints" / "model_000003.pt", weights_only=False)
    spec = PolicySpec.from_json(tuned["spec_json"])
    assert tuple(spec.task("inspection").params["num_goals"]) == (6, 10)
    assert tuned["state"]["env"]["task.inspection.goals_pos_w"].shape[1] == 10


def test_train_config_file_and_its_conflicts(tmp_path):
    from hypergnc.train.config import preset, to_yaml

    cfg = preset("mtrl", "floating_platform")
    path = tmp_path / "config.yaml"
    path.write_text(to_yaml(cfg))
    result = CliRunner().invoke(main, ["train", "--config", str(path), "--method", "hypergnc",
                                       "--run-dir", str(tmp_path / "r")])
    assert result.exit_code != 0 and "disagrees with" in result.output
    result = CliRunner().invoke(main, ["train", "--config", str(path), "-o", "nope.x=1", "--run-dir",
                                       str(tmp_path / "r")])
    assert result.exit_code != 0 and "nope" in result.output


def test_a_model_folder_is_accepted_where_a_bundle_is():
    result = CliRunner().invoke(main, ["verify", "models/floating_platform"])
    assert result.exit_code == 0, result.output


def test_the_readme_command_table_matches_the_help():
    """Every flag the README's command table shows exists on that command (and every command in it exists)."""
    import re
    from pathlib import Path

    import click

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    table = readme.split("## Command line", 1)[1].split("\n\n", 2)[1]
    checked = 0
    for row in table.splitlines():
        m = re.match(r"\| `hypergnc ([a-z][a-z0-9 |\\]*?)(?: [A-Z\[(-]|`)", row)
        if not m:
            continue
        words = m.group(1).replace("\\|", "|").split()
        cmd = main
        for w in words:
            names = w.split("|")
            assert isinstance(cmd, click.Group) and all(n in cmd.commands for n in names), (row, w)
            cmd = cmd.commands[names[0]]
        if isinstance(cmd, click.Group):
            continue
        params = cmd.get_params(click.Context(cmd))  # as parsed: `run` adds one option per link of LINKS
        opts = {o for p in params for o in getattr(p, "opts", []) + getattr(p, "secondary_opts", [])}
        cell = row.split("|")[1] if not row.startswith("| `") else row[2:].split("` |", 1)[0]
        for flag in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*|-o)\b", cell):
            assert flag in opts, f"README: `hypergnc {' '.join(words)}` has no {flag}"
            checked += 1
    assert checked > 30



def test_export_without_eval_warns_that_the_bundle_validates_nothing(tmp_path, monkeypatch):
    """A bundle exported without --eval marks no task validated, so the flight side refuses every task: the export
    says so (it once made such a bundle silently); with --eval it passes the marks on and does not warn. (The
    export itself is tested in tests/export/; here it is stubbed.)"""
    from pathlib import Path

    import hypergnc.export.bake as bake
    import hypergnc.export.verify as verify

    calls = []
    monkeypatch.setattr(bake, "export_bundle", lambda ckpt, out, emb, overwrite, validated: calls.append(validated)
                        or {"files": {}})
    monkeypatch.setattr(verify, "verify_bundle", lambda out: {"ok": True, "engines": {}})
    model = Path(__file__).resolve().parent.parent / "models" / "floating_platform"
    result = CliRunner().invoke(main, ["export", str(model / "checkpoint.pt"), "--out", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    assert "warning: no --eval" in result.output and "refuses every task" in result.output
    result = CliRunner().invoke(main, ["export", str(model / "checkpoint.pt"), "--out", str(tmp_path / "b"),
                                       "--eval", str(model / "eval.json")])
    assert result.exit_code == 0, result.output
    assert "warning: no --eval" not in result.output
    assert calls[0] is None and calls[1] and any(calls[1].values())


def test_the_default_mission_names_the_phases_it_leaves_out():
    """demo, hil and run fly the default mission without the tasks the bundle does not mark validated: they say
    which phase is left out and how to fly it (stabilization was once dropped silently)."""
    from hypergnc.demo import default_phases
    from hypergnc.runtime import Policy

    spec = Policy.load("models/floating_platform/bundle").spec
    said = []
    kept = default_phases(spec, False, said.append)
    assert [p["task"] for p in kept] == ["docking", "inspection"]
    assert len(said) == 1 and "left out: stabilization" in said[0] and "--allow-unvalidated" in said[0]
    said.clear()
    assert [p["task"] for p in default_phases(spec, True, said.append)] == ["docking", "inspection", "stabilization"]
    assert said == []


def test_a_user_error_is_one_line_and_a_fault_in_the_code_shows_its_traceback(tmp_path):
    """A UserError (a bad bundle here) prints `Error: ...` with exit 1, a usage error exits 2, both without a
    traceback; any other exception (here a ValueError and a KeyError from a patched function, as a bug would
    raise) keeps its traceback."""

    empty = tmp_path / "empty"
    empty.mkdir()
    r = subprocess.run([sys.executable, "-m", "hypergnc.cli", "verify", str(empty)], capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr.startswith("Error: ") and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = subprocess.run([sys.executable, "-m", "hypergnc.cli", "verify"], capture_output=True, text=True)
    assert r.returncode == 2 and "missing the bundle" in r.stderr and "Traceback" not in r.stderr, r.stderr
    for exc in ("ValueError('a bug')", "KeyError('a bug')"):
        code = ("import hypergnc.export.verify as v\n"
                f"def boom(bundle):\n    raise {exc}\n"
                "v.verify_bundle = boom\n"
                "from hypergnc.cli import main\n"
                "main(['verify', 'models/floating_platform'])\n")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert r.returncode == 1 and "Traceback" in r.stderr and exc.split("(")[0] in r.stderr, r.stderr
        assert "Error: " not in r.stderr.splitlines()[0]


def test_every_project_error_a_user_can_cause_is_a_user_error():
    from hypergnc.bundle import BundleError
    from hypergnc.errors import ConfigError, UserError
    from hypergnc.export.bake import ExportError
    from hypergnc.export.compact import CompactError
    from hypergnc.export.quantize import QuantizeError
    from hypergnc.hil.harness import HilError
    from hypergnc.robots import RobotError
    from hypergnc.runtime.flightlog import LogError
    from hypergnc.runtime.mission import MissionError
    from hypergnc.spec import SpecError
    from hypergnc.train.checkpoint import TrainError
    from hypergnc.train.config import ConfigError as TrainConfigError
    from hypergnc.train.evaluate import EvalError

    assert TrainConfigError is ConfigError
    for cls in (BundleError, ConfigError, ExportError, CompactError, QuantizeError, HilError, RobotError, LogError,
                MissionError, SpecError, EvalError):
        assert issubclass(cls, UserError) and issubclass(cls, ValueError), cls  # callers that catch ValueError
    assert issubclass(TrainError, UserError) and issubclass(TrainError, RuntimeError)
