"""``hypergnc plot LOG.mcap --out DIR``: the PNGs a person looks at after a flight.

- ``trajectory.png``: the path coloured by mission phase, goals, obstacles, start and end (x-y for the platform;
  top, front and side views for Int-Ball2);
- ``errors.png``: distance to the current goal, attitude (or heading) error to the goal attitude where the phase's
  task has one, and speed over time, phases shaded, safe (all-off) cycles marked;
- ``thrusters.png``: every thruster's command over time (the project's one thruster colour map);
- ``timing.png``: state-to-command latency and the loop's lateness and work time, over time and as histograms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hypergnc.plots import attitude_error, draw_obstacles, draw_path, thruster_image, trajectory_axes
from hypergnc.rotation import quat_yaw
from hypergnc.runtime.flightlog import LogError, read_mcap
from hypergnc.tasks import TASKS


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

    dims = pos.shape[1] if len(pos) else 2
    atts = [s_["att"] for s_ in cyc_state if s_ is not None]

    # --- trajectory
    fig = plt.figure(figsize=(6.5, 6) if dims == 2 else (14, 5))
    views = trajectory_axes(fig, fig.add_gridspec(1, 1)[0, 0], dims)
    if len(pos):
        ph = phases[have[: len(phases)]] if len(phases) == len(cmd) else np.zeros(len(pos), dtype=int)
        for k in np.unique(ph):
            sel = ph == k
            first = int(np.flatnonzero(phases == k)[0]) if len(phases) else 0
            draw_path(views, pos[sel], ".", ms=2, color=colors(int(k) % 10),
                      label=f"phase {k + 1}: {tasks[first]}" if tasks else None)
        draw_path(views, pos[:1], "ko", ms=5, label="start")
        draw_path(views, pos[-1:], "ks", ms=5, label="end")
    goals = {tuple(np.round(m["goal"], 4)) for m in mission if m.get("goal")}
    for g in goals:
        draw_path(views, np.array([g]), "g*", ms=13)
    if goals:
        views[0][0].plot([], [], "g*", ms=10, label="goals")
    obstacles = {tuple(np.round(o, 4)) for m in mission for o in m.get("obstacles", [])}
    draw_obstacles(views, [(o[:-1], o[-1]) for o in obstacles], plt)
    fig.suptitle("trajectory (world frame)")
    views[0][0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    written.append(out / "trajectory.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    # --- errors per phase
    att_err = _attitude_errors(data.get("/hypergnc/goal", []), mission, cmd, have, atts, dims)
    panels = 3 if att_err is not None else 2
    fig, axs = plt.subplots(panels, 1, figsize=(9, 2.6 * panels + 0.4), sharex=True)
    ax1, ax2 = axs[0], axs[-1]
    if len(pos) and len(mission) == len(cmd):
        goal_of = [m.get("goal") for m, h in zip(mission, have) if h]
        err = [np.nan if g is None else float(np.linalg.norm(np.asarray(g) - p_)) for g, p_ in zip(goal_of, pos)]
        ax1.plot(t_cmd[have], err, lw=1.2)
        ax2.plot(t_cmd[have], np.linalg.norm(vel, axis=1), lw=1.2, color="tab:orange")
    if att_err is not None:
        axs[1].plot(t_cmd[have], att_err, lw=1.2, color="tab:green")
        axs[1].set_ylabel("attitude error [rad]" if dims == 3 else "heading error [rad]")
    safe = np.array([m["armed"] and m["safe"] is not None for m in cmd])
    starts = [0] + [i for i in range(1, len(phases)) if phases[i] != phases[i - 1]] if len(phases) else []
    for ax in axs:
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
        thruster_image(ax, commands, t_cmd[0], t_cmd[-1], fig)
    ax.set_xlabel("mission time [s]")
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


def _attitude_errors(goal_records, mission, cmd, have, atts, dims) -> np.ndarray | None:
    """Per flown cycle, the attitude (6-DOF) or heading (3-DOF) error to the goal attitude the cycle flew to; NaN
    where its task has none. None when no phase has an attitude goal (or the log keeps no goal poses)."""
    if not goal_records or len(mission) != len(cmd):
        return None
    goal_q = {}
    for g in goal_records:
        o = g["pose"]["orientation"]
        goal_q[g["log_time_s"]] = np.array([o["w"], o["x"], o["y"], o["z"]])
    errs, any_att = [], False
    flown = [(m, c) for m, c, h in zip(mission, cmd, have) if h]
    for (m, c), att in zip(flown, atts):
        q = goal_q.get(c["log_time_s"])
        info = TASKS.get(m["task"])
        if q is None or info is None or "goal_att" not in info.slots:
            errs.append(np.nan)
            continue
        any_att = True
        errs.append(attitude_error(att, q) if dims == 3 else attitude_error(att, [quat_yaw(q)]))
    return np.array(errs) if any_att else None
