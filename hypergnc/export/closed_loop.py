"""Closed-loop check of an int8 bundle (torch: the training simulator): the int8 policy and the float bundle it was
quantized from fly the same episodes of every task, and a task passes when the int8 policy meets the task's own
validation criteria (``TaskInfo.validation``, the criteria ``hypergnc export --eval`` marks the float bundle
with).

Protocol: ``hypergnc eval``'s (``evaluation_cfg``: the training env's randomization and task settings, seeds
10,000 + s, all obstacles, deterministic actions), with one difference: every episode flies the task's baked
embedding (its range mean) instead of one drawn from the range, because that is the only embedding an int8
bundle flies. The float bundle is flown on the very same episodes (same seeds, same starts, goals and
obstacles), so the deltas are the quantization's alone.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

SEEDS = 3
EPISODES = 128


def _fly(spec, task: str, embedding, act, episodes: int, seed: int) -> dict:
    """One batch of ``episodes`` first episodes of ``task`` flown by ``act(obs (B, obs_dim)) -> (B, n)``."""
    import torch

    from hypergnc.envs import MultiTaskEnv
    from hypergnc.envs.config import env_cfg_from_spec, evaluation_cfg

    cfg = evaluation_cfg(env_cfg_from_spec(spec), task, episodes, seed,
                         embedding_override=tuple(float(x) for x in embedding))
    env = MultiTaskEnv(dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, compile=False)))
    obs = env.reset()
    with torch.inference_mode():
        for _ in range(env.max_episode_length):
            actions = act(obs["policy"].double().numpy())
            obs, _, _, _ = env.step(torch.as_tensor(actions, dtype=torch.float32))
    metrics = {k: v.double().numpy() for k, v in env.first_episode_metrics[task].items()}
    metrics["return"] = env.first_episode_return.double().numpy()
    return metrics


def _summary(per_seed: list[dict]) -> dict:
    out = {}
    for m in per_seed[0]:
        v = np.concatenate([s[m] for s in per_seed])
        out[m] = float(v.mean())
        if m != "return":
            out[f"{m}_std"] = float(v.std()) if v.size > 1 else 0.0
    return out


def validate(qnet, net, spec, tasks: list[str], seeds: int = SEEDS, episodes: int = EPISODES,
             progress=None) -> dict:
    """{task: {"passed", "float_passed", "int8": metrics, "float": metrics, "delta": int8 - float,
    "input_saturation": share of int8 inputs at the ends of their range}} for ``tasks`` (baked in ``qnet`` in
    that order)."""
    from hypergnc.tasks import TASKS

    kind, thr = spec.action.kind, spec.action.threshold
    by_name = {t.name: t for t in spec.tasks}
    result = {}
    for k, task in enumerate(tasks):
        e = np.asarray(qnet.embeddings[k])
        dyn = net.modulate(e)
        saturated = [0, 0]

        def act_int8(obs, k=k, saturated=saturated):
            xq = qnet.quantize_input(obs)
            saturated[0] += int((np.abs(xq) >= qnet.input_limit).sum())
            saturated[1] += xq.size
            return qnet.act(k, obs, kind, thr)

        runs = {"int8": [], "float": []}
        for s in range(seeds):
            runs["float"].append(_fly(spec, task, e, lambda o, dyn=dyn: net.forward(o, dyn, kind, thr), episodes,
                                      10_000 + s))
            runs["int8"].append(_fly(spec, task, e, act_int8, episodes, 10_000 + s))
            if progress:
                progress(task, s)
        q, f = _summary(runs["int8"]), _summary(runs["float"])
        info = TASKS.get(task)
        entry = {"embedding": [float(x) for x in e], "seeds": seeds, "episodes": seeds * episodes,
                 "criteria": [list(c) for c in info.validation] if info else [],
                 "float_validated": by_name[task].validated if task in by_name else None,
                 "float_passed": bool(info.passes(f)) if info and info.validation else None,
                 "passed": bool(info.passes(q)) if info and info.validation else False,
                 "int8": q, "float": f,
                 "delta": {m: q[m] - f[m] for m in q if not m.endswith("_std") and math.isfinite(q[m] - f[m])},
                 "input_saturation": saturated[0] / max(1, saturated[1])}
        result[task] = entry
    return result


def format_table(result: dict, robot: str) -> str:
    """A markdown table of the closed-loop result: per task, each criterion's metric float -> int8."""
    lines = [f"| {robot}: task | criterion | float (baked embedding) | int8 | delta | float bundle validated | "
             "int8 validated |", "|---|---|---|---|---|---|---|"]
    for task, r in result.items():
        crit = ", ".join(f"{m} {'≤' if kind == 'max' else '≥'} {b:g}" for m, kind, b in r["criteria"]) or "-"
        metrics = [m for m, _, _ in r["criteria"]] or ["return"]
        side = {s: ", ".join(f"{r[s][m]:.4g}" for m in metrics) for s in ("float", "int8")}
        delta = ", ".join(f"{r['delta'][m]:+.3g}" for m in metrics)
        kept = r["passed"] and r["float_validated"]
        lines.append(f"| {task} | {crit} | {side['float']} | {side['int8']} | {delta} | "
                     f"{'yes' if r['float_validated'] else 'no'} | {'yes' if kept else 'no'} |")
    return "\n".join(lines)
