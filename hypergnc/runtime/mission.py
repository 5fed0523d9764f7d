"""Missions: a list of phases (task, goal(s), embedding, duration) flown one after the other (numpy only).

A mission file is JSON or YAML::

    phases:
      - {task: docking, goal: [1.5, 0.5], goal_att: 1.57, duration_s: 30}
      - {task: point_navigation, goal: [-1.0, -1.0], duration_s: 25}
      - {task: stabilization, duration_s: 10}          # hold where the phase starts, come to rest
      - {task: docking, goal: [0, 0], goal_att: 0, embedding: [1, 1, 0, 1, 0], duration_s: 20}

Goals are world-frame positions (2 numbers for the platform, 3 for Int-Ball2); ``goal_att`` is a yaw [rad] (3-DOF)
or a quaternion w, x, y, z (6-DOF). ``embedding`` defaults to the middle of the task's range in the spec. Inspection
takes ``goals: [{goal: [...], goal_att: ...}, ...]``; track velocities ``target_lin_vel_b`` and ``target_ang_vel_b``;
obstacle tasks ``obstacles: [{pos: [...], radius: 0.15}, ...]``.
"""

from __future__ import annotations

import collections
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hypergnc.errors import UserError
from hypergnc.runtime.observation import Mission, ObservationBuilder, RobotState
from hypergnc.spec import PolicySpec, validate_embedding
from hypergnc.tasks import PHASE_WINDOW_S, TASKS
from hypergnc.tasks import default_mission as tasks_default_mission


class MissionError(UserError, ValueError):
    pass


@dataclass
class Phase:
    mission: Mission
    duration_s: float
    embedding: tuple[float, ...] | None = None
    hold_here: bool = False  # stabilization: the goal is where the phase starts
    raw: dict = field(default_factory=dict)


def default_mission(spec: PolicySpec, validated_only: bool = False) -> list[dict]:
    """The default mission (``hypergnc.tasks.DEFAULT_MISSION``: a pose, a sequence of poses, then holding still),
    each phase the task's own example, sized for the robot. ``validated_only``: without the phases whose task the
    bundle does not mark validated (a default must fly without --allow-unvalidated), unless none would be left."""
    phases = tasks_default_mission(spec.dof)
    if validated_only:
        names = {t.name for t in spec.tasks}
        kept = [p for p in phases if p["task"] in names and spec.task(p["task"]).validated]
        return kept or phases
    return phases


MAX_MISSION_FILE_BYTES = 1 << 20  # a mission file is a few phases: a bigger one (or a FIFO, a device) is refused


def _load_yaml(text: str):
    """YAML without anchors and aliases: a mission needs none, and a few hundred bytes of nested aliases stand for
    ~10^9 shared elements that any walk over the phases (an error message's repr) would expand."""
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                raise yaml.YAMLError("aliases (*name) are not allowed in a mission file")
            return super().compose_node(parent, index)

    return yaml.load(text, Loader=NoAliasLoader)  # noqa: S506 - a SafeLoader subclass


def load_mission_file(path: str | Path) -> list[dict]:
    from hypergnc.bundle import read_bounded

    path = Path(path)
    if not path.exists():
        raise MissionError(f"mission file {path} does not exist")
    try:
        text = read_bounded(path, MAX_MISSION_FILE_BYTES, "mission file", MissionError).decode()
    except UnicodeDecodeError:
        raise MissionError(f"{path}: mission file is not UTF-8 text") from None
    try:
        if path.suffix in (".yaml", ".yml"):
            data = _load_yaml(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # noqa: BLE001 - any parse error
        raise MissionError(f"{path}: cannot parse ({exc})") from None
    if isinstance(data, dict):
        data = data.get("phases")
    if not isinstance(data, list) or not data:
        raise MissionError(f"{path}: expected a non-empty list of phases (or a 'phases' key)")
    return data


def _vec(value, n: int, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise MissionError(f"{where}: expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise MissionError(f"{where}: expected {n} finite numbers, got {value!r}")
    return arr


def _att(value, spec: PolicySpec, where: str):
    if spec.dof == 3:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise MissionError(f"{where}: expected a yaw angle [rad], got {value!r}") from None
    q = _vec(value, 4, where)
    n = np.linalg.norm(q)
    if n < 1e-6:
        raise MissionError(f"{where}: the quaternion has zero norm")
    return q / n


def unvalidated_reason(spec: PolicySpec, task: str, embedding=None) -> str | None:
    """Why flying ``task`` (with ``embedding``, or the task's own) is refused, or None. What flies is what
    `hypergnc eval` showed to fly: a task the bundle marks ``validated: true`` (see ``TaskInfo.validation``) with
    its own embedding range, or any phase whose embedding lies inside the range of such a task. An explicit
    embedding outside every validated range is refused even for a validated task: the evaluation drew embeddings
    from the task's range only, and outside it the behaviour is not smooth (Int-Ball2: docking's values with
    safe = 0.7 leave the arena, docs/learning.md)."""
    ts = spec.task(task)
    validated = [t for t in spec.tasks if t.validated]
    if embedding is None:
        if ts.validated:
            return None
    elif any(t.embedding_in_range(embedding) for t in validated):
        return None
    elif ts.validated:
        return (f"embedding {[round(float(e), 3) for e in embedding]} lies outside every validated task's range "
                f"({'; '.join(t.range_text() for t in validated)}); fly it only with --allow-unvalidated")
    why = ("did not pass evaluation in this bundle (spec.json validated: false)" if ts.validated is False else
           "was never evaluated for this bundle (export it with --eval)")
    return f"task {task!r} {why}; fly it only with --allow-unvalidated"


def parse_phases(raw: list[dict], spec: PolicySpec, allow_unvalidated: bool = False) -> list[Phase]:
    """Mission phases from their JSON/YAML form; each task takes the fields of its ``TaskInfo.mission_fields``."""
    dim = 3 if spec.dof == 6 else 2
    tasks = {t.name for t in spec.tasks}
    identity = 0.0 if dim == 2 else [1, 0, 0, 0]
    phases = []
    for i, p in enumerate(raw):
        where = f"mission phase {i + 1}"
        if not isinstance(p, dict):
            raise MissionError(f"{where}: expected a mapping, got {p!r}")
        task = p.get("task")
        if task not in tasks:
            raise MissionError(f"{where}: task {task!r} is not one of this policy's tasks ({', '.join(sorted(tasks))})")
        if task not in TASKS:
            raise MissionError(f"{where}: task {task!r} is in the bundle but unknown to this hypergnc")
        info = TASKS[task]
        fields = info.mission_fields
        try:
            duration = float(p.get("duration_s", 0))
        except (TypeError, ValueError):
            raise MissionError(f"{where}.duration_s: not a number") from None
        if not duration > 0:
            raise MissionError(f"{where}.duration_s: must be > 0")
        m = Mission(task=task)
        if "goals" in fields:
            goals = p.get("goals")
            if not isinstance(goals, list) or not goals:
                raise MissionError(f"{where}.goals: {task} needs a list of goals")
            for k, g in enumerate(goals):
                if not isinstance(g, dict):
                    raise MissionError(f"{where}.goals[{k}]: expected {{goal: [...], goal_att: ...}}, got {g!r}")
            m.goals = [(_vec(g.get("goal"), dim, f"{where}.goals[{k}].goal"),
                        _att(g.get("goal_att", identity), spec, f"{where}.goals[{k}]"))
                       for k, g in enumerate(goals)]
        if "goal" in fields:
            m.goal_pos_w = _vec(p.get("goal"), dim, f"{where}.goal")
        if "goal_att" in fields:
            m.goal_att = _att(p.get("goal_att", identity), spec, f"{where}.goal_att")
        if "target_lin_vel_b" in fields:
            m.target_lin_vel_b = _vec(p.get("target_lin_vel_b"), dim, f"{where}.target_lin_vel_b")
            m.target_ang_vel_b = _vec(p.get("target_ang_vel_b"), 3 if dim == 3 else 1, f"{where}.target_ang_vel_b")
        if "obstacles" in fields:
            obstacles = p.get("obstacles", [])
            if not isinstance(obstacles, list) or not all(isinstance(o, dict) for o in obstacles):
                raise MissionError(f"{where}.obstacles: expected a list of {{pos: [...], radius: r}}")
            m.obstacles = [(_vec(o.get("pos"), dim, f"{where}.obstacles[{k}].pos"), float(o.get("radius", 0.15)))
                           for k, o in enumerate(obstacles)]
        emb = p.get("embedding")
        if emb is not None:
            try:
                emb = tuple(validate_embedding(emb))
            except ValueError as exc:
                raise MissionError(f"{where}.embedding: {exc}") from None
        refused = None if allow_unvalidated else unvalidated_reason(spec, task, emb)
        if refused:
            raise MissionError(f"{where}: {refused}")
        phases.append(Phase(m, duration, emb, info.hold_here, p))
    return phases


def phase_result(dof: int, mission: Mission, state) -> dict:
    """The end-of-phase errors of ``mission`` for ``state`` (pos, att, lin_vel_w, ang_vel_b), or the median over a
    list of states (the phase's last ``PHASE_WINDOW_S``), and whether the task's ``phase_tolerance`` is met (``ok``)."""
    return TASKS[mission.task].phase_result(dof, mission, state)


def copy_mission(m: Mission) -> Mission:
    return Mission(m.task, None if m.goal_pos_w is None else np.array(m.goal_pos_w, dtype=np.float64), m.goal_att,
                   list(m.goals), 0, m.target_lin_vel_b, m.target_ang_vel_b, list(m.obstacles))


class MissionRunner:
    """A mission flown phase after phase, in NumPy: the daemon, ``hypergnc demo``, the twin and the HIL harness all
    fly through it (the daemon adds timing and safety). Per cycle: ``observe`` (fills a hold goal from the first
    state of the phase, advances a goal sequence, builds the observation), then ``tick`` (the phase clock; enters
    the next phase when the current one's duration is flown). ``result`` gives the phase's end-of-phase errors."""

    def __init__(self, spec: PolicySpec, phases: list[Phase], period_s: float | None = None,
                 goal_tolerance_m: float | None = None, goal_tolerance_rad: float | None = None) -> None:
        if not phases:
            raise MissionError("a mission needs at least one phase")
        self.spec = spec
        self.phases = phases
        self.period_s = period_s or spec.control_dt
        self.goal_tolerance_m = goal_tolerance_m
        self.goal_tolerance_rad = goal_tolerance_rad
        self.builder = ObservationBuilder(spec)
        # the phase's last PHASE_WINDOW_S of observed states, for its end-of-phase result
        self.window: collections.deque = collections.deque(maxlen=max(1, round(PHASE_WINDOW_S / self.period_s)))
        self.phase_index = 0
        self.phase_cycles = 0
        self.cycles = 0
        self.complete = False
        self.mission: Mission = copy_mission(phases[0].mission)
        self.embedding: tuple[float, ...] = ()
        self.start(0)

    @property
    def info(self):
        return TASKS[self.mission.task]

    @property
    def phase(self) -> Phase:
        return self.phases[self.phase_index]

    @property
    def time_s(self) -> float:
        return self.cycles * self.period_s

    def phase_steps(self, k: int | None = None) -> int:
        """Control periods in phase ``k`` (default: the current one)."""
        phase = self.phases[self.phase_index if k is None else k]
        return round(phase.duration_s / self.period_s)

    def start(self, k: int) -> tuple[float, ...]:
        """Enter phase ``k``; returns its embedding (the phase's, or the middle of its task's range)."""
        phase = self.phases[k]
        self.phase_index = k
        self.phase_cycles = 0
        self.window.clear()
        self.mission = copy_mission(phase.mission)
        if phase.hold_here:
            self.mission.goal_pos_w = None  # filled from the first state of the phase
        self.embedding = tuple(phase.embedding or self.spec.task(phase.mission.task).embedding_mean())
        return self.embedding

    def mission_for(self, task: str) -> Mission | None:
        """A mission of ``task`` for a mission switch: a hold mission, or the first phase of that task (None: the
        mission has no phase that gives the task its goals)."""
        if TASKS[task].hold_here:
            return Mission(task)
        for phase in self.phases:
            if phase.mission.task == task:
                return copy_mission(phase.mission)
        return None

    def observe(self, state: RobotState, prev_action) -> tuple[np.ndarray, list[str]]:
        """The observation for ``state``, and what happened (goals reached)."""
        m = self.mission
        events = []
        if self.info.hold_here and m.goal_pos_w is None:
            m.goal_pos_w = np.asarray(state.pos_w, dtype=np.float64).copy()
            if m.goal_att is None:
                m.goal_att = state.att if self.spec.dof == 3 else np.asarray(state.att, dtype=np.float64).copy()
        if self.info.advance(m, self.spec.dof, state.pos_w, state.att, self.goal_tolerance_m,
                             self.goal_tolerance_rad):
            events.append(f"{m.task} goal {m.goal_index}/{len(m.goals)} reached")
        att = state.att if self.spec.dof == 3 else np.array(state.att, dtype=np.float64)
        self.window.append((np.array(state.pos_w, dtype=np.float64), att, np.array(state.lin_vel_w, dtype=np.float64),
                            np.array(state.ang_vel_b, dtype=np.float64)))  # copies: a caller may pass views
        return self.builder.build(state, m, prev_action), events

    def tick(self) -> str | None:
        """One control period flown; enters the next phase when this one is over. Returns what happened."""
        self.phase_cycles += 1
        self.cycles += 1
        if self.phase_cycles * self.period_s >= self.phase.duration_s - 1e-9:
            if self.phase_index + 1 < len(self.phases):
                emb = self.start(self.phase_index + 1)
                return (f"phase {self.phase_index + 1}/{len(self.phases)}: {self.mission.task}, embedding "
                        f"{np.round(emb, 3).tolist()}")
            if not self.complete:
                self.complete = True
                return "mission complete; holding the last phase"
        return None

    def result(self, state=None) -> dict:
        """The current phase's end-of-phase errors, with ``ok``: the median over its last ``PHASE_WINDOW_S`` of
        observed states and ``state`` (pos, att, lin_vel_w, ang_vel_b; the state after the last command), if given."""
        window = list(self.window)
        if state is not None:
            window = window[1:] + [state] if len(window) == self.window.maxlen else window + [state]
        if not window:
            raise MissionError("no state observed in this phase yet")
        return self.info.phase_result(self.spec.dof, self.mission, window) | {"phase": self.phase_index + 1}

    def goal_error(self, pos) -> float | None:
        return self.info.goal_error(self.mission, pos)

    def current_goal(self) -> np.ndarray | None:
        """The goal position flown now (a goal sequence's current goal), or None."""
        m = self.mission
        if self.info.goal_sequence and m.goals:
            return np.asarray(m.goals[min(m.goal_index, len(m.goals) - 1)][0])
        return None if m.goal_pos_w is None else np.asarray(m.goal_pos_w)

    def current_goal_att(self):
        """The attitude of the goal flown now (quaternion or yaw), or None where the goal has none."""
        m = self.mission
        if self.info.goal_sequence and m.goals:
            return m.goals[min(m.goal_index, len(m.goals) - 1)][1]
        return m.goal_att


def fly_phases(policy, runner: MissionRunner, plant, record: bool = False, on_phase=None) -> tuple[list[dict], dict]:
    """Fly every phase of ``runner`` with ``policy`` against ``plant`` (``step(cmd)``, ``state()`` -> pos, att,
    lin_vel_w, ang_vel_b; one control period a step), one observation and one command a step: the one mission loop
    of ``hypergnc demo`` (the torch simulator) and ``twin run`` (the MuJoCo twin); the daemon flies the same
    ``MissionRunner`` on its own clock. Returns the per-phase results (``runner.result`` with ``duration_s``,
    ``embedding`` and ``mean_active_thrusters``) and, with ``record``, the trajectory (pos, actions, goals, states);
    ``on_phase(k, phase, result)`` is called as each phase ends."""
    prev = np.zeros(policy.spec.action.num_thrusters)
    results: list[dict] = []
    traj: dict = {"pos": [], "actions": [], "goals": [], "states": []}
    for k, phase in enumerate(runner.phases):
        emb = runner.start(k)
        policy.set_embedding(emb)
        m = runner.mission
        steps = runner.phase_steps()
        fired = 0.0
        for step in range(steps):
            pos, att, vel, rate = plant.state()
            obs, _ = runner.observe(RobotState(pos, att, vel, rate), prev)
            if record and step == 0:  # the phase's goals, once a hold goal is set
                traj["goals"] += [g for g, _ in m.goals] if m.goals else (
                    [m.goal_pos_w] if m.goal_pos_w is not None else [])
            cmd = policy.act(obs)
            fired += float(cmd.sum())
            plant.step(cmd)
            prev = cmd
            if record:
                traj["pos"].append(np.array(pos, dtype=float))
                traj["actions"].append(cmd.copy())
                traj["states"].append((pos, att, vel, rate))
        r = runner.result(plant.state()) | {"duration_s": phase.duration_s, "embedding": list(emb),
                                            "mean_active_thrusters": fired / steps}
        results.append(r)
        if on_phase is not None:
            on_phase(k, phase, r)
    return results, traj
