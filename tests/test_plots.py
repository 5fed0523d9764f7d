"""The plots a person reads: Int-Ball2 in three views, the attitude error it flies to, one thruster colour map, every
twin episode (hypergnc/plots.py, hypergnc/logplot.py, twin runner's plot)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import require

from hypergnc.plots import THRUSTER_CMAP, attitude_error


@pytest.fixture
def figures(monkeypatch):
    """Every matplotlib figure the code under test saves, kept instead of rendered (rendering is what costs;
    tests/runtime/test_flightlog.py and the HIL test write the PNGs themselves)."""
    require("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    saved = []

    def keep(self, *a, **kw):
        saved.append(self)

    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def _quat(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def test_attitude_error_is_the_rotation_angle_and_the_wrapped_heading():
    assert attitude_error(_quat([0, 0, 1], 0.0), _quat([0, 0, 1], math.pi / 2)) == pytest.approx(math.pi / 2)
    assert attitude_error(_quat([1, 1, 0], 0.3), -_quat([1, 1, 0], 0.3)) == pytest.approx(0.0, abs=1e-7)  # q ~ -q
    assert attitude_error(_quat([0, 1, 0], 2.5), _quat([0, 1, 0], -2.5)) == pytest.approx(2 * math.pi - 5.0)
    assert attitude_error([3.1], [-3.1]) == pytest.approx(2 * math.pi - 6.2)
    assert attitude_error(0.2, 0.5) == pytest.approx(0.3)


def _labels(ax):
    return ax.get_xlabel(), ax.get_ylabel()


def test_an_int_ball2_flight_log_is_drawn_in_three_views_with_its_attitude_error(tmp_path, figures):
    from hypergnc.logplot import plot_log
    from hypergnc.runtime.flightlog import McapLog
    from hypergnc.runtime.observation import RobotState

    goal_q = _quat([0, 1, 0], 0.6)
    log = McapLog(tmp_path / "six.mcap", dims=3)
    angles = np.linspace(0.0, 0.6, 20)
    for k, a in enumerate(angles):
        pos = np.array([0.02 * k, 0.01 * k, -0.015 * k])  # a climb: visible only in the side views
        st = RobotState(pos, _quat([0, 1, 0], a), np.array([0.1, 0.05, -0.075]), np.zeros(3))
        log.cycle({"t_monotonic": 10.0 + 0.2 * k, "mission_time_s": 0.2 * k, "phase": 0, "task": "docking",
                   "armed": True, "safe": None, "latency_us": 500.0, "command": np.full(8, k / 19),
                   "state": st, "embedding": [1, 1, 0, 1, 0], "goal": [0.4, 0.2, -0.3], "goal_att": goal_q,
                   "obstacles": []})
    log.close()
    plot_log(log.path, tmp_path / "plots")
    trajectory, errors, thrusters, _ = figures
    views = [ax for ax in trajectory.axes if ax.lines]
    assert [_labels(ax) for ax in views] == [("x [m]", "y [m]"), ("x [m]", "z [m]"), ("y [m]", "z [m]")]
    z_path = views[1].lines[0].get_ydata()
    assert np.allclose(z_path, -0.015 * np.arange(20))  # the climb, drawn as flown
    panel = next(ax for ax in errors.axes if ax.get_ylabel() == "attitude error [rad]")
    assert np.allclose(panel.lines[0].get_ydata(), 0.6 - angles, atol=1e-6)  # rotation angle to the goal
    (image,) = thrusters.axes[0].images
    assert image.get_cmap().name == THRUSTER_CMAP


def test_a_platform_log_without_goal_poses_has_no_attitude_panel(tmp_path, figures):
    from pathlib import Path

    from hypergnc.logplot import plot_log

    old = Path(__file__).parent / "runtime" / "data" / "flight_json_v1.mcap"  # JSON log of earlier versions
    plot_log(old, tmp_path / "old")
    trajectory, errors, *_ = figures
    assert [_labels(ax) for ax in trajectory.axes] == [("x [m]", "y [m]")]
    assert [ax.get_ylabel() for ax in errors.axes] == ["distance to goal [m]", "speed [m/s]"]


def test_twin_plot_draws_every_episode_and_its_thrusters(tmp_path, figures):
    from hypergnc.twin.runner import plot_trajectory

    t, n = 30, 3
    pos = np.zeros((t, n, 3))
    pos[:, :, 2] = np.linspace(0, 1, t)[:, None] * np.arange(1, n + 1)
    pos[20:, 1] = np.nan  # episode 2 ended early
    acts = np.random.default_rng(0).random((t, n, 8))
    acts[20:, 1] = np.nan
    traj = {"pos": pos, "actions": acts, "goal": np.ones((n, 3)), "obstacles": [[(np.zeros(3), 0.2)], [], []]}
    plot_trajectory(traj, "docking", tmp_path / "t.png", 0.2)
    (fig,) = figures
    views = [ax for ax in fig.axes if ax.get_xlabel().endswith("[m]")]
    assert len(views) == 3
    paths = [ln for ln in views[1].lines if len(ln.get_xdata()) > 1]
    assert len(paths) == n and len(paths[1].get_xdata()) == 20  # every episode, each to its own end
    strips = [ax for ax in fig.axes if ax.images]
    assert len(strips) == n and all(ax.images[0].get_cmap().name == THRUSTER_CMAP for ax in strips)
    assert strips[1].images[0].get_array().shape == (8, 20)
    assert len(views[0].patches) == 1  # episode 1's obstacle
