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
    for _ in range(3):  # warm-up, includes compilation
        sim.step(actions)
    _sync(sim.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step(actions)
    _sync(sim.device)
    elapsed = time.perf_counter() - t0
    return {
        "robot": robot,
        "num_envs": num_envs,
        "control_steps_per_s": num_envs * steps / elapsed,
        "substeps": substeps,
        "device": str(sim.device),
        "compiled": compile,
        "torch_threads": torch.get_num_threads(),
    }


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
    for _ in range(5):
        env.step(actions)
    _sync(env.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(actions)
    _sync(env.device)
    elapsed = time.perf_counter() - t0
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
