"""``TwinEnv``: a Gymnasium environment over the MuJoCo twin, for your own controllers or other RL libraries.

Observation: the policy spec's observation vector for one task (the same layout the shipped policies read);
action: one command per thruster in [0, 1]; reward: minus the goal distance (tasks with a goal) or minus the
velocity error (tasks that hold where they start); an episode lasts ``episode_length_s``. Reset draws a start and a
goal. The tasks are those whose missions need at most a goal pose (``TASKS``; default the first).

    import gymnasium as gym
    from hypergnc.twin.gym_env import TwinEnv
    env = TwinEnv("floating_platform")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
"""

from __future__ import annotations

import math

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - optional
    raise ImportError("TwinEnv needs gymnasium (pip install hypergnc[twin])") from exc

from hypergnc.runtime.observation import Mission, ObservationBuilder, RobotState
from hypergnc.tasks import TASKS as _ALL_TASKS

TASKS = tuple(n for n, info in _ALL_TASKS.items() if set(info.mission_fields) <= {"goal", "goal_att"})


def _spec_for(robot_name: str):
    from hypergnc.tasks import policy_spec

    return policy_spec(robot_name)  # the shipped policies' layout, without torch


class TwinEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, robot: str = "floating_platform", task: str | None = None, episode_length_s: float = 60.0,
                 randomize: bool = False, render_mode: str | None = None) -> None:
        from hypergnc.robots import load_robot

        task = TASKS[0] if task is None else task
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        self.robot = load_robot(robot)
        self.policy_spec = _spec_for(robot)
        self.task = task
        self.info = _ALL_TASKS[task]
        self.randomize = randomize
        self.render_mode = render_mode
        self.dt = self.policy_spec.control_dt
        self.max_steps = round(episode_length_s / self.dt)
        self.builder = ObservationBuilder(self.policy_spec)
        n = self.robot.num_thrusters
        self.action_space = spaces.Box(0.0, 1.0, (n,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.policy_spec.obs_dim,), dtype=np.float32)
        self.twin = None
        self._renderer = None

    def _obs(self) -> np.ndarray:
        pos, att, vel, rate = self.twin.state()
        return self.builder.build(RobotState(pos, att, vel, rate), self.mission, self.prev).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        from hypergnc.twin.plant import TwinPlant

        rng = self.np_random
        plant = TwinPlant(self.robot.name, int(rng.integers(1 << 31)), self.randomize, self.dt)
        self.twin = plant.twin
        d = 3 if self.robot.dof == 6 else 2
        start = rng.uniform(-1.0, 1.0, d)
        if self.robot.dof == 6:
            q = rng.normal(size=4)
            att = q / np.linalg.norm(q)
            goal_att = np.array([1.0, 0.0, 0.0, 0.0])
        else:
            att = float(rng.uniform(-math.pi, math.pi))
            goal_att = float(rng.uniform(-math.pi, math.pi))
        self.twin.set_state(start, att, np.zeros(d), np.zeros(3 if d == 3 else 1))
        hold = self.info.hold_here
        goal = start.copy() if hold else rng.uniform(-1.0, 1.0, d)
        if hold:
            self.twin.set_state(start, att, rng.uniform(-0.1, 0.1, d), rng.uniform(-0.2, 0.2, 3 if d == 3 else 1))
        self.mission = Mission(self.task, goal_pos_w=goal,
                               goal_att=goal_att if "goal_att" in self.info.mission_fields else None)
        self.prev = np.zeros(self.robot.num_thrusters)
        self.steps = 0
        return self._obs(), {"goal": goal}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), 0.0, 1.0)
        self.twin.step(a, self.dt)
        self.prev = self.twin.ctrl_from_command(a) if self.robot.action_type == "binary" else a
        self.steps += 1
        pos, att, vel, rate = self.twin.state()
        if self.info.hold_here:
            err = float(np.linalg.norm(vel) + 0.1 * np.linalg.norm(rate))
        else:
            err = float(np.linalg.norm(self.mission.goal_pos_w - pos))
        truncated = self.steps >= self.max_steps
        terminated = bool(np.linalg.norm(pos) > 10.0)  # flew out of the workspace
        return self._obs(), -err, terminated, truncated, {"error": err}

    def render(self):
        if self.render_mode != "rgb_array" or self.twin is None:
            return None
        import mujoco

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.twin.model, 480, 640)
        self._renderer.update_scene(self.twin.data)
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
