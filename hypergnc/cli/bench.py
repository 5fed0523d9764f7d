"""``hypergnc bench``: speed and robustness figures, printed and optionally written as JSON; nothing here asserts a
goal. The measurements and their arithmetic live in ``hypergnc.bench`` and the modules they measure."""

from __future__ import annotations

import json

import click

from hypergnc.cli.options import (
    LINK_CHOICE,
    METHOD_CHOICE,
    bundle_arg,
    bundle_argument_and_model,
    default_bundle,
    device_option,
    json_option,
    model_option,
    robot_option,
    seed_option,
    write_json,
)


@click.group()
def bench() -> None:
    """Measure speed and print figures (optionally as JSON). Nothing here asserts a goal."""


@bench.command("sim")
@robot_option(help="Robot to simulate.")
@click.option("--num-envs", "num_envs", type=click.IntRange(min=1), multiple=True,
              help="Env count; repeat for several (default: 1024, 4096, 16384).")
@click.option("--steps", type=click.IntRange(min=1), default=100, show_default=True,
              help="Timed control steps per env count.")
@click.option("--substeps", type=click.IntRange(min=1), default=12, show_default=True,
              help="Physics substeps per 0.2 s control step.")
@device_option("torch device (cpu, cuda, cuda:1, ...).")
@click.option("--with-eager", "eager", is_flag=True, help="Also time the eager (not compiled) simulator.")
@json_option("the figures", writable=True)
def bench_sim(robot: str, num_envs: tuple[int, ...], steps: int, substeps: int, device: str, eager: bool,
              json_path: str | None) -> None:
    """Control steps per second of the batched simulator (all substeps included)."""
    from hypergnc.bench import bench_mujoco_reference
    from hypergnc.bench import bench_sim as run
    from hypergnc.progress import Progress

    results = []
    runs = [(n, compiled) for n in num_envs or (1024, 4096, 16384)
            for compiled in ((True, False) if eager else (True,))]
    # one unit per configuration; no ETA: the env counts differ too much for one to predict the next
    with Progress(len(runs), f"bench sim {robot}", every=None, eta=False) as shown:
        for k, (n, compiled) in enumerate(runs):
            shown.notice(f"[{k + 1}/{len(runs)}] num_envs={n}: "
                         + ("compiling, then " if compiled else "eager, ") + f"{steps} timed steps")
            r = run(robot, n, steps=steps, substeps=substeps, device=device, compile=compiled)
            results.append(r)
            shown.echo(
                f"{robot:18s} num_envs={n:6d} substeps={substeps:2d} {'compiled' if compiled else 'eager   '} "
                f"{r['control_steps_per_s']:>12,.0f} control steps/s  ({r['device']})"
            )
            shown.update(k + 1)
    ref = bench_mujoco_reference(robot)
    if ref is not None:
        click.echo(f"MuJoCo reference: one env, {ref:,.0f} mj_step/s ({ref / substeps:,.0f} control steps/s)")
    write_json(json_path, results[0] if len(results) == 1 else results)


@bench.command("env")
@robot_option(help="Robot to simulate.")
@click.option("--num-envs", "num_envs", type=click.IntRange(min=4), default=4096, show_default=True,
              help="Total envs, split evenly over the four training tasks.")
@click.option("--steps", type=click.IntRange(min=1), default=100, show_default=True, help="Timed env steps.")
@device_option("torch device.")
@click.option("--no-compile", "eager", is_flag=True, help="Use the eager (not compiled) simulator.")
@json_option("the figures", writable=True)
def bench_env_cmd(robot: str, num_envs: int, steps: int, device: str, eager: bool, json_path: str | None) -> None:
    """Full multitask env steps per second: simulator, tasks, observations and resets."""
    from hypergnc.bench import bench_env
    from hypergnc.progress import Progress

    with Progress(1, f"bench env {robot}", every=None, eta=False) as shown:
        shown.notice(("eager" if eager else "compiling") + f", then {steps} timed env steps")
        r = bench_env(robot, num_envs // 4, steps=steps, device=device, compile=not eager)
        shown.update(1)
    click.echo(f"{robot}: {r['num_envs']} envs ({', '.join(r['tasks'])}): {r['env_steps_per_s']:,.0f} env steps/s "
               f"({r['step_ms']:.2f} ms per step, {r['device']})")
    write_json(json_path, r)


@bench.command("train")
@robot_option()
@click.option("--method", "methods", multiple=True, type=METHOD_CHOICE,
              help="Methods to time in one run (default: hypergnc and mtrl, and their ratio).")
@click.option("--num-envs", type=click.IntRange(min=4), default=4096, show_default=True)
@click.option("--iterations", type=click.IntRange(min=1), default=5, show_default=True,
              help="Timed iterations (three more run first as warm-up: compilation).")
@click.option("--precision", "precisions", multiple=True, type=click.Choice(["fp32", "bf16", "auto"]),
              help="Training precision(s) to time (repeatable; default: auto, i.e. bf16 where the hardware has "
                   "native bf16 matrix units).")
@click.option("--reference/--no-reference", default=True, show_default=True,
              help="Also time the bare fp32 PPO reference (plain MLPs written directly in torch, same env and "
                   "sizes) and report each method against it.")
@click.option("--profile", is_flag=True,
              help="Instead of timing methods, break one iteration of the first method down: simulator, env, "
                   "actor, critic, generators, distribution, optimizer.")
@click.option("--embedding-sampling", type=click.Choice(["step", "episode"]), default="step", show_default=True)
@click.option("--no-compile", is_flag=True, help="Eager simulator and models.")
@device_option()
@json_option("the figures")
def bench_train_cmd(robot, methods, num_envs, iterations, precisions, reference, profile, embedding_sampling,
                    no_compile, device, json_path):
    """Env steps/s of whole PPO iterations (rollout + update), split into rollout and update seconds."""
    from hypergnc.bench import PAPER_COST_VS_MTRL, bench_bare_ppo, bench_train, profile_train, relative_costs

    methods = methods or ("hypergnc", "mtrl")
    precisions = precisions or ("auto",)
    if profile:
        payload = []
        for precision in precisions:
            p = profile_train(robot, methods[0], num_envs, not no_compile, precision, device)
            click.echo(f"{p['method']} on {robot}, {p['num_envs']} envs, {p['precision']}, "
                       f"{'compiled' if p['compiled'] else 'eager'}: iteration {p['iteration_s']:.2f} s  "
                       f"(CPU: {p['cpu']} [{p['cpu_family']}], {p['torch_threads']} threads)")
            for part, key in (("rollout", "rollout_s"), ("update", "update_s")):
                click.echo(f"  {part:52s} {p[key]:6.2f} s  ({100 * p[key] / p['iteration_s']:4.1f} %)")
                for name, sec in p[part].items():
                    click.echo(f"    {name:50s} {sec:6.2f} s  ({100 * sec / p['iteration_s']:4.1f} %)")
            payload.append(p)
        write_json(json_path, payload[0] if len(payload) == 1 else payload)
        return
    results = []
    from hypergnc.bench import cpu_info

    cpu = cpu_info()
    click.echo(f"CPU: {cpu['cpu']}  [{cpu['cpu_family']}: {' '.join(cpu['cpu_flags']) or 'no AVX2'}]  "
               f"{cpu['torch_threads']} torch threads")
    from hypergnc.bench import WARMUP_ITERATIONS
    from hypergnc.progress import Progress

    runs = [(m, p) for p in precisions for m in methods] + ([("bare_ppo_fp32", "fp32")] if reference else [])
    for k, (method, precision) in enumerate(runs):
        # per run: its iterations, the warm-up ones (compilation) apart, so the ETA is the timed iterations'
        with Progress(iterations + WARMUP_ITERATIONS, f"bench train [{k + 1}/{len(runs)}] {method} {precision}",
                      warmup=WARMUP_ITERATIONS) as shown:
            shown.notice(f"{WARMUP_ITERATIONS} warm-up iterations{'' if no_compile else ' (compiling)'}, "
                         f"then {iterations} timed")

            def step(done, steps_per_s, shown=shown):
                shown.update(done, f"{steps_per_s:,.0f} env steps/s" if steps_per_s else "")

            if method == "bare_ppo_fp32":
                results.append(bench_bare_ppo(robot, num_envs, iterations, not no_compile, device, progress=step))
            else:
                results += bench_train(robot, (method,), num_envs, iterations, not no_compile, embedding_sampling,
                                       device, precision, progress=step)
    ref = results[-1] if reference else None
    cost_vs_mtrl = relative_costs(results, ref)
    for r in results:
        against = f"  {r['vs_reference']:.2f}x the bare reference" if ref is not None and r is not ref else ""
        click.echo(f"{r['method']:14s} {r['precision']:5s} {r['env_steps_per_s']:>9,.0f} env steps/s  "
                   f"rollout {r['rollout_s']:.2f} s  update {r['update_s']:.2f} s  ({r['parameters']:,} parameters, "
                   f"{r['num_envs']} envs){against}")
    for precision, ratio in cost_vs_mtrl.items():
        click.echo(f"{precision}: hypergnc costs {ratio:.2f}x mtrl (paper: 423/291 min = {PAPER_COST_VS_MTRL:.2f}x)")
    write_json(json_path, results[0] if len(results) == 1 else results)


@bench.command("runtime")
@bundle_argument_and_model
@click.option("--calls", type=click.IntRange(min=100), default=20000, show_default=True)
@click.option("--no-torch", is_flag=True, help="Skip the torch eager hypernet forward.")
@json_option("the figures")
def bench_runtime_cmd(bundle, model, calls, no_torch, json_path) -> None:
    """Latency of act() per engine and of set_embedding(), a torch eager forward, bundle size, runtime RSS."""
    from hypergnc.bench import bench_runtime
    from hypergnc.bundle import bundle_dir

    bundle = str(bundle_dir(bundle_arg(bundle, model)))
    r = bench_runtime(bundle, calls, torch_eager=not no_torch)
    for engine in r["engines"]:
        click.echo(f"act {engine:12s} p50 {r['act_p50_us'][engine]:7.2f} us  p99 {r['act_p99_us'][engine]:7.2f} us  "
                   f"max {r['act_max_us'][engine]:8.1f} us")
    click.echo(f"set_embedding   p50 {r['set_embedding_p50_us']:7.1f} us  p99 {r['set_embedding_p99_us']:7.1f} us")
    if r.get("torch_eager_p50_us") is not None:
        click.echo(f"torch eager hypernet forward p50 {r['torch_eager_p50_us']:.1f} us")
    click.echo(f"bundle {r['bundle_bytes'] / 1024:.0f} KiB; numpy runtime process RSS {r['rss_mb']:.1f} MB")
    write_json(json_path, r)


@bench.command("fuzz")
@click.option("--cases", type=click.IntRange(min=1), default=10000, show_default=True,
              help="Cases per interface.")
@click.option("--interface", "interfaces", multiple=True,
              type=click.Choice(("mavlink", "can", "board", "bundle", "flood", "junkflood", "authflood", "hijack")),
              help="Only these (repeat); default: all.")
@click.option("--tries", type=click.IntRange(min=1), default=100, show_default=True,
              help="flood / authflood: operator DISARMs tried under the flood.")
@click.option("--flood-rate", type=click.FloatRange(min=1), default=100_000, show_default=True,
              help="flood: empty UDP datagrams per second.")
@seed_option
@json_option("the counts")
def bench_fuzz(cases, interfaces, tries, flood_rate, seed, json_path) -> None:
    """Structured fuzzing of the flight interfaces with a shadow-model oracle: valid traffic mixed with its
    mutations (forged signatures, replays, fragments, foreign targets, bad states, extended ids, tampered bundles).
    Prints crashes and violations (a non-zero thruster command the daemon should not have sent); exits 1 on any.
    Attack scenarios over the running loop: flood (a signed DISARM under an empty-datagram flood), junkflood (the
    same under 1,500 random 8 KB datagrams/s, 12 MB/s), authflood (an
    authenticated CAN DISARM under a 10 % bus-load authenticator flood; a violation: not acted on within one control
    period) and hijack (unsigned HEARTBEATs from a stranger on udpin; a violation: anything reaching it)."""
    import time
    from pathlib import Path

    from hypergnc.hil import fuzz
    from hypergnc.progress import Progress
    from hypergnc.runtime import Policy

    policy = Policy.load(fuzz.DEFAULT_BUNDLE)
    # name: (its cases or tries, its run given a progress(done) callback)
    runs = {"mavlink": (cases, lambda p: fuzz.fuzz_mavlink(cases, policy, seed, progress=p)),
            "can": (cases, lambda p: fuzz.fuzz_can(cases, policy, seed, progress=p)),
            "board": (cases, lambda p: fuzz.fuzz_board(cases, seed, progress=p)),
            "bundle": (cases, lambda p: fuzz.fuzz_bundle(cases, seed=seed, progress=p)),
            "flood": (tries, lambda p: fuzz.fuzz_flood(tries, policy, seed, flood_rate, progress=p)),
            "junkflood": (tries, lambda p: fuzz.fuzz_flood(tries, policy, seed, 1500.0, 8000, progress=p)),
            "authflood": (tries, lambda p: fuzz.fuzz_authflood(tries, policy, seed, progress=p)),
            "hijack": (1, lambda p: fuzz.fuzz_hijack(3.0, policy, seed))}  # one 3 s attack
    out, bad = {}, 0
    for name in interfaces or runs:
        total, run = runs[name]
        t0 = time.perf_counter()
        with Progress(total, f"fuzz {name}", every=None, every_s=30.0) as progress:
            r = run(progress.update)
            progress.update(total)
            r["seconds"] = round(time.perf_counter() - t0, 2)
            out[name] = r
            bad += r.get("crashes", 0) + r.get("violations", 0)
            shown = {k: v for k, v in r.items()
                     if k not in ("daemon_counters", "crash_examples", "violation_examples")}
            progress.echo(f"{name:8s} " + "  ".join(f"{k} {v}" for k, v in shown.items()))
            for ex in r.get("crash_examples", [])[:5] + r.get("violation_examples", [])[:5]:
                progress.echo(f"         {ex}")
    if json_path:
        Path(json_path).write_text(json.dumps(out, indent=2))
    if bad:
        raise SystemExit(1)


@bench.command("link")
@click.option("--link", type=LINK_CHOICE, default="mavlink", show_default=True)
@model_option("Bundle (default: shipped platform).")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=1, max=100), default=50.0, show_default=True)
@click.option("--state-rate", "state_hz", type=click.FloatRange(min=1, max=1000), default=100.0, show_default=True)
@click.option("--seconds", type=click.FloatRange(min=1), default=60.0, show_default=True)
@json_option("the figures")
def bench_link(link, bundle, rate_hz, state_hz, seconds, json_path) -> None:
    """State-to-command latency and loop lateness of the daemon over a real link at RATE Hz, fed by a light state
    pump at STATE-RATE Hz (no physics in the process: the figures are the daemon's and the link's). Real time."""
    from hypergnc.hil.harness import run_link_bench

    out = run_link_bench(default_bundle(bundle), link, rate_hz, seconds, state_hz, echo=click.echo)
    for key in ("latency_us", "state_wait_us", "link_roundtrip_us", "loop_lateness_us", "loop_work_us"):
        d = out[key]
        if d and d.get("p50") is not None:
            click.echo(f"{key:18s} p50 {d['p50']:9.0f}  p99 {d['p99']:9.0f}  max {d['max']:9.0f}")
    c = out["counters"]
    click.echo(f"cycles {c.get('cycles', 0)}, overruns {c.get('overruns', 0)}, slips {c.get('cycle_slips', 0)}, "
               f"safe cycles {c.get('safe_cycles', 0)}")
    write_json(json_path, out)
