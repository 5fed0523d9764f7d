"""``hypergnc plot LOG.mcap --out DIR``: the PNGs a person looks at after a flight.

- ``trajectory.png``: the path (x-y, coloured by mission phase), goals, obstacles, start and end;
- ``errors.png``: distance to the current goal and speed over time, phases shaded, safe (all-off) cycles marked;
- ``thrusters.png``: every thruster's command over time;
- ``timing.png``: state-to-command latency and the loop's lateness and work time, over time and as histograms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hypergnc.runtime.flightlog import LogError, read_mcap


def plot_log(log: str | Path, out: str | Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read_mcap(log)
    state, cmd, mission, timing = (data["/hypergnc/state"], data["/hypergnc/command"], data["/hypergnc/mission"],
                                   data["/hypergnc/timing"])
    if not cmd:
        raise LogError(f"{log}: no command records (is it a hypergnc flight log?)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    # one cycle = a command and a mission record with the same log time, and the state it flew (if any)
    by_time = {m["log_time_s"]: m for m in state}
    mission = mission[: len(cmd)]
    t_cmd = np.array([m["t_s"] for m in cmd])
    phases = np.array([m["phase"] for m in mission], dtype=int)
    tasks = [m["task"] for m in mission]
    cyc_state = [by_time.get(m["log_time_s"]) for m in cmd]
    have = np.array([s_ is not None for s_ in cyc_state])
    pos = np.array([s_["pos"] for s_ in cyc_state if s_ is not None])
    vel = np.array([s_["lin_vel_w"] for s_ in cyc_state if s_ is not None])
    colors = plt.get_cmap("tab10")

    # --- trajectory
    fig, ax = plt.subplots(figsize=(6.5, 6))
    if len(pos):
        ph = phases[have[: len(phases)]] if len(phases) == len(cmd) else np.zeros(len(pos), dtype=int)
        for k in np.unique(ph):
            sel = ph == k
            first = int(np.flatnonzero(phases == k)[0]) if len(phases) else 0
            ax.plot(pos[sel, 0], pos[sel, 1], ".", ms=2, color=colors(int(k) % 10),
                    label=f"phase {k + 1}: {tasks[first]}" if tasks else None)
        ax.plot(pos[0, 0], pos[0, 1], "ko", ms=5, label="start")
        ax.plot(pos[-1, 0], pos[-1, 1], "ks", ms=5, label="end")
    goals = {tuple(np.round(m["goal"], 4)) for m in mission if m.get("goal")}
    for g in goals:
        ax.plot(g[0], g[1], "g*", ms=13)
    if goals:
        ax.plot([], [], "g*", ms=10, label="goals")
    obstacles = {tuple(np.round(o, 4)) for m in mission for o in m.get("obstacles", [])}
    for o in obstacles:
        ax.add_patch(plt.Circle((o[0], o[1]), o[-1], color="r", alpha=0.35))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("trajectory (world frame)")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    written.append(out / "trajectory.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    # --- errors per phase
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    if len(pos) and len(mission) == len(cmd):
        goal_of = [m.get("goal") for m, h in zip(mission, have) if h]
        err = [np.nan if g is None else float(np.linalg.norm(np.asarray(g) - p_)) for g, p_ in zip(goal_of, pos)]
        ax1.plot(t_cmd[have], err, lw=1.2)
        ax2.plot(t_cmd[have], np.linalg.norm(vel, axis=1), lw=1.2, color="tab:orange")
    safe = np.array([m["armed"] and m["safe"] is not None for m in cmd])
    starts = [0] + [i for i in range(1, len(phases)) if phases[i] != phases[i - 1]] if len(phases) else []
    for ax in (ax1, ax2):
        for n, i in enumerate(starts):
            end = t_cmd[starts[n + 1]] if n + 1 < len(starts) else t_cmd[-1]
            ax.axvspan(t_cmd[i], end, color=colors(int(phases[i]) % 10), alpha=0.08)
            if ax is ax1:
                ax.text(t_cmd[i], 1.0, f" {tasks[i]}", transform=ax.get_xaxis_transform(), fontsize=7, va="top")
        if safe.any():
            ax.plot(t_cmd[safe], np.zeros(int(safe.sum())), "r|", ms=8, label="safe (all off)")
    ax1.set_ylabel("distance to goal [m]")
    ax2.set_ylabel("speed [m/s]")
    ax2.set_xlabel("mission time [s]")
    if safe.any():
        ax1.legend(fontsize=7)
    fig.tight_layout()
    written.append(out / "errors.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    # --- thrusters
    commands = np.array([m["command"] for m in cmd if m["command"]])
    fig, ax = plt.subplots(figsize=(9, 3))
    if len(commands):
        ax.imshow(commands.T, aspect="auto", interpolation="nearest", cmap="viridis", vmin=0, vmax=1,
                  extent=(t_cmd[0], t_cmd[-1], commands.shape[1] - 0.5, -0.5))
    ax.set_xlabel("mission time [s]")
    ax.set_ylabel("thruster")
    ax.set_title("thruster commands (0 off, 1 full / open)")
    fig.tight_layout()
    written.append(out / "thrusters.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    # --- timing
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
    lat = np.array([m["latency_us"] for m in cmd if m.get("latency_us") is not None], dtype=float)
    lat_t = np.array([m["t_s"] for m in cmd if m.get("latency_us") is not None])
    late = np.array([m["lateness_us"] for m in timing if m.get("lateness_us") is not None], dtype=float)
    work = np.array([m["work_us"] for m in timing if m.get("work_us") is not None], dtype=float)
    tt = np.array([m["t_s"] for m in timing])
    if len(lat):
        axes[0].plot(lat_t, lat, ".", ms=2, label="state to command latency")
    if len(late):
        axes[0].plot(tt[: len(late)], late, ".", ms=2, label="loop lateness")
        axes[0].plot(tt[: len(work)], work, ".", ms=2, label="loop work")
    axes[0].set_xlabel("mission time [s]")
    axes[0].set_ylabel("[us]")
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=7)
    positive = [v[v > 0] for v in (lat, late, work) if len(v[v > 0])]
    if positive:
        lo, hi = min(v.min() for v in positive), max(v.max() for v in positive)
        bins = np.logspace(np.log10(lo), np.log10(hi * 1.01), 60)
        for values, label in ((lat, "latency"), (late, "lateness"), (work, "work")):
            if len(values[values > 0]):
                axes[1].hist(values[values > 0], bins=bins, histtype="step",
                             label=f"{label}: p50 {np.median(values):.0f}, p99 {np.percentile(values, 99):.0f} us")
        axes[1].set_xscale("log")
    axes[1].set_xlabel("[us]")
    axes[1].set_ylabel("cycles")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    written.append(out / "timing.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written
