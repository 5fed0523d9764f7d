"""Benchmarks behind ``hypergnc bench``: measure and return figures, never assert them."""

from __future__ import annotations

import time


def bench_sim(robot: str, num_envs: int, steps: int = 100, substeps: int = 12, device: str = "cpu",
              compile: bool = True) -> dict:
    """Time ``steps`` control steps of ``num_envs`` envs with random thruster commands."""
    import torch

    from hypergnc.robots import load_robot
    from hypergnc.sim import RigidBodySim, SimCfg

    cfg = SimCfg(control_dt=0.2, physics_dt=0.2 / substeps, compile=compile)
    sim = RigidBodySim(load_robot(robot), num_envs, cfg, device=device)
    gen = torch.Generator(device=sim.device).manual_seed(0)
    actions = torch.rand(num_envs, sim.num_thrusters, generator=gen, device=sim.device)
    elapsed = _time_steps(sim.step, actions, steps, sim.device, warmup=3)
    return {
        "robot": robot,
        "num_envs": num_envs,
        "control_steps_per_s": num_envs * steps / elapsed,
        "substeps": substeps,
        "device": str(sim.device),
        "compiled": compile,
        "torch_threads": torch.get_num_threads(),
    }


def _time_steps(step, actions, steps: int, device, warmup: int) -> float:
    """Seconds for ``steps`` calls of ``step(actions)`` after ``warmup`` calls (which include compilation)."""
    for _ in range(warmup):
        step(actions)
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        step(actions)
    _sync(device)
    return time.perf_counter() - t0


def _sync(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_mujoco_reference(robot: str, steps: int = 20000) -> float | None:
    """mj_step rate of a single body with this robot's joints (free joint or slide-slide-hinge), or None."""
    try:
        import mujoco
    except ImportError:
        return None
    from hypergnc.robots import load_robot
    from hypergnc.twin.mjcf import build_mjcf

    model = mujoco.MjModel.from_xml_string(build_mjcf(load_robot(robot), walls=False))  # the twin's own model
    data = mujoco.MjData(model)
    data.qvel[:] = 0.1
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return steps / (time.perf_counter() - t0)


def bench_env(robot: str, envs_per_task: int, steps: int = 100, device: str = "cpu", compile: bool = True) -> dict:
    """Time full multitask env steps (sim + tasks + observations + resets) with random commands."""
    import torch

    from hypergnc.envs import EnvCfg, MultiTaskEnv
    from hypergnc.sim import SimCfg

    env = MultiTaskEnv(EnvCfg(robot=robot, envs_per_task=envs_per_task, sim=SimCfg(compile=compile)), device=device)
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = torch.rand(env.num_envs, env.num_actions, generator=gen, device=env.device)
    elapsed = _time_steps(env.step, actions, steps, env.device, warmup=5)
    return {
        "robot": robot,
        "num_envs": env.num_envs,
        "tasks": list(env.task_names),
        "env_steps_per_s": env.num_envs * steps / elapsed,
        "step_ms": 1e3 * elapsed / steps,
        "device": str(env.device),
        "compiled": compile,
    }


WARMUP_ITERATIONS = 3


def bench_train(robot: str, methods: tuple[str, ...], num_envs: int = 4096, iterations: int = 5,
                compile: bool = True, embedding_sampling: str = "step", device: str = "cpu",
                precision: str = "auto") -> list[dict]:
    """Whole PPO iterations (rollout + update) per method with the same sizes; the first WARMUP_ITERATIONS
    (compilation, allocator warm-up) are not counted."""
    from hypergnc.train.config import preset
    from hypergnc.train.runner import Runner

    out = []
    for method in methods:
        cfg = preset(method, robot)
        cfg.env.envs_per_task = max(1, num_envs // len(cfg.env.tasks))
        cfg.env.sim.compile = compile
        cfg.env.embedding_sampling = embedding_sampling
        cfg.compile_models = compile
        cfg.precision = precision
        runner = Runner(cfg, device=device)
        # warm-up: the first iterations compile the networks for each batch shape and autograd mode
        history = runner.learn(iterations + WARMUP_ITERATIONS)[WARMUP_ITERATIONS:]
        rollout = sum(h["rollout_s"] for h in history) / len(history)
        update = sum(h["update_s"] for h in history) / len(history)
        steps = runner.env.num_envs * cfg.num_steps_per_env
        out.append({"robot": robot, "method": method, "num_envs": runner.env.num_envs, "iterations": iterations,
                    "env_steps_per_s": steps / (rollout + update), "rollout_s": rollout, "update_s": update,
                    "parameters": runner.parameter_counts()["total"], "compiled": compile,
                    "precision": runner.precision,
                    "embedding_sampling": embedding_sampling, "device": str(runner.device)})
    return out


def bench_bare_ppo(robot: str, num_envs: int = 4096, iterations: int = 5, compile: bool = True,
                   device: str = "cpu") -> dict:
    """The reference a PPO implementation is measured against: a bare fp32 PPO written directly in torch on the same
    env — plain MLP actor [32, 32] tanh with a Gaussian head and MLP critic [256, 256] ELU (the paper's sizes),
    16 steps per env, GAE, 5 epochs × 4 minibatches of Adam on the clipped surrogate + value loss; no normalizers,
    no schedule, no logging, eager models (the simulator compiled as in training)."""
    import torch
    from torch import nn

    from hypergnc.envs import EnvCfg, MultiTaskEnv
    from hypergnc.sim import SimCfg

    env = MultiTaskEnv(EnvCfg(robot=robot, envs_per_task=max(1, num_envs // 4), sim=SimCfg(compile=compile)),
                       device=device)
    n, obs_dim, act_dim = env.num_envs, env.obs_buf.shape[-1], env.robot.num_thrusters
    actor = nn.Sequential(nn.Linear(obs_dim, 32), nn.Tanh(), nn.Linear(32, 32), nn.Tanh(), nn.Linear(32, act_dim))
    critic = nn.Sequential(nn.Linear(obs_dim, 256), nn.ELU(), nn.Linear(256, 256), nn.ELU(), nn.Linear(256, 1))
    log_std = nn.Parameter(torch.zeros(act_dim))
    params = [*actor.parameters(), *critic.parameters(), log_std]
    opt = torch.optim.Adam(params, lr=1e-3)
    steps = 16
    times = []
    for it in range(iterations + WARMUP_ITERATIONS):
        t0 = time.perf_counter()
        obs_l, act_l, logp_l, val_l, rew_l, done_l = [], [], [], [], [], []
        obs = env.get_observations()["policy"]
        with torch.inference_mode():
            for _ in range(steps):
                dist = torch.distributions.Normal(actor(obs), log_std.exp())
                a = dist.sample()
                obs_l.append(obs)
                act_l.append(a)
                logp_l.append(dist.log_prob(a).sum(-1))
                val_l.append(critic(obs).squeeze(-1))
                obs, rew, done, _ = env.step(a.clamp(0.0, 1.0))
                obs = obs["policy"]
                rew_l.append(rew)
                done_l.append(done.float())
            last = critic(obs).squeeze(-1)
            adv = torch.zeros(steps, n)
            gae = torch.zeros(n)
            for t in reversed(range(steps)):
                nxt = last if t == steps - 1 else val_l[t + 1]
                delta = rew_l[t] + 0.99 * (1 - done_l[t]) * nxt - val_l[t]
                gae = delta + 0.99 * 0.95 * (1 - done_l[t]) * gae
                adv[t] = gae
            values = torch.stack(val_l)
            ret = (adv + values).reshape(-1)
            adv = ((adv - adv.mean()) / (adv.std() + 1e-8)).reshape(-1)
            b_obs, b_act = torch.cat(obs_l), torch.cat(act_l)
            b_logp = torch.cat(logp_l)
        t1 = time.perf_counter()
        b_obs, b_act, b_logp, adv, ret = (x.clone() for x in (b_obs, b_act, b_logp, adv, ret))
        mb = b_obs.shape[0] // 4
        for _ in range(5):
            perm = torch.randperm(b_obs.shape[0])
            for k in range(4):
                idx = perm[k * mb:(k + 1) * mb]
                dist = torch.distributions.Normal(actor(b_obs[idx]), log_std.exp())
                ratio = torch.exp(dist.log_prob(b_act[idx]).sum(-1) - b_logp[idx])
                surr = torch.max(-adv[idx] * ratio, -adv[idx] * ratio.clamp(0.8, 1.2)).mean()
                vloss = (critic(b_obs[idx]).squeeze(-1) - ret[idx]).pow(2).mean()
                loss = surr + vloss - 0.005 * dist.entropy().sum(-1).mean()
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(params, 1.0)
                opt.step()
        t2 = time.perf_counter()
        if it >= WARMUP_ITERATIONS:
            times.append((t1 - t0, t2 - t1))
    rollout = sum(t[0] for t in times) / len(times)
    update = sum(t[1] for t in times) / len(times)
    return {"robot": robot, "method": "bare_ppo_fp32", "num_envs": n, "iterations": iterations,
            "env_steps_per_s": n * steps / (rollout + update), "rollout_s": rollout, "update_s": update,
            "parameters": sum(p.numel() for p in params), "compiled": False, "precision": "fp32",
            "device": device}


def profile_train(robot: str, method: str = "hypergnc", num_envs: int = 4096, compile: bool = True,
                  precision: str = "auto", device: str = "cpu", repeats: int = 5) -> dict:
    """Where one PPO iteration's time goes. The rollout is split by timing the simulator, the env step and the
    models' calls inside a real iteration; the update by timing, on a real minibatch from that iteration, each
    piece as the update runs it (same precision, same compiled networks): actor network (with its generators),
    the generators' share (actor network minus the same layers without modulation), distribution (log-prob and
    entropy with their backward), critic, optimizer (gradient clipping and Adam), minibatch gather. "other" is the
    measured update minus those pieces times the number of minibatches (losses, KL schedule, normalizer update)."""
    import torch

    from hypergnc.train.config import preset
    from hypergnc.train.runner import Runner

    cfg = preset(method, robot)
    cfg.env.envs_per_task = max(1, num_envs // len(cfg.env.tasks))
    cfg.env.sim.compile = compile
    cfg.compile_models = compile
    cfg.precision = precision
    runner = Runner(cfg, device=device, quiet=True)
    runner.learn(WARMUP_ITERATIONS)  # compile and warm up
    env, alg = runner.env, runner.alg
    acc = {"sim": 0.0, "env": 0.0, "actor": 0.0, "critic": 0.0}
    phase = {"rollout": True}

    def timed(name, fn):
        def wrapper(*a, **k):
            t = time.perf_counter()
            out = fn(*a, **k)
            if phase["rollout"]:  # the update's forwards are timed below, piece by piece
                acc[name] += time.perf_counter() - t
            return out
        return wrapper

    def update_marked(fn):
        def wrapper(*a, **k):
            phase["rollout"] = False
            try:
                return fn(*a, **k)
            finally:
                phase["rollout"] = True
        return wrapper

    originals = (env.sim.step, env.step, alg.actor.forward, alg.critic.forward, alg.update)
    env.sim.step, env.step = timed("sim", env.sim.step), timed("env", env.step)
    alg.actor.forward, alg.critic.forward = timed("actor", alg.actor.forward), timed("critic", alg.critic.forward)
    alg.update = update_marked(alg.update)
    record = runner.learn(WARMUP_ITERATIONS + 1)[-1]
    env.sim.step, env.step, alg.actor.forward, alg.critic.forward, alg.update = originals
    del alg.actor.forward, alg.critic.forward, alg.update  # back to the class methods
    rollout = {"sim": acc["sim"], "env (rewards, resets, observations)": acc["env"] - acc["sim"],
               "actor (act)": acc["actor"], "critic (values)": acc["critic"]}
    rollout["storage and bookkeeping"] = record["rollout_s"] - sum(rollout.values())

    storage = alg.storage
    batch = next(storage.mini_batch_generator(alg.num_mini_batches, 1))
    obs = batch.observations
    actor, critic = alg.actor, alg.critic
    net = actor.mlp

    def clock(fn) -> float:
        fn()
        fn()
        best = float("inf")
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t)
        alg.optimizer.zero_grad()
        return best

    def actor_full():
        actor(obs, stochastic_output=True)
        (actor.get_output_log_prob(batch.actions).mean() - actor.output_entropy.mean()).backward()

    def actor_net():
        latent = actor.get_latent(obs)
        out = net(latent, obs["embedding"]) if hasattr(net, "layers") else net(latent)
        out.float().sum().backward()

    def critic_fb():
        critic(obs, masks=batch.masks).sum().backward()

    def optimizer():
        torch.nn.utils.clip_grad_norm_(actor.parameters(), alg.max_grad_norm)
        torch.nn.utils.clip_grad_norm_(critic.parameters(), alg.max_grad_norm)
        alg.optimizer.step()

    def gather():
        next(storage.mini_batch_generator(alg.num_mini_batches, 1))

    params_before = [p.detach().clone() for p in alg.optimizer.param_groups[0]["params"]]
    per = {"actor network": clock(actor_net)}
    if hasattr(net, "layers"):
        from hypergnc.train.precision import autocast

        bf16 = runner.precision == "bf16"

        def base_fb():
            latent = actor.get_latent(obs)
            with autocast(torch.device(device).type, bf16):
                x = latent
                for layer in net.layers[:-1]:
                    x = net.act(x @ layer.weight.T + layer.bias)
            (x.float() @ net.layers[-1].weight.T).sum().backward()

        base = clock(base_fb)
        per["  of which generators and modulation"] = max(per["actor network"] - base, 0.0)
    per["distribution (log-prob, entropy)"] = max(clock(actor_full) - per["actor network"], 0.0)
    per["critic"] = clock(critic_fb)
    actor_full()  # gradients for the optimizer to step on (kept until clock() clears them)
    critic_fb()
    per["optimizer (clip + Adam)"] = clock(optimizer)
    per["minibatch gather"] = clock(gather)
    with torch.no_grad():  # the optimizer steps above must not change the run's models
        for p, p0 in zip(alg.optimizer.param_groups[0]["params"], params_before):
            p.copy_(p0)
    minibatches = alg.num_mini_batches * alg.num_learning_epochs
    top = [v for k, v in per.items() if not k.startswith("  ")]
    update = {k: v * minibatches for k, v in per.items()}
    update["other (losses, KL schedule, normalizers)"] = record["update_s"] - sum(top) * minibatches
    return {"robot": robot, "method": method, "num_envs": env.num_envs, "precision": runner.precision,
            "compiled": compile, "iteration_s": record["rollout_s"] + record["update_s"],
            "rollout_s": record["rollout_s"], "update_s": record["update_s"], "rollout": rollout,
            "update": update, "minibatches": minibatches}


def _percentiles(samples) -> tuple[float, float, float]:
    import numpy as np

    a = np.asarray(samples) * 1e6
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())


RSS_SCRIPT = """
import sys, resource
sys.modules['torch'] = None
from hypergnc.runtime import Policy
import numpy as np
p = Policy.load(sys.argv[1])
obs = np.zeros(p.obs_dim)
for _ in range(1000):
    p.act(obs)
try:  # peak RSS of this process image (ru_maxrss would include the parent's peak from before exec)
    hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]
    print(int(hwm.split()[1]) / 1024.0)
except OSError:
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
"""


def bench_runtime(bundle: str, calls: int = 20000, torch_eager: bool = True) -> dict:
    """p50/p99/max of act() per engine and of set_embedding(); torch eager forward; size; RSS without torch."""
    import subprocess
    import sys
    from pathlib import Path

    import numpy as np

    from hypergnc.runtime import Policy, load_golden

    golden = load_golden(bundle)
    obs_set = golden["observations"]
    out = {"bundle": str(bundle), "calls": calls, "engines": [], "act_p50_us": {}, "act_p99_us": {},
           "act_max_us": {}}
    engines = ["numpy"]
    try:
        import onnxruntime  # noqa: F401

        engines.append("onnxruntime")
    except ImportError:
        pass
    for engine in engines:
        p = Policy.load(bundle, engine=engine)
        p.set_embedding(golden["embeddings"][0])
        for o in obs_set[:200]:
            p.act(o)
        samples = []
        n = len(obs_set)
        clock = time.perf_counter
        for i in range(calls):
            o = obs_set[i % n]
            t0 = clock()
            p.act(o)
            samples.append(clock() - t0)
        p50, p99, mx = _percentiles(samples)
        out["engines"].append(engine)
        out["act_p50_us"][engine], out["act_p99_us"][engine], out["act_max_us"][engine] = p50, p99, mx
    p = Policy.load(bundle)
    rng = np.random.default_rng(0)
    samples = []
    for _ in range(2000):
        e = rng.uniform(0, 1, 5)
        t0 = time.perf_counter()
        p.set_embedding(e)
        samples.append(time.perf_counter() - t0)
    out["set_embedding_p50_us"], out["set_embedding_p99_us"], out["set_embedding_max_us"] = _percentiles(samples)
    out["torch_eager_p50_us"] = _torch_eager(bundle, obs_set, golden["embeddings"][0]) if torch_eager else None
    out["bundle_bytes"] = sum(f.stat().st_size for f in Path(bundle).iterdir() if f.is_file())
    rss = subprocess.run([sys.executable, "-c", RSS_SCRIPT, str(bundle)], capture_output=True, text=True, check=True)
    out["rss_mb"] = float(rss.stdout.strip().splitlines()[-1])
    return out


def _torch_eager(bundle: str, obs_set, embedding) -> float | None:
    """The full hypernet actor in torch eager mode (generators and heads every call), batch 1."""
    try:
        import torch
    except ImportError:
        return None


    from hypergnc.runtime import Policy
    from hypergnc.train.hypernet import HyperMLP

    p = Policy.load(bundle)
    net = p.network
    if net.kind != "hyper":
        return None
    hidden = tuple(layer.shape[0] for layer in net.layers[:-1])
    gen_hidden = tuple(w.shape[0] for w, _ in net.layers[0].gen)
    model = HyperMLP(net.obs_dim, net.out_dim, hidden, net.activation, 5, gen_hidden, net.generator_activation,
                     "none")  # the heads' scale does not change the cost
    torch.set_num_threads(1)
    x = torch.tensor(obs_set[:1], dtype=torch.float32)
    e = torch.tensor(embedding, dtype=torch.float32).reshape(1, -1)
    samples = []
    with torch.inference_mode():
        for _ in range(200):
            model(x, e)
        for _ in range(2000):
            t0 = time.perf_counter()
            model(x, e)
            samples.append(time.perf_counter() - t0)
    return _percentiles(samples)[0]
