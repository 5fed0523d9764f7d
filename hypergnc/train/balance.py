"""Multi-task balance for rsl_rl's PPO: per-task advantage normalization and per-task statistics.

rsl_rl normalizes the advantages over the whole batch. With tasks whose reward scales differ by ~10× (the shipped
Int-Ball2 run: inspection ~6 reward/step, velocity tracking ~0.7), the large task's advantages then dominate the
surrogate and the small task's policy gradient drowns (velocity tracking had ~1 % of the actor gradient, less than
the entropy bonus). With ``advantage_normalization = "task"`` every task's advantages are normalized over its own
block of envs, so each task contributes a unit-scale advantage signal. The env's tasks own contiguous, fixed blocks
of envs (``MultiTaskEnv.blocks``), so a task is a slice of the rollout storage's env axis.
"""

from __future__ import annotations

from rsl_rl.algorithms import PPO

from hypergnc.errors import ConfigError

ADVANTAGE_NORMALIZATIONS = ("batch", "task")


class BalancedPPO(PPO):
    """rsl_rl's PPO with per-task advantage normalization. ``task_blocks`` (env slices) and ``task_names`` are set
    by the runner after construction; without them it is plain PPO."""

    def __init__(self, *args, advantage_normalization: str = "task", **kwargs) -> None:
        if advantage_normalization not in ADVANTAGE_NORMALIZATIONS:
            raise ConfigError(f"ppo.advantage_normalization must be one of {', '.join(ADVANTAGE_NORMALIZATIONS)}, "
                              f"got {advantage_normalization!r}")
        super().__init__(*args, **kwargs)
        self.advantage_normalization = advantage_normalization
        self.task_blocks: list[slice] = []
        self.task_names: list[str] = []
        self.task_stats: dict[str, float] = {}

    def compute_returns(self, obs) -> None:
        super().compute_returns(obs)  # GAE, then batch normalization (an affine map: per-task stats survive it)
        st = self.storage
        stats: dict[str, float] = {}
        if self.task_blocks:
            raw = st.returns - st.values  # un-normalized advantages (T, N, 1)
            for name, block in zip(self.task_names, self.task_blocks):
                a = raw[:, block]
                stats[f"{name}/advantage_std"] = a.std()
                stats[f"{name}/return_mean"] = st.returns[:, block].mean()
                if self.advantage_normalization == "task":
                    st.advantages[:, block] = (a - a.mean()) / (a.std() + 1e-8)
        self.task_stats = {k: float(v) for k, v in stats.items()}  # one host sync per iteration
