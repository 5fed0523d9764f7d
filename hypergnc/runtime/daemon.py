"""The flight daemon (numpy only): a fixed-rate loop on absolute deadlines that turns state into thruster commands.

Each cycle: take every event the transport received (state, arm/disarm, mission switch: they take effect in this
cycle), check the newest state, build the observation for the current mission phase, run the policy, clip to the
spec's limits and send. Safety, in order:

- not armed → no thrust commands (one all-off frame on disarm);
- no fresh state for ``stale_periods`` periods → all-off every cycle until fresh state returns;
- a non-finite or out-of-range state → all-off for that cycle, counted (the state is not used);
- the policy refusing the observation → all-off, counted;
- a watchdog thread forces all-off when the loop itself stops ticking for ``watchdog_periods`` periods, and
  systemd's watchdog (``WatchdogSec``, ``sd_notify WATCHDOG=1`` each cycle) restarts a stalled process;
- on exit, all-off.

Between cycles the loop keeps reading the link (``Transport.wait``): a flood cannot fill a socket's buffer between two
polls and push the operator's DISARM out, and a command acts as soon as it arrives; commands are handled before
states, and an ARM the link could not make replay-safe (``ArmRequest.refused``) is refused loudly.

Timing is counted per cycle: lateness (wake − deadline), work time, overruns (work > period) and cycle slips
(whole periods missed: the loop skips to the next deadline instead of bursting).
"""

from __future__ import annotations

import collections
import logging
import os
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from hypergnc.runtime.flightlog import CsvLog, McapLog, check_log_path, open_log
from hypergnc.runtime.liveview import LiveView, LiveViewError, check_live
from hypergnc.runtime.mission import MissionRunner, Phase, default_mission, parse_phases, unvalidated_reason
from hypergnc.runtime.observation import Mission, RobotState
from hypergnc.runtime.policy import Policy
from hypergnc.runtime.safety import StateLimits, command_guard, state_problem
from hypergnc.runtime.transport import ArmRequest, MissionRequest, StateSample, Transport
from hypergnc.spec import validate_embedding


@dataclass
class DaemonCfg:
    rate_hz: float | None = None  # default: the spec's control rate (5 Hz); up to 100 Hz
    stale_periods: float = 3.0  # no fresh state for this many periods -> all-off
    watchdog_periods: float = 3.0  # the loop has not ticked for this many periods -> all-off from the watchdog
    time_scale: float = 1.0  # harness only: run the mission this many times faster than real time
    arm_on_start: bool = False
    max_pos_m: float = 20.0  # |position| beyond this is an out-of-range state
    max_speed_mps: float = 2.0
    max_rate_rps: float = 6.0
    goal_tolerance_m: float | None = None  # goal sequences: a goal is reached within this distance ...
    goal_tolerance_rad: float | None = None  # ... and heading error (None: the task's own rule, TaskInfo.reach_*)
    log_path: str | None = None  # flight log: FILE.mcap (state, command, mission, timing, events) or CSV
    foxglove_port: int | None = None  # serve the log's topics live (Foxglove WebSocket) on this port; 0: any free
    foxglove_host: str = "127.0.0.1"  # the live view's address (loopback: only this machine can watch)
    allow_unvalidated: bool = False  # fly tasks the bundle marks as not validated (mission file and commands)
    history: int = 100_000  # cycles kept in memory for the report


def _percentiles(values, qs=(50, 99)) -> dict:
    if not len(values):
        return {f"p{q}": None for q in qs} | {"max": None}
    arr = np.asarray(values, dtype=np.float64)
    return {f"p{q}": float(np.percentile(arr, q)) for q in qs} | {"max": float(arr.max())}


LOG = logging.getLogger("hypergnc.daemon")
DISARM_ALL_OFF_CYCLES = 5  # all-off frames sent after a disarm, one per cycle, besides the first


def sd_notify(message: str) -> bool:
    """systemd's notify protocol without libsystemd: a datagram to $NOTIFY_SOCKET (no-op when unset)."""
    addr = os.environ.get("NOTIFY_SOCKET")
    if not addr:
        return False
    if addr.startswith("@"):
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.sendto(message.encode(), addr)
        return True
    except OSError:
        return False


class Daemon:
    def __init__(self, policy: Policy, transport: Transport, phases_raw: list[dict] | None = None,
                 cfg: DaemonCfg | None = None, echo=None) -> None:
        self.policy = policy
        self.spec = policy.spec
        self.transport = transport
        self.cfg = cfg or DaemonCfg()
        rate = self.cfg.rate_hz or 1.0 / self.spec.control_dt
        if not 0 < rate <= 100:
            raise ValueError(f"rate must be in (0, 100] Hz, got {rate}")
        if not self.cfg.time_scale > 0:
            raise ValueError("time_scale must be > 0")
        self.period_s = 1.0 / rate  # mission time per cycle
        self.wall_period_s = self.period_s / self.cfg.time_scale
        phases = parse_phases(phases_raw or default_mission(self.spec, validated_only=not self.cfg.allow_unvalidated),
                              self.spec,
                              allow_unvalidated=self.cfg.allow_unvalidated)
        self.runner = MissionRunner(self.spec, phases, self.period_s, self.cfg.goal_tolerance_m,
                                    self.cfg.goal_tolerance_rad)
        self.echo = echo or (lambda *_: None)
        self.n = self.spec.action.num_thrusters
        self.zero = np.zeros(self.n)
        if self.cfg.log_path:
            check_log_path(self.cfg.log_path)
        if self.cfg.foxglove_port is not None:
            check_live()
        self.warnings: list[str] = []
        self.log_path: str | None = None  # the flight log written (an MCAP log never overwrites: the next free name)
        wd_usec = os.environ.get("WATCHDOG_USEC")
        if wd_usec and wd_usec.isdigit() and self.wall_period_s > 0.5 * int(wd_usec) * 1e-6:
            self.warnings.append(f"systemd WatchdogSec ({int(wd_usec) * 1e-6:g} s) is under two loop periods "
                                 f"({2 * self.wall_period_s:g} s): systemd will restart a healthy daemon")
        if abs(rate * self.spec.control_dt - 1.0) > 1e-6:
            self.warnings.append(f"loop rate {rate:g} Hz differs from the policy's control period "
                                 f"{self.spec.control_dt:g} s ({1.0 / self.spec.control_dt:g} Hz): it was trained "
                                 "to act at that period")
        self.limits = StateLimits(self.cfg.max_pos_m, self.cfg.max_speed_mps, self.cfg.max_rate_rps)
        self.prev_action = np.zeros(self.n)
        self.armed = False
        self.embedding: np.ndarray | None = None
        self.state: StateSample | None = None
        self.safe_reason: str | None = "disarmed"  # why the last cycle was safe; None: it flew
        self.counters: collections.Counter = collections.Counter()
        self.events: list[tuple[float, str]] = []  # (mission time, what happened)
        keep = self.cfg.history
        self.lateness_us: collections.deque = collections.deque(maxlen=keep)
        self.work_us: collections.deque = collections.deque(maxlen=keep)
        self.latency_us: collections.deque = collections.deque(maxlen=keep)
        self.state_wait_us: collections.deque = collections.deque(maxlen=keep)
        self._timed_state: StateSample | None = None  # the state whose latency was last recorded
        self.records: collections.deque = collections.deque(maxlen=keep)
        self._last_tick = time.monotonic()
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._watchdog_tripped = False
        self._all_off_left = 0
        self._pending_bad_state: str | None = None  # a state refused between two cycles: safe at the next one
        self._log: McapLog | CsvLog | None = None
        self._live: LiveView | None = None  # the live view while it serves
        self.live_view: dict | None = None  # its url, messages published and dropped, error
        self._set_embedding(self.runner.embedding)  # the runner has entered phase 0
        if self.cfg.arm_on_start:
            self._arm(True)

    # ------------------------------------------------------------------ mission
    @property
    def phases(self) -> list[Phase]:
        return self.runner.phases

    @property
    def phase_index(self) -> int:
        return self.runner.phase_index

    @property
    def mission(self) -> Mission:
        return self.runner.mission

    @property
    def mission_complete(self) -> bool:
        return self.runner.complete

    @property
    def mission_time_s(self) -> float:
        return self.runner.time_s

    def _note(self, what: str) -> None:
        self.events.append((self.mission_time_s, what))
        self.echo(f"[{self.mission_time_s:7.1f} s] {what}")
        (LOG.warning if what.startswith(("SAFE", "WATCHDOG", "mission request rejected")) else LOG.info)(
            "[%7.1f s] %s", self.mission_time_s, what)
        t = time.monotonic()
        for sink in (self._log, self._live):
            if sink is not None:
                sink.event(t, self.mission_time_s, what)

    def _enter_phase(self, k: int, announce: bool = True) -> None:
        emb = self.runner.start(k)
        self._set_embedding(emb)
        if announce:
            self._note(f"phase {k + 1}/{len(self.phases)}: {self.mission.task}, embedding {np.round(emb, 3).tolist()}")

    def _set_embedding(self, emb) -> None:
        e = validate_embedding(emb)
        self.policy.set_embedding(e)
        self.embedding = e

    def _advance_mission(self) -> None:
        index = self.runner.phase_index
        event = self.runner.tick()
        if self.runner.phase_index != index:
            self._set_embedding(self.runner.embedding)
        if event:
            self._note(event)

    # ------------------------------------------------------------------ requests
    def _arm(self, arm: bool) -> None:
        if arm and not self.armed:
            self.armed = True
            self._note("armed")
        elif not arm and self.armed:
            self.armed = False
            self._send(self.zero)
            self._all_off_left = DISARM_ALL_OFF_CYCLES  # one datagram can be lost: repeat it for a while
            self._note("disarmed: all thrusters off")

    def _handle_mission(self, req: MissionRequest) -> tuple[bool, str]:
        if req.phase_index is not None:
            if not 0 <= req.phase_index < len(self.phases):
                return False, f"phase {req.phase_index} does not exist (mission has {len(self.phases)})"
            self._enter_phase(req.phase_index)
            self.runner.complete = False
            return True, f"phase {req.phase_index + 1}"
        emb: tuple[float, ...] | np.ndarray | None = req.embedding
        if emb is not None:
            try:
                emb = validate_embedding(emb)
            except ValueError as exc:
                return False, str(exc)
        if req.task_index is not None:
            if not 0 <= req.task_index < len(self.spec.tasks):
                return False, f"task {req.task_index} does not exist (the policy has {len(self.spec.tasks)})"
            task = self.spec.tasks[req.task_index].name
            refused = None if self.cfg.allow_unvalidated else unvalidated_reason(self.spec, task, emb)
            if refused:
                return False, refused
            if task != self.mission.task:
                mission = self.runner.mission_for(task)
                if mission is None:
                    return False, f"task {task} needs goals: add a phase with it to the mission"
                self.runner.mission = mission
        if emb is None:
            emb = self.spec.task(self.mission.task).embedding_mean()
        elif req.task_index is None and not self.cfg.allow_unvalidated:
            refused = unvalidated_reason(self.spec, self.mission.task, emb)
            if refused:
                return False, refused
        self._set_embedding(emb)
        self._note(f"mission switch: {self.mission.task}, embedding {np.round(emb, 3).tolist()}")
        return True, self.mission.task

    def _state_problem(self, st: StateSample) -> str | None:
        return state_problem(self.spec.dof, st, self.limits)

    # ------------------------------------------------------------------ one cycle
    def _send(self, command: np.ndarray) -> None:
        with self._send_lock:
            self.transport.send_command(command)
            self.counters["commands_sent"] += 1

    def _take_events(self) -> str | None:
        """Act on everything the link received: commands first (a DISARM is never queued behind states), then
        states (the newest valid one is kept). Returns why a state was refused, if one was."""
        try:
            events = self.transport.poll()
        except Exception as exc:  # noqa: BLE001 - a broken link must not kill the loop
            self.counters["link_errors"] += 1
            self.transport.last_error = str(exc)
            events = []
        bad_state = None
        for ev in [e for e in events if not isinstance(e, StateSample)]:
            if isinstance(ev, ArmRequest):
                if ev.arm and ev.refused:
                    self.counters["arms_refused"] += 1
                    self._note(f"ARM refused: {ev.refused}")
                    self.transport.reply(ev.token, False, ev.refused)
                    continue
                self._arm(ev.arm)
                self.transport.reply(ev.token, True, "armed" if ev.arm else "disarmed")
            elif isinstance(ev, MissionRequest):
                ok, reason = self._handle_mission(ev)
                if not ok:
                    self.counters["requests_rejected"] += 1
                    self._note(f"mission request rejected: {reason}")
                self.transport.reply(ev.token, ok, reason)
        for ev in events:
            if isinstance(ev, StateSample):
                problem = self._state_problem(ev)
                if problem:
                    self.counters["bad_states"] += 1
                    bad_state = problem
                else:
                    self.state = ev
                    self.counters["states"] += 1
        if bad_state:
            self._pending_bad_state = bad_state
        return bad_state

    def cycle(self, now: float | None = None) -> np.ndarray | None:
        """One loop iteration; returns the command sent (None when disarmed)."""
        now = time.monotonic() if now is None else now
        self._take_events()
        bad_state, self._pending_bad_state = self._pending_bad_state, None
        cmd = None
        latency = None
        reason = None
        stale_s = self.cfg.stale_periods * self.wall_period_s + 1e-6  # "more than N periods", float-safe
        if not self.armed:
            reason = "disarmed"
        elif bad_state:
            reason = f"bad state ({bad_state})"
        elif self.state is None or (now - self.state.t_rx) > stale_s:
            reason = "no fresh state"
            self.counters["stale_cycles"] += 1
        elif self.state.t_src is not None and (now - self.state.t_src) > stale_s:
            reason = f"state {1e3 * (now - self.state.t_src):.0f} ms old"
            self.counters["old_state_cycles"] += 1
        if self.armed and reason is None:
            st = self.state
            assert st is not None  # no reason to be safe: a fresh state is there
            try:
                obs, events = self.runner.observe(RobotState(st.pos_w, st.att, st.lin_vel_w, st.ang_vel_b),
                                                  self.prev_action)
                for event in events:
                    self._note(event)
                cmd = command_guard(self.policy.act(obs), self.spec)
                self.transport.set_stamp(st.stamp)
            except Exception as exc:  # noqa: BLE001 - whatever the policy does, the loop goes safe and lives
                self.counters["policy_refused"] += 1
                reason = f"policy refused ({exc})"
                cmd = None
            if cmd is not None:
                self._send(cmd)
                if st is not self._timed_state:  # a state's first command: its latency (not a reused state's)
                    # latency: the state in hand (read, or the cycle's start if it waited for it) -> its command
                    # sent; the wait for the loop's tick is the loop's phase, not the link's or the loop's speed
                    sent = time.monotonic()
                    latency = (sent - max(st.t_rx, now)) * 1e6
                    self.latency_us.append(latency)
                    self.state_wait_us.append(max(0.0, now - st.t_rx) * 1e6)
                    self._timed_state = st
                self.prev_action = cmd
        if reason is not None and reason != "disarmed":
            self._send(self.zero)  # armed but unsafe: all-off this cycle
            self.counters["safe_cycles"] += 1
            self.prev_action = self.zero
            cmd = self.zero
        if reason != self.safe_reason:
            if reason and reason != "disarmed":
                self._note(f"SAFE: {reason}, all thrusters off")
            elif reason is None and self.safe_reason not in (None, "disarmed"):
                self._note(f"resumed after: {self.safe_reason}")
            self.safe_reason = reason
        if not self.armed and self._all_off_left > 0:
            self._send(self.zero)
            self._all_off_left -= 1
        if self.armed:
            self._advance_mission()
        self.transport.send_status({"armed": self.armed, "safe": reason, "phase": self.phase_index,
                                    "task": self.mission.task, "command": cmd if cmd is not None else self.zero,
                                    "mission_time_s": self.mission_time_s})
        self.records.append((self.mission_time_s, self.phase_index, reason, cmd))
        if self._log is not None or self._live is not None:
            m = self.mission
            rec = {"t_monotonic": now, "mission_time_s": self.mission_time_s, "phase": self.phase_index,
                   "task": m.task, "armed": self.armed, "safe": reason, "latency_us": latency,
                   "command": cmd, "state": self.state, "fresh": reason is None and self.armed,
                   "embedding": self.embedding, "goal": self.runner.current_goal(),
                   "goal_att": self.runner.current_goal_att(), "obstacles": m.obstacles}
            for sink in (self._log, self._live):
                if sink is not None:
                    sink.cycle(rec)
        return cmd

    # ------------------------------------------------------------------ loop
    def stop(self) -> None:
        self._stop.set()

    def _watchdog(self) -> None:
        limit = self.cfg.watchdog_periods * self.wall_period_s
        while not self._stop.wait(self.wall_period_s / 2):
            if time.monotonic() - self._last_tick > limit:
                if not self._watchdog_tripped:
                    self._watchdog_tripped = True
                    self.counters["watchdog_trips"] += 1
                    self._note("WATCHDOG: the loop stalled, all thrusters off")
                if self.armed:
                    self._send(self.zero)
            else:
                self._watchdog_tripped = False

    def run(self, duration_s: float | None = None, cycles: int | None = None) -> dict:
        """Run until stop(), ``duration_s`` of wall time, or ``cycles`` cycles; always ends with all-off."""
        self.open_log()
        self.open_live()
        sd_notify("READY=1")
        watchdog = threading.Thread(target=self._watchdog, name="hgnc-watchdog", daemon=True)
        t0 = time.monotonic()
        self._last_tick = t0
        watchdog.start()
        k = 0
        try:
            while not self._stop.is_set():
                deadline = t0 + k * self.wall_period_s
                now = time.monotonic()
                while now < deadline and not self._stop.is_set():
                    # Idle time keeps the link drained (a flood cannot fill the socket's buffer between two cycles
                    # and push the operator's DISARM out), and a command that arrives acts at once.
                    try:
                        if self.transport.wait(deadline - now, self._stop):
                            self._take_events()
                    except Exception as exc:  # noqa: BLE001 - a broken link must not kill the loop
                        self.counters["link_errors"] += 1
                        self.transport.last_error = str(exc)
                        self._stop.wait(max(0.0, deadline - time.monotonic()))
                    now = time.monotonic()
                if self._stop.is_set():
                    break
                late = now - deadline
                if late > self.wall_period_s:  # whole periods missed: skip them, do not burst
                    missed = int(late // self.wall_period_s)
                    self.counters["cycle_slips"] += missed
                    k += missed
                    deadline = t0 + k * self.wall_period_s
                    late = now - deadline
                self.lateness_us.append(late * 1e6)
                self._last_tick = now
                self.cycle(now)
                work = time.monotonic() - now
                self.work_us.append(work * 1e6)
                for sink in (self._log, self._live):
                    if sink is not None:
                        sink.timing(now, self.mission_time_s, late * 1e6, work * 1e6)
                if work > self.wall_period_s:
                    self.counters["overruns"] += 1
                self.counters["cycles"] += 1
                sd_notify("WATCHDOG=1")
                k += 1
                if cycles is not None and self.counters["cycles"] >= cycles:
                    break
                if duration_s is not None and time.monotonic() - t0 >= duration_s:
                    break
        finally:
            self._stop.set()
            sd_notify("STOPPING=1")
            try:
                self._send(self.zero)
                self._note("shutdown: all thrusters off")
            except Exception as exc:  # noqa: BLE001 - report, the process is ending anyway
                self._note(f"shutdown: could not send all-off ({exc})")
            watchdog.join(timeout=1.0)
            self.close_log()
            self.close_live()
        return self.report()

    def open_log(self) -> None:
        """Start the flight log of ``cfg.log_path`` (``run`` does; a test driving ``cycle`` itself may)."""
        if self.cfg.log_path and self._log is None:
            # Never truncated: a restart must not wipe the log of the run before it (often the one that needs
            # reading): a CSV is appended to, an MCAP log goes to the next free name.
            self._log = open_log(self.cfg.log_path, {"robot": self.spec.robot, "policy": self.policy.describe(),
                                                     "rate_hz": f"{1.0 / self.period_s:g}"},
                                 dims=2 if self.spec.dof == 3 else 3)
            self.log_path = str(self._log.path)

    def close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def open_live(self) -> None:
        """Serve the log's topics live (``cfg.foxglove_port``; ``run`` does, after ``open_log``: the same stamps).
        A server that cannot start is noted and the flight goes on without it."""
        if self.cfg.foxglove_port is None or self._live is not None:
            return
        try:
            self._live = LiveView(self.cfg.foxglove_port, self.cfg.foxglove_host, dims=2 if self.spec.dof == 3 else 3,
                                  offset_ns=getattr(self._log, "offset_ns", None), on_error=self._note)
        except LiveViewError as exc:
            self.live_view = {"url": None, "published": 0, "dropped": 0, "error": str(exc)}
            self._note(f"live view: {exc}; the flight goes on without it")
            return
        self.live_view = self._live.report()
        self.echo(f"live view: {self._live.url} (Foxglove: Open connection, Foxglove WebSocket)")
        LOG.info("live view: %s", self._live.url)

    def close_live(self) -> None:
        if self._live is not None:
            live, self._live = self._live, None
            live.close()
            self.live_view = live.report()

    def report(self) -> dict:
        return {
            "cycles": self.counters["cycles"],
            "rate_hz": 1.0 / self.period_s,
            "time_scale": self.cfg.time_scale,
            "mission_time_s": self.mission_time_s,
            "mission_complete": self.mission_complete,
            "phase": self.phase_index,
            "counters": dict(self.counters),
            "link_counters": dict(self.transport.counters),
            "lateness_us": _percentiles(self.lateness_us),
            "work_us": _percentiles(self.work_us),
            "latency_us": _percentiles(self.latency_us),
            "state_wait_us": _percentiles(self.state_wait_us),
            "events": [{"t_s": round(t, 3), "event": e} for t, e in self.events],
            "log_path": self.log_path,
            "live_view": self._live.report() if self._live is not None else self.live_view,
        }
