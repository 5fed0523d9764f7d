"""What every plot of the project draws the same way: trajectory views, thruster commands, attitude error.

- **Trajectories**: a 3-DOF robot (the platform) in its x-y plane; a 6-DOF robot (Int-Ball2) in three views (top
  x-y, front x-z, side y-z), so a height goal or a climb is visible, all at one scale.
- **Thruster commands**: one colour map everywhere (``THRUSTER_CMAP``: 0 off, 1 full or open) with its colour bar.
- **Attitude error**: the rotation angle between the attitude and the goal (6-DOF: 2 acos|q·g|; 3-DOF: the wrapped
  heading difference), in radians, as the evaluation metrics measure it.

Used by ``hypergnc plot`` (flight logs), ``twin run --plot`` and ``eval --plot``; matplotlib is imported by the
callers (``matplotlib.use("Agg")`` first).
"""

from __future__ import annotations

import math

import numpy as np

THRUSTER_CMAP = "viridis"
VIEWS_6DOF = ((0, 1, "top (x-y)"), (0, 2, "front (x-z)"), (1, 2, "side (y-z)"))
AXIS = "xyz"


def views_for(dims: int) -> tuple[tuple[int, int, str], ...]:
    return VIEWS_6DOF if dims == 3 else ((0, 1, "x-y"),)


def trajectory_axes(fig, spec, dims: int) -> list:
    """The trajectory axes of a robot with ``dims`` position components in the gridspec cell ``spec``: one for a
    planar robot, three side by side for a 6-DOF one. Returns [(ax, i, j), ...] (the plotted coordinates)."""
    views = views_for(dims)
    sub = spec.subgridspec(1, len(views), wspace=0.35)
    out = []
    for k, (i, j, name) in enumerate(views):
        ax = fig.add_subplot(sub[0, k])
        ax.set_xlabel(f"{AXIS[i]} [m]")
        ax.set_ylabel(f"{AXIS[j]} [m]")
        if len(views) > 1:
            ax.set_title(name, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.25)
        out.append((ax, i, j))
    return out


def draw_path(views, pos: np.ndarray, *args, **kwargs) -> None:
    """``pos`` (T, dims) in every view; the label only once."""
    for n, (ax, i, j) in enumerate(views):
        ax.plot(pos[:, i], pos[:, j], *args, **(kwargs if n == 0 else {k: v for k, v in kwargs.items()
                                                                      if k != "label"}))


def draw_obstacles(views, obstacles, plt, color=None) -> None:
    """``obstacles``: [(centre, radius), ...]: a disc of the radius in every view (a sphere's silhouette), red
    edged; filled with ``color`` (an episode's) where several episodes share the axes."""
    for centre, radius in obstacles or []:
        c = np.asarray(centre, dtype=float)
        for ax, i, j in views:
            if max(i, j) < len(c):
                ax.add_patch(plt.Circle((c[i], c[j]), float(radius), facecolor=color or "r", edgecolor="r",
                                        alpha=0.3 if color is None else 0.35))


def thruster_image(ax, commands: np.ndarray, t0: float, t1: float, fig=None, colorbar: bool = True):
    """Thruster commands (T, thrusters) as a heat map over time [t0, t1], thruster 0 at the top."""
    commands = np.atleast_2d(np.asarray(commands, dtype=float))
    im = ax.imshow(commands.T, aspect="auto", interpolation="nearest", cmap=THRUSTER_CMAP, vmin=0, vmax=1,
                   extent=(t0, t1 if t1 > t0 else t0 + 1.0, commands.shape[1] - 0.5, -0.5))
    ax.set_ylabel("thruster")
    if commands.shape[1] <= 16:
        ax.set_yticks(range(commands.shape[1]))
        ax.tick_params(axis="y", labelsize=7)
    if colorbar and fig is not None:
        fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01, label="command")
    return im


def attitude_error(att, goal_att) -> float:
    """Angle [rad] between an attitude and its goal: quaternions (w, x, y, z) or headings [rad]."""
    a, g = np.atleast_1d(np.asarray(att, dtype=float)), np.atleast_1d(np.asarray(goal_att, dtype=float))
    if a.size == 4 and g.size == 4:
        dot = abs(float(a @ g)) / max(float(np.linalg.norm(a) * np.linalg.norm(g)), 1e-12)
        return 2.0 * math.acos(min(1.0, dot))
    d = float(a[0] - g[0])
    return abs(math.atan2(math.sin(d), math.cos(d)))

