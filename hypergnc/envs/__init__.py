"""Vectorized environments (tier 1: torch, rsl-rl-lib)."""

from hypergnc.envs.multitask import EnvCfg, MultiTaskEnv, RobotRewardCfg, build_spec

__all__ = ["EnvCfg", "MultiTaskEnv", "RobotRewardCfg", "build_spec"]
