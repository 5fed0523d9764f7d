"""Robot registry. A new robot is one file here plus one line in ``ROBOTS``."""

from __future__ import annotations

from collections.abc import Callable

from hypergnc.robots import floating_platform, intball2
from hypergnc.robots.base import RobotCfg, RobotError

ROBOTS: dict[str, Callable[..., RobotCfg]] = {
    "intball2": intball2.make,
    "floating_platform": floating_platform.make,
}
DEFAULT_ROBOT = "intball2"
"""The robot a config, an env or ``hypergnc train`` trains when none is named (the paper's simulation robot)."""


def load_robot(name: str, check: bool = True, **kwargs) -> RobotCfg:
    """Build a robot by name; with ``check`` (default) refuse one that is not controllable with thrusts ≥ 0."""
    if name not in ROBOTS:
        raise RobotError(f"unknown robot {name!r}; known robots: {', '.join(sorted(ROBOTS))}")
    robot = ROBOTS[name](**kwargs)
    if check:
        robot.check_controllable()
    return robot


__all__ = ["DEFAULT_ROBOT", "ROBOTS", "RobotCfg", "RobotError", "load_robot"]
