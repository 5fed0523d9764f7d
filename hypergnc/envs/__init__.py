"""Vectorized environments (tier 1: torch, rsl-rl-lib): the config and protocol (``config``), the VecEnv
(``multitask``), the training-only options (``augment``)."""

from hypergnc.envs.config import EnvCfg, RobotRewardCfg, build_spec
from hypergnc.envs.multitask import MultiTaskEnv

__all__ = ["EnvCfg", "MultiTaskEnv", "RobotRewardCfg", "build_spec"]
