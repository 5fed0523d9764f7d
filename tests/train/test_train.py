"""Hypernet layer, methods, PCGrad, checkpoint/resume, learning, evaluation."""

import time
from pathlib import Path

import pytest
import torch

from hypergnc.train.config import METHODS, ConfigError, apply_override, load_yaml, preset, to_yaml
from hypergnc.train.hypernet import AdaptiveLinear, HyperMLP
from hypergnc.train.pcgrad import pcgrad_project
from hypergnc.train.runner import Runner, TrainError, latest_checkpoint


def tiny(method="hypergnc", robot="intball2", envs_per_task=8, tasks=None, **kw):
    cfg = preset(method, robot)
    if tasks:
        cfg.env.tasks = tasks
    cfg.env.envs_per_task = envs_per_task
    cfg.ppo.num_mini_batches = 2
    cfg.ppo.num_learning_epochs = 2
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def test_rank1_forward_equals_materialized():
    torch.manual_seed(0)
    net = HyperMLP(12, [2, 4], (16, 16), "tanh", 5, (8, 8)).double()
    for layer in net.layers:  # make the modulation large, as after training
        torch.nn.init.normal_(layer.heads.weight, std=0.3)
        torch.nn.init.normal_(layer.heads.bias, std=0.3)
    x = torch.randn(50, 12, dtype=torch.float64)
    for _ in range(3):
        e = torch.rand(5, dtype=torch.float64)
        fast = net(x, e.expand(50, 5))
        slow = net.forward_materialized(x, e)
        assert (fast - slow).abs().max() < 1e-6
        assert (fast - net.base_forward(x)).abs().max() > 1e-2, "modulation should matter here"


@pytest.mark.parametrize("generator_hidden", [(64, 64), (8,), (6, 7, 8), ()])
def test_fused_generators_equal_each_layers_own(generator_hidden):
    """The generators of all layers run together (stacked first maps, batched deeper ones): the same features, the
    same network output and the same gradients as each layer's own generator, per sample."""
    torch.manual_seed(0)
    net = HyperMLP(12, [2, 4], (16, 8), "tanh", 5, generator_hidden).double()
    for layer in net.layers:
        torch.nn.init.normal_(layer.heads.weight, std=0.3)
    x, e = torch.randn(40, 12, dtype=torch.float64), torch.rand(40, 5, dtype=torch.float64)
    for layer, fused in zip(net.layers, net.generator_features(e)):
        torch.testing.assert_close(fused, layer.generator(e), rtol=0, atol=1e-12)
    ref = x
    for i, layer in enumerate(net.layers):  # each layer with its own generator
        ref = layer(ref, e)
        ref = net.act(ref) if i < len(net.layers) - 1 else ref
    out = net(x, e).reshape(40, -1)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)
    out.pow(2).sum().backward()
    fused_grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    ref.pow(2).sum().backward()
    for a, b in zip(fused_grads, [p.grad for p in net.parameters()]):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-11)


def test_hypernet_starts_as_its_base_network():
    torch.manual_seed(1)
    net = HyperMLP(20, 8, (32, 32), "tanh")
    x = torch.randn(64, 20)
    e = torch.rand(64, 5)
    assert (net(x, e) - net.base_forward(x)).abs().max() < 1e-5
    layer = AdaptiveLinear(4, 3)
    w, b = layer.materialize(torch.rand(5))
    assert torch.allclose(w, layer.weight, atol=1e-6) and torch.allclose(b, layer.bias, atol=1e-6)


def test_distinct_embedding_index_path_matches():
    torch.manual_seed(2)
    net = HyperMLP(6, 4, (8,), "tanh", 5, (8,))
    for layer in net.layers:
        torch.nn.init.normal_(layer.heads.weight, std=0.3)
    uniq = torch.rand(3, 5)
    index = torch.tensor([0, 2, 2, 1, 0, 1])
    x = torch.randn(6, 6)
    full = net(x, uniq[index])
    fast = net(x, uniq, index)
    torch.testing.assert_close(full, fast)
    g_full = torch.autograd.grad(full.sum(), list(net.parameters()))
    g_fast = torch.autograd.grad(net(x, uniq, index).sum(), list(net.parameters()))
    for a, b in zip(g_full, g_fast):
        torch.testing.assert_close(a, b)


def test_held_embeddings_are_padded_to_few_shapes_without_changing_numbers():
    """Held embeddings: the generators run on the distinct embeddings, padded to a bucket size (a compiled network
    recompiles per shape; unpadded counts made compiled episode-sampled training ~10x slower). Outputs equal the
    per-sample path; the modulation energy is the mean over the real distinct embeddings only, not the padding."""
    from tensordict import TensorDict

    from hypergnc.train.hypernet import bucket_size
    from hypergnc.train.models import HyperModel

    sizes = {bucket_size(n) for n in range(1, 20000)}
    assert len(sizes) <= 20 and all(bucket_size(n) >= n for n in range(1, 20000))
    assert all(bucket_size(n) <= max(64, 1.5 * n) for n in range(1, 20000))
    torch.manual_seed(0)
    n, table = 200, torch.rand(37, 5)
    ids = torch.randint(0, 37, (n, 1))
    obs = TensorDict({"policy": torch.randn(n, 6), "embedding": table[ids[:, 0]], "embedding_id": ids}, batch_size=[n])
    model = HyperModel(obs, {"actor": ["policy"]}, "actor", 4, hidden_dims=(8,), obs_normalization=False,
                       generator_hidden=(8,))
    for layer in model.mlp.layers:
        torch.nn.init.normal_(layer.heads.weight, std=0.3)
    rows, forward = [], model.mlp.forward
    model.mlp.forward = lambda x, e, index=None: rows.append(e.shape[0]) or forward(x, e, index)
    out = model(obs)
    used = torch.unique(ids)
    assert rows == [bucket_size(used.numel())] and rows[0] > used.numel()  # padded
    torch.testing.assert_close(out, model(obs.exclude("embedding_id")))


def test_pcgrad_projection_by_hand():
    g = torch.tensor([[1.0, 0.0], [-1.0, 1.0]])
    # g1.g2 = -1 < 0: g1' = g1 + 1/2 g2 = (0.5, 0.5); g2' = g2 + g1 = (0, 1).
    torch.testing.assert_close(pcgrad_project(g), torch.tensor([0.5, 1.5]))
    agree = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    torch.testing.assert_close(pcgrad_project(agree), agree.sum(0))


@pytest.mark.parametrize("robot", ["intball2", "floating_platform"])
@pytest.mark.parametrize("method", list(METHODS))
def test_every_method_trains_one_iteration(method, robot):
    runner = Runner(tiny(method, robot, envs_per_task=4))
    history = runner.learn(1)
    assert len(history) == 1 and history[0]["env_steps_per_s"] > 0
    for p in runner.alg.actor.parameters():
        assert torch.isfinite(p).all()
    counts = runner.parameter_counts()
    assert counts["total"] == counts["actor"] + counts["critic"] > 0


def _mlp(dims):
    return sum(a * b + b for a, b in zip(dims[:-1], dims[1:]))


def test_parameter_counts_by_hand():
    """Exact counts from the architecture (paper: Hyper-GNC 128,737 and MTRL 79,473 with a smaller observation)."""
    runner = Runner(tiny("hypergnc"))
    obs, emb, out = runner.env.obs_dim, 5, 2 * 8  # Beta: alpha and beta per thruster
    dims = [obs, 32, 32, out]
    actor = 0
    for a, b in zip(dims[:-1], dims[1:]):  # base layer + its (64, 64) generator + the eight rank-1 heads
        actor += a * b + b + _mlp([emb, 64, 64]) + _mlp([64, 4 * b + 2 * a + 2])
    critic = _mlp([obs + emb, 256, 256, 1])
    assert runner.parameter_counts() == {"actor": actor, "critic": critic, "total": actor + critic}
    plain = Runner(tiny("mtrl")).parameter_counts()
    assert plain["actor"] == _mlp([obs, 32, 32, out]) and plain["critic"] == _mlp([obs, 256, 256, 1])


def test_resume_gives_identical_parameters(tmp_path, monkeypatch):
    # TensorBoard reads a run's event files in name order: '<second>.<host>.<pid>.<counter>'. The counter starts at
    # 8, so run b's two writers get 9 and 10 ('10' sorts before '9'), and the clock stands still unless slept on:
    # the resumed writer must still be read after the run it continues (CI once lost iterations 3-4 this way).
    import types

    from tensorboard.summary.writer import event_file_writer

    import hypergnc.train.runner as runner_module

    clock = [float(int(time.time()))]

    def sleep(s):
        clock[0] += s

    fake = types.SimpleNamespace(time=lambda: clock[0], sleep=sleep, perf_counter=time.perf_counter)
    monkeypatch.setattr(event_file_writer, "time", fake)
    monkeypatch.setattr(runner_module, "time", fake)
    monkeypatch.setattr(event_file_writer._global_uid, "_value", 8)
    straight = Runner(tiny(seed=3, save_interval=2), tmp_path / "a")
    straight.learn(4)
    first = Runner(tiny(seed=3, save_interval=2), tmp_path / "b")
    first.learn(2)
    resumed = Runner(tiny(seed=3, save_interval=2), tmp_path / "b")
    resumed.load(latest_checkpoint(tmp_path / "b"))
    assert resumed.iteration == 2
    resumed.learn(4)
    sa, sb = straight.alg.save(), resumed.alg.save()
    for k, v in sa["actor_state_dict"].items():
        assert torch.equal(v, sb["actor_state_dict"][k]), k
    for k, v in sa["critic_state_dict"].items():
        assert torch.equal(v, sb["critic_state_dict"][k]), k
    opt_a, opt_b = sa["optimizer_state_dict"]["state"], sb["optimizer_state_dict"]["state"]
    for k in opt_a:
        assert torch.equal(opt_a[k]["exp_avg"], opt_b[k]["exp_avg"])
    assert straight.alg.learning_rate == resumed.alg.learning_rate
    # The TensorBoard log continues without a gap: iteration k is logged at step k, and resuming after
    # iteration 2 keeps step 2 (purging drops only what a run logged past its checkpoint).
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    resumed.writer.flush()
    log = EventAccumulator(str(tmp_path / "b" / "tensorboard"), size_guidance={"scalars": 0})
    log.Reload()
    assert [e.step for e in log.Scalars("Loss/value")] == [1, 2, 3, 4]


def test_resume_with_a_changed_config_trains_with_the_new_config(tmp_path):
    # A fine-tune resumes a run with new training options; the env must draw from the new ranges, not restore the
    # checkpoint's (a resumed run once kept the old draw ranges and silently ignored embedding_active_low).
    first = Runner(tiny(save_interval=1), tmp_path / "run")
    first.learn(1)
    assert "env.emb_low" not in first.env.state_dict()
    cfg = tiny(save_interval=1)
    cfg.env.augment.embedding_active_low = 0.3
    cfg.env.augment.embedding_train_ranges = ("docking:safe:0:1",)
    tuned = Runner(cfg, tmp_path / "run")
    tuned.load(latest_checkpoint(tmp_path / "run"))
    dock = tuned.env.blocks[tuned.env.task_names.index("docking")]
    assert tuned.env.emb_low[dock, 0].max().item() == pytest.approx(0.3)
    assert tuned.env.emb_high[dock, 4].min().item() == pytest.approx(1.0)
    # priority rewards follow the new config too: a saved snapshot of the weights is not restored into a task
    cfg_off = tiny(save_interval=1)
    cfg_off.env.augment.priority_rewards = False
    off = Runner(cfg_off, tmp_path / "off")
    state = tuned.env.state_dict()
    state["task.docking.priority"] = torch.full((off.env.tasks[0].n, 5), 3.0)
    off.env.load_state_dict(state)
    assert all(t.priority is None for t in off.env.tasks)
    # an older checkpoint that still holds the draw ranges loads, and they are ignored
    old = first.env.state_dict()
    old["env.emb_low"] = torch.full_like(tuned.env.emb_low, 0.8)
    tuned.env.load_state_dict(old)
    assert tuned.env.emb_low[dock, 0].max().item() == pytest.approx(0.3)


def test_interrupt_mid_iteration_writes_a_checkpoint_that_resumes_exactly(tmp_path):
    straight = Runner(tiny(seed=4), tmp_path / "a")
    straight.learn(3)
    runner = Runner(tiny(seed=4), tmp_path / "b")
    runner.learn(2)
    calls = {"n": 0}
    real_step = runner.env.step

    def flaky(actions):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real_step(actions)

    runner.env.step = flaky
    with pytest.raises(KeyboardInterrupt):
        runner.learn(3)
    ckpt = latest_checkpoint(tmp_path / "b")
    assert ckpt.name == "model_000002.pt"
    resumed = Runner(tiny(seed=4), tmp_path / "c")
    resumed.load(ckpt)
    resumed.learn(3)
    for k, v in straight.alg.save()["actor_state_dict"].items():
        assert torch.equal(v, resumed.alg.save()["actor_state_dict"][k]), k


def test_config_overrides_are_type_checked():
    cfg = preset("hypergnc")
    apply_override(cfg, "ppo.learning_rate=1e-3")
    apply_override(cfg, "model.actor_hidden=64,64")
    apply_override(cfg, "env.embedding_sampling=episode")
    apply_override(cfg, "env.augment.embedding_train_ranges=docking:safe:0:1,navigation_obstacles:att:0:1")
    assert cfg.ppo.learning_rate == 1e-3 and cfg.model.actor_hidden == (64, 64)
    assert cfg.env.augment.embedding_train_ranges == ("docking:safe:0:1", "navigation_obstacles:att:0:1")
    # YAML-quoted items
    apply_override(cfg, "env.augment.embedding_train_ranges=['docking:safe:0:1', \"inspection:vel:0:1\"]")
    assert cfg.env.augment.embedding_train_ranges == ("docking:safe:0:1", "inspection:vel:0:1")
    apply_override(cfg, "env.augment.embedding_train_ranges=docking:safe:0:1,navigation_obstacles:att:0:1")
    # task parameters: typed, reachable by -o and kept in config.yaml
    apply_override(cfg, "env.task_cfgs.track_velocities.target_sampling=vector")
    apply_override(cfg, "env.task_cfgs.navigation_obstacles.obstacles.max_obstacles=5")
    again = load_yaml(to_yaml(cfg))
    assert again == cfg and again.env.task_cfgs["navigation_obstacles"].obstacles.max_obstacles == 5
    for bad, msg in (("env.task_cfgs.nope.x=1", "unknown task 'nope'"),
                     ("env.task_cfgs.docking.nope=1", "unknown key 'nope' in env.task_cfgs.docking"),
                     ("env.curriculum_steps=100", "curriculum_iterations")):
        with pytest.raises(ConfigError, match=msg):
            apply_override(cfg, bad)
    with pytest.raises(ConfigError, match="unknown task"):
        load_yaml(to_yaml(preset("hypergnc")).replace("augment:", "task_cfgs:\n    nope: {}\n  augment:"))
    with pytest.raises(ConfigError, match="unknown key 'learning_rat'"):
        apply_override(cfg, "ppo.learning_rat=1")
    with pytest.raises(ConfigError, match="cannot read 'abc' as float"):
        apply_override(cfg, "ppo.learning_rate=abc")
    with pytest.raises(ConfigError, match="expected key=value"):
        apply_override(cfg, "ppo.learning_rate")
    again = load_yaml(to_yaml(cfg))
    assert again == cfg


def test_distributed_cuda_without_gpu_is_a_clear_error(monkeypatch):
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(TrainError, match="no CUDA device"):
        Runner(tiny(), device="cuda")


def test_two_cpu_ranks_stay_in_lockstep(tmp_path):
    """torchrun with 2 gloo ranks: different rollouts (seed + rank), identical models after every update, and only
    rank 0 writes checkpoints and logs."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    worker = Path(__file__).with_name("_dist_worker.py")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2",
                           "--master_port=29517", str(worker), str(tmp_path)],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1))
    assert (r0["rank"], r1["rank"]) == (0, 1)
    assert not torch.equal(r0["obs0"], r1["obs0"]), "ranks should roll out different envs"
    assert r0["lr"] == r1["lr"]
    assert r0["state"].keys() == r1["state"].keys()
    for k in r0["state"]:
        assert torch.equal(r0["state"][k], r1["state"][k]), f"{k} differs between ranks"
    fresh = Runner(tiny(envs_per_task=4))
    moved = [k for k, v in fresh.alg.actor.state_dict().items() if not torch.equal(v, r0["state"][k])]
    assert moved, "the update changed nothing"
    ckpts = sorted(p.name for p in (tmp_path / "run" / "checkpoints").glob("*.pt"))
    assert ckpts == ["model_000001.pt", "model_000002.pt"]
    assert len(list((tmp_path / "run" / "tensorboard").glob("events.*"))) == 1


@pytest.mark.gpu
def test_trains_on_cuda():
    runner = Runner(tiny(), device="cuda")
    assert runner.learn(1)[0]["env_steps_per_s"] > 0


def _docking_return(runner, episodes=64, seed=123):
    from hypergnc.envs import EnvCfg, MultiTaskEnv

    cfg = runner.cfg.env
    env = MultiTaskEnv(EnvCfg(robot=cfg.robot, tasks=("docking",), envs_per_task=episodes, seed=seed,
                              episode_length_s=cfg.episode_length_s, randomization=cfg.randomization))
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(env.max_episode_length):
            obs, *_ = env.step(runner.alg.actor(obs))
    return env.first_episode_return.mean().item()


@pytest.mark.slow
@pytest.mark.parametrize("method", ["hypergnc", "mtrl"])
def test_short_run_raises_docking_return(method):
    """Ten PPO iterations on Int-Ball2 docking (256 envs, fp32 on every CPU) lift the return of 64 deterministic
    episodes. Measured (seed 0): hypergnc -2.4 -> 24.9 (19.3 after 5 iterations, 18.9 after 15), mtrl -1.9 -> 16.5
    (8.2 after 15: PPO's early curve is not monotonic, hence the margin); the episodes end 0.9 / 1.2 m from the goal
    instead of 2.8 m. With the goal hidden from the policy (a broken observation slot) the same run stays at -2.2,
    and a no-op update at the start. (60 iterations, as this test once ran, cost 6x: 45 / 76.)"""
    cfg = tiny(method, "intball2", envs_per_task=256, tasks=("docking",), seed=0, precision="fp32")
    cfg.env.episode_length_s = 10.0
    cfg.ppo.num_mini_batches = 4
    cfg.ppo.num_learning_epochs = 5
    runner = Runner(cfg)
    before = _docking_return(runner)
    runner.learn(10)
    after = _docking_return(runner)
    assert after > before + 8.0, (before, after)


def test_eval_protocol_on_a_tiny_checkpoint(tmp_path, monkeypatch):
    from hypergnc.train.evaluate import evaluate, format_tables, to_json

    runner = Runner(tiny(save_interval=1), tmp_path / "run")
    runner.learn(1)
    report = evaluate(latest_checkpoint(tmp_path / "run"), seeds=2, episodes=3,
                      tasks=("docking", "inspection", "stabilization"))
    out = to_json(report)
    assert set(out["docking"]) >= {"e_p", "e_p_std", "e_o", "e_o_std"}
    assert set(out["inspection"]) >= {"e_o", "sr", "sr_std"} and 0 <= out["inspection"]["sr"] <= 100
    assert set(out["stabilization"]) >= {"e_v", "e_w"}
    assert report["results"]["docking"]["episodes"] == 6
    text = format_tables(report["results"])
    assert "docking/e_p" in text and "Zero-shot" in text
    # the JSON names the checkpoint relative to the working directory (no machine path in a committed result)
    from hypergnc.train.evaluate import _shown_path

    ckpt = latest_checkpoint(tmp_path / "run")
    assert report["meta"]["checkpoint"] == str(ckpt)  # outside the working directory: as given
    monkeypatch.chdir(tmp_path)
    assert _shown_path(ckpt.resolve()) == str(Path("run") / "checkpoints" / ckpt.name)


def _report(robot, method, **metrics):
    return {"meta": {"robot": robot, "method": method, "checkpoint": f"{robot}.pt"},
            "results": {"docking": {**metrics, **{f"{k}_std": 9.9 for k in metrics}, "episodes": 4}}}


def test_across_seeds_is_the_spread_between_checkpoints():
    from hypergnc.train.evaluate import across_seeds, format_seed_tables

    reports = [_report("intball2", "hypergnc", e_p=v, e_o=2 * v) for v in (0.01, 0.02, 0.06)]
    agg = across_seeds(reports)["docking"]
    assert agg["e_p"] == pytest.approx(0.03) and agg["e_o"] == pytest.approx(0.06)
    assert agg["e_p_std"] == pytest.approx(0.026457513, rel=1e-6)  # sample std (ddof 1), not the episodes' 9.9
    assert agg["e_p_per_seed"] == [0.01, 0.02, 0.06]
    text = format_seed_tables(reports)
    assert "ckpt 3" in text and "0.030 ± 0.026" in text and "across 3 checkpoints" in text
    with pytest.raises(ValueError, match="different robots"):
        across_seeds([reports[0], _report("floating_platform", "hypergnc", e_p=0.1, e_o=0.1)])


def test_eval_command_over_several_checkpoints(tmp_path):
    import json

    from click.testing import CliRunner

    from hypergnc.cli import main

    runner = Runner(tiny(save_interval=1), tmp_path / "run")
    runner.learn(1)
    ckpt = str(latest_checkpoint(tmp_path / "run"))
    out = tmp_path / "eval.json"
    r = CliRunner().invoke(main, ["eval", ckpt, ckpt, "--seeds", "1", "--episodes", "2", "--tasks", "docking",
                                  "--json", str(out)])
    assert r.exit_code == 0, r.output
    assert "mean ± std" in r.output and "ckpt 2" in r.output
    # the progress (stderr; plain lines off a terminal): one unit per checkpoint, task and seed, the ETA from the
    # units after the first
    assert "eval 1/2  checkpoint 1/2, docking: seed 1/1 done  ETA ?\n" in r.output, r.output
    assert "eval 2/2  checkpoint 2/2, docking: seed 1/1 done  ETA 0m00s\n" in r.output, r.output
    data = json.loads(out.read_text())
    assert len(data["checkpoints"]) == 2 and len(data["across_seeds"]["docking"]["e_p_per_seed"]) == 2
    assert data["across_seeds"]["docking"]["e_p_std"] == 0.0  # one checkpoint twice: the same episodes


def test_bad_checkpoint_is_refused(tmp_path):
    from hypergnc.train.runner import load_checkpoint

    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(TrainError, match="cannot read checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(TrainError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")




def test_per_task_advantage_normalization():
    """'task': each task's block of advantages has mean 0 and std 1 on its own; 'batch': only the whole batch."""
    import rsl_rl.algorithms

    for mode in ("task", "batch"):
        cfg = tiny(envs_per_task=16)
        cfg.ppo.advantage_normalization = mode
        runner = Runner(cfg)
        alg, env = runner.alg, runner.env
        obs = env.get_observations()
        with torch.inference_mode():
            for _ in range(cfg.num_steps_per_env):
                obs, rew, dones, extras = env.step(alg.act(obs))
                # Scale one task's reward up 50x, as inspection's was: the batch statistics then follow that task.
                rew = rew.clone()
                rew[env.blocks[2]] *= 50.0
                alg.process_env_step(obs, rew, dones, extras)
            alg.compute_returns(obs)
        adv = alg.storage.advantages
        stds = [adv[:, b].std().item() for b in env.blocks]
        if mode == "task":
            for b in env.blocks:
                assert abs(adv[:, b].mean().item()) < 1e-5 and abs(adv[:, b].std().item() - 1.0) < 1e-4
        else:
            assert abs(adv.mean().item()) < 1e-5 and abs(adv.std().item() - 1.0) < 1e-4
            assert stds[2] > 5 * max(stds[i] for i in (0, 1, 3)), stds  # the scaled task dominates
        assert set(alg.task_stats) >= {f"{t}/advantage_std" for t in env.task_names}
        assert isinstance(alg, rsl_rl.algorithms.PPO)


def test_pcgrad_with_one_task_is_plain_ppo():
    """With one task there is nothing to project: PCGrad's update must be PPO's, parameter for parameter."""
    runs, init = [], None
    for m in ("pcgrad", "mtrl_taskid"):  # one after the other: each run seeds and then draws from torch's RNG
        r = Runner(tiny(m, tasks=["docking"], precision="fp32"))
        init = init or {k: v.clone() for k, v in r.alg.actor.state_dict().items()}
        r.learn(1)
        runs.append(r)
    a, b = (r.alg.actor.state_dict() for r in runs)
    assert any(not torch.equal(a[k], init[k]) for k in a), "the update changed nothing"
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-6)
    ca, cb = (r.alg.critic.state_dict() for r in runs)
    for k in ca:
        torch.testing.assert_close(ca[k], cb[k], rtol=1e-4, atol=1e-6)


def test_multicritic_takes_each_sample_from_its_own_tasks_head():
    from tensordict import TensorDict

    from hypergnc.train.models import MultiCriticModel

    obs = TensorDict({"policy": torch.randn(6, 5), "task_id": torch.eye(3)[torch.tensor([0, 1, 2, 2, 1, 0])]},
                     batch_size=[6])
    model = MultiCriticModel(obs, {"critic": ["policy"]}, "critic", 1, hidden_dims=(8,), obs_normalization=False)
    with torch.no_grad():
        for t, critic in enumerate(model.critics):
            last = critic[-1]
            last.weight.zero_()
            last.bias.fill_(10.0 * (t + 1))
    values = model(obs).squeeze(-1)
    torch.testing.assert_close(values, torch.tensor([10.0, 20.0, 30.0, 30.0, 20.0, 10.0]))
    # gradients reach only the head of the samples' task
    obs0 = obs[:1]  # task 0
    model(obs0).sum().backward()
    assert model.critics[0][-1].bias.grad.abs().sum() > 0
    assert all(c[-1].bias.grad is None or c[-1].bias.grad.abs().sum() == 0 for c in model.critics[1:])


@pytest.mark.parametrize("mode", ["task", "batch"])
def test_advantages_are_normalized_within_each_task(mode):
    """ppo.advantage_normalization: 'task' gives every task's block mean 0 / std 1 (the balance fix); 'batch'
    normalizes the whole batch only (rsl_rl's), so the blocks keep their different scales."""
    cfg = tiny(precision="fp32")
    cfg.ppo.advantage_normalization = mode
    runner = Runner(cfg)
    runner.learn(1)
    adv = runner.alg.storage.advantages
    means = torch.stack([adv[:, b].mean() for b in runner.env.blocks])
    stds = torch.stack([adv[:, b].std() for b in runner.env.blocks])
    if mode == "task":
        assert means.abs().max() < 1e-5 and (stds - 1).abs().max() < 1e-4
    else:
        assert abs(adv.mean().item()) < 1e-5 and abs(adv.std().item() - 1) < 1e-4
        assert (stds - 1).abs().max() > 0.05, "the tasks' scales should differ under batch normalization"
    stats = runner.alg.task_stats
    assert all(stats[f"{t}/advantage_std"] > 0 for t in runner.env.task_names)


def test_zero_shot_probe_logs_the_compositions_without_changing_the_training(tmp_path):
    """probe_interval: the zero-shot tasks flown every N iterations into the history and TensorBoard; the trained
    parameters are those of the same run without the probe, the probe is what a LoadedPolicy flies from the
    saved checkpoint with the same seed, and it repeats exactly (same starts each time)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from hypergnc.train.evaluate import LoadedPolicy, rollout
    from hypergnc.train.runner import PROBE_SEED

    tasks = ("point_navigation", "stabilization")
    plain_cfg, probed_cfg = tiny(seed=5), tiny(seed=5, probe_interval=1, probe_episodes=4, probe_tasks=tasks)
    for cfg in (plain_cfg, probed_cfg):
        cfg.env.episode_length_s = 8.0  # 40 steps: a short probe
    plain = Runner(plain_cfg, tmp_path / "a")
    plain.learn(2)
    probed = Runner(probed_cfg, tmp_path / "b")
    probed.learn(2)
    a, b = plain.alg.save(), probed.alg.save()
    for k, v in a["actor_state_dict"].items():
        assert torch.equal(v, b["actor_state_dict"][k]), k
    assert [sorted(h["probe"]) for h in probed.history] == [sorted(tasks)] * 2
    last = probed.history[-1]["probe"]
    assert all(torch.isfinite(torch.tensor(v)) for m in last.values() for v in m.values())
    assert probed.probe() == last
    policy = LoadedPolicy(latest_checkpoint(tmp_path / "b"))
    flown = rollout(policy, policy.make_env("point_navigation", 4, seed=PROBE_SEED))
    assert float(flown["metrics"]["e_p"].mean()) == pytest.approx(last["point_navigation"]["e_p"], rel=1e-3)
    probed.writer.flush()
    log = EventAccumulator(str(tmp_path / "b" / "tensorboard"), size_guidance={"scalars": 0})
    log.Reload()
    assert [e.step for e in log.Scalars("probe/stabilization/e_w")] == [1, 2]
    with pytest.raises(TrainError, match="unknown task"):  # refused before any training
        Runner(tiny(probe_interval=1, probe_tasks=("hover",)))
    with pytest.raises(TrainError, match="probe_interval must be >= 0"):
        Runner(tiny(probe_interval=-5))
