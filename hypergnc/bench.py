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
                precision: str = "auto", progress=None) -> list[dict]:
    """Whole PPO iterations (rollout + update) per method with the same sizes; the first WARMUP_ITERATIONS
    (compilation, allocator warm-up) are not counted. ``progress(iterations_done, env_steps_per_s)`` after each."""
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
        shown = None if progress is None else (
            lambda runner, record, total: progress(record["iteration"], record["env_steps_per_s"]))
        history = runner.learn(iterations + WARMUP_ITERATIONS, progress=shown)[WARMUP_ITERATIONS:]
        rollout = sum(h["rollout_s"] for h in history) / len(history)
        update = sum(h["update_s"] for h in history) / len(history)
        steps = runner.env.num_envs * cfg.num_steps_per_env
        out.append({"robot": robot, "method": method, "num_envs": runner.env.num_envs, "iterations": iterations,
                    "env_steps_per_s": steps / (rollout + update), "rollout_s": rollout, "update_s": update,
                    "parameters": runner.parameter_counts()["total"], "compiled": compile,
                    "precision": runner.precision,
                    "embedding_sampling": embedding_sampling, "device": str(runner.device), **cpu_info()})
    return out


PAPER_COST_VS_MTRL = 423 / 291
"""Hyper-GNC's training time over MTRL's in the paper (423 and 291 min on one RTX 4090)."""


def relative_costs(results: list[dict], reference: dict | None) -> dict[str, float]:
    """Adds to each ``bench_train`` / ``bench_bare_ppo`` row its speed against ``reference`` (``vs_reference``) and,
    per precision timed with both hypergnc and mtrl, each row's cost against mtrl (``cost_vs_mtrl``: mtrl's env
    steps/s over its own). Returns hypergnc's cost against mtrl per such precision."""
    if reference is not None:
        for r in results:
            r["vs_reference"] = r["env_steps_per_s"] / reference["env_steps_per_s"]
    out = {}
    for precision in {r["precision"] for r in results if r["method"] == "hypergnc"}:
        by = {r["method"]: r for r in results if r["precision"] == precision}
        if "hypergnc" in by and "mtrl" in by:
            out[precision] = by["mtrl"]["env_steps_per_s"] / by["hypergnc"]["env_steps_per_s"]
            for r in by.values():
                r["cost_vs_mtrl"] = by["mtrl"]["env_steps_per_s"] / r["env_steps_per_s"]
    return out


def bench_bare_ppo(robot: str, num_envs: int = 4096, iterations: int = 5, compile: bool = True,
                   device: str = "cpu", progress=None) -> dict:
    """The reference a PPO implementation is measured against: a bare fp32 PPO written directly in torch on the same
    env — plain MLP actor [32, 32] tanh with a Gaussian head and MLP critic [256, 256] ELU (the paper's sizes),
    16 steps per env, GAE, 5 epochs × 4 minibatches of Adam on the clipped surrogate + value loss; no normalizers,
    no schedule, no logging, eager models (the simulator compiled as in training). ``progress(iterations_done,
    env_steps_per_s)`` after each iteration."""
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
        if progress is not None:
            progress(it + 1, n * steps / (t2 - t0))
    rollout = sum(t[0] for t in times) / len(times)
    update = sum(t[1] for t in times) / len(times)
    return {"robot": robot, "method": "bare_ppo_fp32", "num_envs": n, "iterations": iterations,
            "env_steps_per_s": n * steps / (rollout + update), "rollout_s": rollout, "update_s": update,
            "parameters": sum(p.numel() for p in params), "compiled": False, "precision": "fp32",
            "device": device, **cpu_info()}


def profile_train(robot: str, method: str = "hypergnc", num_envs: int = 4096, compile: bool = True,
                  precision: str = "auto", device: str = "cpu") -> dict:
    """Where one PPO iteration's time goes, timed inside a real iteration (after the warm-up iterations).

    Rollout: the simulator, the env step, the models' calls and the rest (storage, GAE). Update: rsl_rl's own
    update runs with timers around each piece it calls — minibatch gather, the actor's network (with its
    generators), the actor model's rest (observation concat and normalizer), the distribution's update,
    log-probability, entropy and KL, the critic, the backward pass split by network, gradient clipping, Adam, the
    normalizer updates. The backward is split exactly: the loss's gradients with respect to the actor network's and
    the critic's outputs first (the losses' and the distribution's backward), then each network's own backward from
    those (the same gradients as one ``loss.backward()``: the networks share no parameters). "other" is what is
    left of the measured update (loss arithmetic, the KL schedule's comparisons, Python): the buckets add up to the
    iteration by construction, so a large "other" is a finding, not a rounding."""
    import collections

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
    actor, critic = alg.actor, alg.critic
    acc: dict[str, float] = collections.defaultdict(float)
    phase = {"update": False}
    captured: dict[str, torch.Tensor] = {}
    restore: list = []

    def patch(obj, name, key, capture=None, phases=("rollout", "update")):
        original = getattr(obj, name)
        own = name in vars(obj) if not isinstance(obj, type) else True

        def wrapper(*a, **k):
            t = time.perf_counter()
            out = original(*a, **k)
            current = "update" if phase["update"] else "rollout"
            if current in phases:
                acc[f"{current}:{key}"] += time.perf_counter() - t
                if capture and phase["update"] and torch.is_grad_enabled():
                    captured[capture] = out
            return out

        setattr(obj, name, wrapper)
        restore.append((obj, name, original if own else None))

    def sync():
        if torch.device(device).type == "cuda":
            torch.cuda.synchronize()

    patch(env.sim, "step", "sim", phases=("rollout",))
    patch(env, "step", "env", phases=("rollout",))
    patch(actor, "forward", "actor", phases=("rollout", "update"))
    patch(critic, "forward", "critic", capture="critic_out")
    patch(actor.mlp, "forward", "actor network", capture="actor_out", phases=("update",))
    if actor.distribution is not None:
        patch(actor.distribution, "update", "distribution update", phases=("update",))
    patch(actor, "get_output_log_prob", "log-probability", phases=("update",))
    patch(actor, "get_kl_divergence", "KL", phases=("update",))
    patch(actor, "update_normalization", "normalizer updates", phases=("update",))
    patch(critic, "update_normalization", "normalizer updates", phases=("update",))
    patch(alg.optimizer, "step", "Adam", phases=("update",))
    dist_cls = type(actor.distribution) if actor.distribution is not None else None
    entropy_prop = getattr(dist_cls, "entropy", None) if dist_cls is not None else None
    entropy_own = dist_cls is not None and "entropy" in vars(dist_cls)
    if isinstance(entropy_prop, property):
        def entropy(self):
            t = time.perf_counter()
            out = entropy_prop.fget(self)
            if phase["update"]:
                acc["update:entropy"] += time.perf_counter() - t
            return out
        dist_cls.entropy = property(entropy)
    clip_original = torch.nn.utils.clip_grad_norm_

    def clip(*a, **k):
        t = time.perf_counter()
        out = clip_original(*a, **k)
        acc["update:gradient clipping"] += time.perf_counter() - t
        return out

    backward_original = torch.Tensor.backward

    def backward(loss, *a, **k):
        if not (phase["update"] and "actor_out" in captured and "critic_out" in captured and loss.dim() == 0):
            return backward_original(loss, *a, **k)
        outs = [captured.pop("actor_out"), captured.pop("critic_out")]
        t0 = time.perf_counter()
        grads = torch.autograd.grad(loss, outs, retain_graph=True, allow_unused=True)
        sync()
        t1 = time.perf_counter()
        if grads[1] is not None:
            backward_original(outs[1], grads[1], retain_graph=True)
        sync()
        t2 = time.perf_counter()
        if grads[0] is not None:
            backward_original(outs[0], grads[0])
        sync()
        t3 = time.perf_counter()
        acc["update:backward: losses and distribution"] += t1 - t0
        acc["update:backward: critic"] += t2 - t1
        acc["update:backward: actor network"] += t3 - t2
        return None

    generator_original = alg.storage.mini_batch_generator

    def generator(*a, **k):
        it = generator_original(*a, **k)
        while True:
            t = time.perf_counter()
            try:
                batch = next(it)
            except StopIteration:
                return
            acc["update:minibatch gather"] += time.perf_counter() - t
            yield batch

    alg.storage.mini_batch_generator = generator
    update_original = alg.update

    def update(*a, **k):
        phase["update"] = True
        torch.nn.utils.clip_grad_norm_ = clip
        torch.Tensor.backward = backward
        try:
            return update_original(*a, **k)
        finally:
            phase["update"] = False
            torch.nn.utils.clip_grad_norm_ = clip_original
            torch.Tensor.backward = backward_original

    alg.update = update
    try:
        record = runner.learn(WARMUP_ITERATIONS + 1)[-1]
    finally:
        for obj, name, original in reversed(restore):
            if original is None:
                delattr(obj, name)
            else:
                setattr(obj, name, original)
        del alg.update, alg.storage.mini_batch_generator
        if isinstance(entropy_prop, property):
            if entropy_own:
                dist_cls.entropy = entropy_prop
            else:
                del dist_cls.entropy
    r = {k.split(":", 1)[1]: v for k, v in acc.items() if k.startswith("rollout:")}
    rollout = {"simulator": r.get("sim", 0.0),
               "env (rewards, resets, observations)": r.get("env", 0.0) - r.get("sim", 0.0),
               "actor (act)": r.get("actor", 0.0), "critic (values)": r.get("critic", 0.0)}
    rollout["storage, GAE and bookkeeping"] = record["rollout_s"] - sum(rollout.values())
    u = {k.split(":", 1)[1]: v for k, v in acc.items() if k.startswith("update:")}
    dist_parts = ("distribution update", "log-probability", "entropy", "KL")
    update = {
        "minibatch gather": u.get("minibatch gather", 0.0),
        "forward: actor network (with generators)": u.get("actor network", 0.0),
        "forward: actor model rest (concat, normalizer)": (u.get("actor", 0.0) - u.get("actor network", 0.0)
                                                           - u.get("distribution update", 0.0)),
        "forward: distribution (update, log-prob, entropy)": sum(u.get(k, 0.0) for k in dist_parts[:3]),
        "KL (adaptive schedule)": u.get("KL", 0.0),
        "forward: critic": u.get("critic", 0.0),
        "backward: losses and distribution": u.get("backward: losses and distribution", 0.0),
        "backward: actor network": u.get("backward: actor network", 0.0),
        "backward: critic": u.get("backward: critic", 0.0),
        "gradient clipping": u.get("gradient clipping", 0.0),
        "Adam": u.get("Adam", 0.0),
        "normalizer updates": u.get("normalizer updates", 0.0),
    }
    update["other (loss arithmetic, KL comparisons, Python)"] = record["update_s"] - sum(update.values())
    minibatches = alg.num_mini_batches * alg.num_learning_epochs
    return {"robot": robot, "method": method, "num_envs": env.num_envs, "precision": runner.precision,
            "compiled": compile, "iteration_s": record["rollout_s"] + record["update_s"],
            "rollout_s": record["rollout_s"], "update_s": record["update_s"], "rollout": rollout,
            "update": update, "minibatches": minibatches, **cpu_info()}


def cpu_info() -> dict:
    """The CPU a figure came from: model name and the flags that decide the training precision."""
    import platform

    import torch

    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                fields.setdefault(key.strip(), value.strip())
                if key.strip() == "flags":
                    break
    except OSError:
        pass
    flags = set(fields.get("flags", "").split())
    model = fields.get("model name") or platform.processor() or "unknown"
    if "cpu family" in fields:  # a virtual machine may show only the vendor's name: the family tells the generation
        model += f" (family {fields['cpu family']}, model {fields.get('model', '?')})"
    wanted = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
    return {"cpu": model, "cpu_flags": [f for f in wanted if f in flags], "cpu_family": cpu_family(flags),
            "torch_threads": torch.get_num_threads()}


def cpu_family(flags) -> str:
    """'amx' (bf16 matrix tiles), 'avx512_bf16' (e.g. AMD Zen 4), 'avx512', 'avx2' or 'other'."""
    flags = set(flags)
    if "amx_bf16" in flags:
        return "amx"
    if "avx512_bf16" in flags:
        return "avx512_bf16"
    if "avx512f" in flags:
        return "avx512"
    return "avx2" if "avx2" in flags else "other"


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
