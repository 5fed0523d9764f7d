"""What the flight daemon refuses to fly (numpy only): the checks on every state it receives and on every command
the policy gives. The daemon (``runtime/daemon.py``) adds the timing failsafes (stale state, watchdog, disarm);
``docs/safety.md`` lists every failsafe and the test that tries to defeat it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StateLimits:
    max_pos_m: float = 20.0  # |position| beyond this is an out-of-range state
    max_speed_mps: float = 2.0
    max_rate_rps: float = 6.0


def state_problem(dof: int, st, limits: StateLimits) -> str | None:
    """Why a received state must not be flown (malformed, wrong size, non-finite, out of range), or None."""
    try:
        pos = np.asarray(st.pos_w, dtype=np.float64).reshape(-1)
        att = np.asarray(st.att, dtype=np.float64).reshape(-1)
        vel = np.asarray(st.lin_vel_w, dtype=np.float64).reshape(-1)
        rate = np.asarray(st.ang_vel_b, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return "malformed state"
    dim = 3 if dof == 6 else 2
    if pos.shape != (dim,) or vel.shape != (dim,) or rate.shape != ((3,) if dim == 3 else (1,)) \
            or att.shape != ((4,) if dim == 3 else (1,)):
        return "state of the wrong size"
    allv = np.concatenate((pos, att, vel, rate))
    if not np.isfinite(allv).all():
        return "non-finite state"
    if np.linalg.norm(pos) > limits.max_pos_m:
        return f"position {np.linalg.norm(pos):.2f} m out of range"
    if np.linalg.norm(vel) > limits.max_speed_mps:
        return f"speed {np.linalg.norm(vel):.2f} m/s out of range"
    if np.abs(rate).max() > limits.max_rate_rps:
        return f"rate {np.abs(rate).max():.2f} rad/s out of range"
    if dim == 3 and abs(np.linalg.norm(att) - 1.0) > 0.05:
        return "attitude quaternion not unit"
    return None


def command_guard(cmd, spec) -> np.ndarray:
    """The policy's command as it may be sent: the right size, finite, in [0, 1], and for binary valves exactly 0
    or 1 (the policy thresholds; a value in between is a malformed output, not something to threshold again).
    Raises ValueError otherwise (the daemon then goes safe for the cycle)."""
    cmd = np.asarray(cmd, dtype=np.float64)
    if cmd.shape != (spec.action.num_thrusters,) or not np.isfinite(cmd).all():
        raise ValueError("policy output is not a finite command of the right size")
    if spec.action.kind == "binary" and not np.isin(cmd, (0.0, 1.0)).all():
        raise ValueError("policy output for binary valves is not 0/1")
    return np.clip(cmd, 0.0, 1.0)
