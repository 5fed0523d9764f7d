"""Track Velocities (TrackVelocities3D): follow a body-frame velocity command [paper reward table (b)].

Reward r = Σ over the 6 axes (3 for the platform) 0.2·exp(−|e_k|/1), e_k the target minus the current body-frame
linear or angular velocity. Never terminates.

The command follows the authors' task settings (``rans/tasks_cfg/track_velocities_6DoF_cfg.py`` and
``track_velocities_cfg.py``, ``rans/tasks/track_velocities*.py`` ``set_goals``): each axis its own target U(0, max)
with a random sign ("a random sign is added"), 1 m/s and 0.4 rad/s per axis on Int-Ball2, 0.45 m/s and 0.45 rad/s on
the platform; constant over the episode — their configs name a 60-80-step resampling and a resample after 50 steps in
tolerance, but their ``update_goals`` runs only at reset and neither field is read by any task. Start: Int-Ball2
|v| U(0, 2) m/s along a random direction and each angular axis ±U(0, 1.5) rad/s, identity attitude; the platform
starts at rest [ref ``set_initial_conditions``, the 3-DOF cfg's spawn maxima 0]. ``target_sampling = "vector"`` gives
earlier versions' draw (|v| ≤ max along a random direction: per-axis targets about half as large).

Metrics, as the authors compute them: e_v and e_w, the mean absolute error per axis (mean over axes and over the
trajectory) [ref]; e_v_norm and e_w_norm, the trajectory mean of the error vector's norm.
"""

from __future__ import annotations

from dataclasses import dataclass

from hypergnc._lazy import torch
from hypergnc.errors import ConfigError
from hypergnc.tasks.base import Task, TaskContext
from hypergnc.tasks.info import HIGH, MEAN, TaskInfo

# The authors' settings per robot (None in the config: these) [ref, see the module docstring].
AUTHORS = {6: dict(target_lin_vel=1.0, target_ang_vel=0.4, init_lin_vel=2.0, init_ang_vel=1.5, identity_start=True),
           3: dict(target_lin_vel=0.45, target_ang_vel=0.45, init_lin_vel=0.0, init_ang_vel=0.0, identity_start=True)}


@dataclass
class TrackVelocitiesCfg:
    axis_weight: float = 0.2  # β per axis
    axis_scale: float = 1.0  # λ per axis
    target_sampling: str = "per_axis"
    """'per_axis': each axis U(0, max) with a random sign [ref]; 'vector': |v| U(0, max) along a random direction."""
    target_lin_vel: float | None = None  # [m/s] max target per linear axis (None: the authors', 1.0 / 0.45)
    target_ang_vel: float | None = None  # [rad/s] max target per angular axis (None: 0.4 / 0.45)
    init_lin_vel: float | None = None  # [m/s] max |initial linear velocity| (None: 2.0 / 0, at rest)
    init_ang_vel: float | None = None  # [rad/s] max initial angular velocity per axis (None: 1.5 / 0)
    identity_start: bool | None = None
    """Start at the identity attitude (None: the authors', yes); False: a random attitude."""


INFO = TaskInfo(
    name="track_velocities",
    summary="follow a body-frame velocity command",
    trained=True,
    embedding={"vel": HIGH},
    slots=("vel", "vel_error", "prev_actions"),
    metrics={"e_v": MEAN, "e_w": MEAN, "e_v_norm": MEAN, "e_w_norm": MEAN},
    # evaluation always draws the authors' commands and starts, whatever a spec of an older policy says
    protocol_params=("target_sampling", "target_lin_vel", "target_ang_vel", "init_lin_vel", "init_ang_vel",
                     "identity_start"),
    table=("e_v", "e_w"),
    paper={"e_v": 0.086, "e_w": 0.157},
    validation=(("e_v", "max", 0.15), ("e_w", "max", 0.20)),
    example_phase={3: {"task": "track_velocities", "target_lin_vel_b": [0.2, 0.0], "target_ang_vel_b": [0.0],
                       "duration_s": 10},
                   6: {"task": "track_velocities", "target_lin_vel_b": [0.1, 0.0, 0.0],
                       "target_ang_vel_b": [0.0, 0.0, 0.0], "duration_s": 10}},
)


@INFO.implemented_by(TrackVelocitiesCfg)
class TrackVelocities(Task):
    def __init__(self, cfg: TrackVelocitiesCfg, ctx: TaskContext) -> None:
        super().__init__(cfg, ctx)
        if cfg.target_sampling not in ("per_axis", "vector"):
            raise ConfigError(f"track_velocities.target_sampling must be 'per_axis' or 'vector', "
                              f"got {cfg.target_sampling!r}")
        g = self.geo
        authors = AUTHORS[g.dof]
        self.settings = {k: authors[k] if getattr(cfg, k) is None else getattr(cfg, k) for k in authors}
        self.target_lin_b = self.zeros(g.dim)
        self.target_ang_b = self.zeros(g.ang_dim)

    def _targets(self, k: int, high: float, dim: int) -> torch.Tensor:
        g = self.geo
        if self.cfg.target_sampling == "vector":
            return g.random_vector(k, 0.0, high, dim=dim)
        magnitude = g.uniform(k, dim, low=0.0, high=high)
        sign = torch.where(g.uniform(k, dim) < 0.5, -1.0, 1.0)
        return magnitude * sign

    def reset(self, ids: torch.Tensor) -> None:
        g, k, s = self.geo, ids.numel(), self.settings
        self.target_lin_b[ids] = self._targets(k, s["target_lin_vel"], g.dim)
        self.target_ang_b[ids] = self._targets(k, s["target_ang_vel"], g.ang_dim)
        self.write_state(
            ids, pos_w=self.zeros_k(k, g.dim),
            att=g.identity_attitude(k) if s["identity_start"] else g.random_attitude(k),
            lin_vel_w=g.random_vector(k, 0.0, s["init_lin_vel"]),
            ang_vel_b=self._targets(k, s["init_ang_vel"], g.ang_dim),  # per axis ±U(0, max) [ref]
        )

    def errors(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.target_lin_b - self.lin_vel_b, self.target_ang_b - self.ang_vel_b

    def step(self):
        cfg = self.cfg
        lin_err, ang_err = self.errors()
        lin = (cfg.axis_weight * torch.exp(-lin_err.abs() / cfg.axis_scale)).sum(-1)
        ang = (cfg.axis_weight * torch.exp(-ang_err.abs() / cfg.axis_scale)).sum(-1)
        lin, ang = self.w("vel") * lin, self.w("vel") * ang
        terms = {"lin": lin, "ang": ang}
        return lin + ang, torch.zeros_like(lin, dtype=torch.bool), terms

    def observe(self, obs: torch.Tensor) -> None:
        lin_err, ang_err = self.errors()
        self.put(obs, "vel_error", torch.cat((lin_err, ang_err), dim=-1))

    def metric_values(self) -> dict[str, torch.Tensor]:
        lin_err, ang_err = self.errors()
        return {"e_v": lin_err.abs().mean(-1), "e_w": ang_err.abs().mean(-1),
                "e_v_norm": torch.linalg.vector_norm(lin_err, dim=-1),
                "e_w_norm": torch.linalg.vector_norm(ang_err, dim=-1)}
