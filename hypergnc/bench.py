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
    if robot == "intball2":
        body = '<freejoint/><geom type="sphere" size="0.1" mass="3.3"/>'
    else:
        body = ('<joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/>'
                '<joint type="hinge" axis="0 0 1"/><geom type="cylinder" size="0.3 0.25" mass="5"/>')
    xml = (f'<mujoco><option timestep="{1 / 60}" gravity="0 0 0"/><worldbody><body name="robot">{body}'
           f'</body></worldbody></mujoco>')
    model = mujoco.MjModel.from_xml_string(xml)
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


def bench_train(robot: str, methods: tuple[str, ...], num_envs: int = 4096, iterations: int = 5,
                compile: bool = True, embedding_sampling: str = "step", device: str = "cpu") -> list[dict]:
    """Whole PPO iterations (rollout + update) per method with the same sizes; the first iteration (warm-up and
    compilation) is not counted."""
    from hypergnc.train.config import preset
    from hypergnc.train.runner import Runner

    out = []
    for method in methods:
        cfg = preset(method, robot)
        cfg.env.envs_per_task = max(1, num_envs // len(cfg.env.tasks))
        cfg.env.sim.compile = compile
        cfg.env.embedding_sampling = embedding_sampling
        cfg.compile_models = compile
        runner = Runner(cfg, device=device)
        history = runner.learn(iterations + 1)[1:]
        rollout = sum(h["rollout_s"] for h in history) / len(history)
        update = sum(h["update_s"] for h in history) / len(history)
        steps = runner.env.num_envs * cfg.num_steps_per_env
        out.append({"robot": robot, "method": method, "num_envs": runner.env.num_envs, "iterations": iterations,
                    "env_steps_per_s": steps / (rollout + update), "rollout_s": rollout, "update_s": update,
                    "parameters": runner.parameter_counts()["total"], "compiled": compile,
                    "embedding_sampling": embedding_sampling, "device": str(runner.device)})
    return out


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
    from pathlib import Path

    import yaml

    from hypergnc.runtime import Policy
    from hypergnc.train.hypernet import HyperMLP

    p = Policy.load(bundle)
    net = p.network
    if net.kind != "hyper":
        return None
    cfg = yaml.safe_load(Path(bundle, "config.yaml").read_text())
    hidden = tuple(layer.shape[0] for layer in net.layers[:-1])
    gen_hidden = tuple(w.shape[0] for w, _ in net.layers[0].gen)
    model = HyperMLP(net.obs_dim, net.out_dim, hidden, net.activation, 5, gen_hidden, net.generator_activation,
                     cfg["model"]["head_scaling"])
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
