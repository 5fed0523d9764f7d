"""Track Velocities (TrackVelocities3D): follow a body-frame velocity command [paper reward table (b)].

Reward r = Σ over the 6 axes (3 for the platform) 0.2·exp(−|e_k|/1), e_k the target minus the current body-frame
linear or angular velocity. The command is constant over an episode, as in the reference code; target |v| ≤ 1 m/s and
|ω| ≤ 0.4 rad/s; initial |v| U(0, 2) m/s and |ω| U(0, 1.5) rad/s [paper appendix]. Never terminates. Metrics, as the
authors compute them: e_v and e_w, the mean absolute error per axis (mean over axes and over the trajectory) [ref];
e_v_norm and e_w_norm, the trajectory mean of the error vector's norm (what earlier versions reported as e_v/e_w).
"""

from __future__ import annotations

from dataclasses import dataclass

from hypergnc._lazy import torch
from hypergnc.tasks.base import Task, TaskContext
from hypergnc.tasks.info import HIGH, MEAN, TaskInfo


@dataclass
class TrackVelocitiesCfg:
    axis_weight: float = 0.2  # β per axis
    axis_scale: float = 1.0  # λ per axis
    target_lin_vel: float = 1.0  # [m/s] max |target linear velocity|
    target_ang_vel: float = 0.4  # [rad/s] max |target angular velocity|
    init_lin_vel: float = 2.0  # [m/s] max |initial linear velocity|
    init_ang_vel: float = 1.5  # [rad/s] max |initial angular velocity|


INFO = TaskInfo(
    name="track_velocities",
    summary="follow a body-frame velocity command",
    trained=True,
    embedding={"vel": HIGH},
    slots=("vel", "vel_error", "prev_actions"),
    metrics={"e_v": MEAN, "e_w": MEAN, "e_v_norm": MEAN, "e_w_norm": MEAN},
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
        g = self.geo
        self.target_lin_b = self.zeros(g.dim)
        self.target_ang_b = self.zeros(g.ang_dim)

    def reset(self, ids: torch.Tensor) -> None:
        g, cfg, k = self.geo, self.cfg, ids.numel()
        self.target_lin_b[ids] = g.random_vector(k, 0.0, cfg.target_lin_vel)
        self.target_ang_b[ids] = g.random_vector(k, 0.0, cfg.target_ang_vel, dim=g.ang_dim)
        self.write_state(
            ids, pos_w=self.zeros_k(k, g.dim), att=g.random_attitude(k),
            lin_vel_w=g.random_vector(k, 0.0, cfg.init_lin_vel),
            ang_vel_b=g.random_vector(k, 0.0, cfg.init_ang_vel, dim=g.ang_dim),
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
