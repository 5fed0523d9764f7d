"""Hardware-in-the-loop harness: the daemon flies a bundle over a real link against a simulated robot + board.

The plant (torch simulator or MuJoCo twin) plays the robot and its thruster board on the far side of a MAVLink UDP
loopback link or a python-can virtual bus; the daemon (``hypergnc.runtime.daemon``) runs in its own thread exactly
as on the flight computer. The harness arms it over the link, flies the mission, injects faults, and reports.

Faults (``KIND:START_S:DURATION_S[:ARG]``, mission time):

- ``link_drop``: nothing crosses the link either way (the board's time-to-live turns the thrusters off);
- ``corrupt``: the state frames are damaged (ARG: the fraction damaged, default 1), the daemon drops them;
- ``delay``: the state frames arrive ARG seconds late (default 1.0);
- ``stuck_thruster``: thruster ARG (default 0) is stuck open in the plant; the loop has to fly against it.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hypergnc.errors import UserError
from hypergnc.runtime.events import EventPrinter
from hypergnc.runtime.mission import phase_result
from hypergnc.tasks import PHASE_WINDOW_S, TASKS, hold_pose_phase

FAULT_KINDS = ("link_drop", "corrupt", "delay", "stuck_thruster")
# The plant is stepped on the wall clock (scaled); one that cannot step that fast falls behind it, and then the daemon
# (whose mission runs on the wall clock) flies a robot slower than real time: its figures do not show real-time
# flight. Below this share of real time the report says so (plant_realtime) and mission_ok is withheld.
PLANT_REALTIME_MIN = 0.9
# mission_ok: what a phase's end (the median over its last PHASE_WINDOW_S) must meet is each task's
# TaskInfo.phase_tolerance (hypergnc/tasks/)


class HilError(UserError, ValueError):
    pass


@dataclass
class Fault:
    kind: str
    start_s: float
    duration_s: float
    arg: float | None = None

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s

    def text(self) -> str:
        return f"{self.kind}:{self.start_s:g}:{self.duration_s:g}" + ("" if self.arg is None else f":{self.arg:g}")


def parse_fault(text: str, num_thrusters: int | None = None) -> Fault:
    parts = text.split(":")
    if len(parts) not in (3, 4):
        raise HilError(f"fault {text!r}: expected KIND:START_S:DURATION_S[:ARG], e.g. link_drop:10:2")
    kind = parts[0]
    if kind not in FAULT_KINDS:
        raise HilError(f"fault {text!r}: kind must be one of {', '.join(FAULT_KINDS)}")
    try:
        nums = [float(p) for p in parts[1:]]
    except ValueError:
        raise HilError(f"fault {text!r}: START_S, DURATION_S and ARG must be numbers") from None
    if not all(math.isfinite(x) for x in nums) or nums[0] < 0 or nums[1] <= 0:
        raise HilError(f"fault {text!r}: START_S must be >= 0 and DURATION_S > 0")
    arg = nums[2] if len(nums) == 3 else None
    if kind == "corrupt" and arg is not None and not 0 < arg <= 1:
        raise HilError(f"fault {text!r}: the corrupted fraction must be in (0, 1]")
    if kind == "delay" and arg is not None and arg <= 0:
        raise HilError(f"fault {text!r}: the delay must be > 0 s")
    if kind == "stuck_thruster" and arg is not None:
        if arg != int(arg) or (num_thrusters is not None and not 0 <= arg < num_thrusters):
            raise HilError(f"fault {text!r}: the thruster index must be an integer in [0, {num_thrusters})")
    return Fault(kind, nums[0], nums[1], arg)


def _open(link: str, spec, key, can_bus=None, link_options: dict | None = None):
    from hypergnc.hil.rig import open_pair
    from hypergnc.links import LINKS

    if link not in LINKS:
        raise HilError(f"link must be one of {', '.join(LINKS)}, got {link!r}")
    options = dict(link_options or {})
    if can_bus is not None:
        if link != "can":
            raise HilError("a CAN bus (--can-channel / --can-interface) is for --link can")
        interface, channel = can_bus
        if interface == "socketcan" and not channel:
            raise HilError("--can-interface socketcan needs --can-channel (e.g. vcan0)")
        options.update(interface=interface, channel=channel)
    return open_pair(link, spec, key, clock_synced=True, **options)


def _goal_error(mission, pos) -> float | None:
    return TASKS[mission.task].goal_error(mission, pos)


def run_hil(bundle: str | Path, link: str = "mavlink", plant: str = "sim", phases_raw: list[dict] | None = None,
            faults: list[Fault] | None = None, seed: int = 0, time_scale: float = 1.0, key: bytes | None = None,
            randomize: bool = True, rate_hz: float | None = None, echo=print,
            allow_unvalidated: bool = False, log_path: str | None = None, can_bus: tuple | None = None,
            events: bool = True, foxglove_port: int | None = None, foxglove_host: str = "127.0.0.1",
            link_options: dict | None = None) -> dict:
    """``can_bus``: (interface, channel) for ``link="can"`` on a real bus (``("socketcan", "vcan0")``, so candump
    can watch); default the in-process virtual bus. ``link_options``: for the link's rig pair (``ned=True``: the
    MAVLink plant sends PX4's NED odometry). ``events``: the daemon's events go to ``echo`` as they happen
    (indented); the report's ``log`` holds them all. ``foxglove_port``: serve the flight log's topics live
    (``hypergnc.runtime.liveview``)."""
    from hypergnc.hil.plant import PLANT_DT, make_plant
    from hypergnc.randomization import bundle_randomization
    from hypergnc.runtime import Policy
    from hypergnc.runtime.daemon import Daemon, DaemonCfg, _percentiles

    faults = list(faults or [])
    policy = Policy.load(bundle)
    spec = policy.spec
    # State at 20 Hz (4x the 5 Hz loop); at faster loops, at the physics rate (60 Hz).
    plant_dt = PLANT_DT if not rate_hz or rate_hz <= 10 else 1.0 / 60.0
    # The plant is randomized as the policy was trained (the bundle's spec); --nominal turns it off.
    dr = bundle_randomization(bundle) if randomize else False
    robot_plant = make_plant(plant, spec.robot, seed, dr, plant_dt)
    transport, lk = _open(link, spec, key, can_bus, link_options)
    try:
        daemon = Daemon(policy, transport, phases_raw, DaemonCfg(time_scale=time_scale, rate_hz=rate_hz,
                                                                 allow_unvalidated=allow_unvalidated,
                                                                 log_path=log_path, foxglove_port=foxglove_port,
                                                                 foxglove_host=foxglove_host))
    except Exception:
        transport.close()
        lk.close()
        raise
    total_s = sum(p.duration_s for p in daemon.phases)
    echo(f"hil: {policy.describe()}")
    echo(f"hil: link {link}, plant {plant}, mission {' -> '.join(p.mission.task for p in daemon.phases)} "
         f"({total_s:.0f} s), time scale {time_scale:g}x, faults: {', '.join(f.text() for f in faults) or 'none'}")
    log_lines = []
    printer = EventPrinter(echo, prefix="  ") if events else None

    def _event(line: str) -> None:
        log_lines.append(line)
        if printer is not None:
            printer.put(line)

    daemon.echo = _event
    thread = threading.Thread(target=daemon.run, name="hgnc-daemon", daemon=True)
    thread.start()

    dt = robot_plant.dt
    wall_dt = dt / time_scale
    delayed: collections.deque = collections.deque()
    rng = np.random.default_rng(seed)
    trace = []  # (t, outputs all off, safe at the plant side, daemon safe reason, armed, goal error, speed)
    phase_results = []
    window: collections.deque = collections.deque(maxlen=max(1, round(PHASE_WINDOW_S / dt)))  # the phase's last 1 s
    seen_phase, seen_mission = daemon.phase_index, daemon.mission
    armed_at = None
    t_arm = None
    t0 = time.monotonic()
    k = 0
    states_sent = 0  # by the plant: what the daemon's link should have read
    try:
        while True:
            t = k * dt  # plant (mission) time since start
            deadline = t0 + k * wall_dt
            now = time.monotonic()
            if now < deadline:
                time.sleep(deadline - now)
            if t_arm is None and daemon.armed:
                t_arm = t
            mission_t = -1.0 if t_arm is None else t - t_arm  # the mission clock starts when the daemon arms
            active = [f for f in faults if f.active(mission_t)]
            down = any(f.kind == "link_drop" for f in active)
            robot_plant.stuck = {int(f.arg or 0): 1.0 for f in active if f.kind == "stuck_thruster"}
            if down:
                lk.drain()
            lk.advance(t)  # link down: only the board's own time-to-live runs
            if t_arm is None and not down and k >= 2 and (armed_at is None or t - armed_at >= 0.2):
                lk.arm()  # repeated until the daemon has armed: a datagram sent before the link is up is lost
                armed_at = t
            out = lk.outputs()
            robot_plant.step(out)
            state = robot_plant.state()
            corrupt = any(f.kind == "corrupt" and rng.random() < (f.arg or 1.0) for f in active)
            delay = max([f.arg or 1.0 for f in active if f.kind == "delay"], default=0.0)
            if not down:
                quat = robot_plant.quat()
                if delay > 0 or delayed:  # sent late with the time it was measured (where the link carries one)
                    delayed.append((t + delay, state, quat, corrupt, time.monotonic()))
                    while delayed and delayed[0][0] <= t:
                        _, s_, q_, c_, t_meas = delayed.popleft()
                        lk.send_plant_state(s_, q_, c_, t_measured=t_meas)
                        states_sent += 1
                else:
                    lk.send_plant_state(state, quat, corrupt)
                    states_sent += 1
            # Phase bookkeeping (the daemon runs the mission; we read what it is doing).
            if daemon.phase_index != seen_phase:
                phase_results.append(phase_result(spec.dof, seen_mission, list(window) + [state])
                                     | {"phase": seen_phase + 1})
                seen_phase = daemon.phase_index
                window.clear()
            window.append(state)
            seen_mission = daemon.mission
            plant_safe = lk.gone_safe() or daemon.safe_reason is not None
            trace.append((mission_t, not out.any(), plant_safe, daemon.safe_reason, daemon.armed,
                          _goal_error(daemon.mission, state[0]), float(np.linalg.norm(state[2]))))
            k += 1
            wall_s = time.monotonic() - t0
            if daemon.mission_complete or t > total_s + 10.0:
                break
            if not thread.is_alive():
                raise HilError("the daemon stopped during the mission")
    finally:
        daemon.stop()
        thread.join(timeout=5.0)
        if printer is not None:
            printer.close()
        final_state = robot_plant.state()
        lk_counters = dict(transport.counters)
        roundtrip = lk.roundtrip_us()
        transport.close()
        lk.close()
    if not phase_results or phase_results[-1]["phase"] != daemon.phase_index + 1:
        # The loop's last state is already in the window (the plant is stepped only in the loop): the final read
        # is used alone only when the phase never saw a state.
        phase_results.append(phase_result(spec.dof, daemon.mission, list(window) or [final_state])
                             | {"phase": daemon.phase_index + 1})

    fault_reports = [_fault_report(f, trace) for f in faults]
    report = daemon.report()
    # how much of the (scaled) wall clock the plant's own clock covered: 1.0 when it kept up
    realtime = round(min(1.0, k * dt / max(wall_s * time_scale, 1e-9)), 3) if k else 0.0
    frames_rejected = int(lk_counters.get("frames_rejected", 0)) + int(report["counters"].get("bad_states", 0))
    mission_ok = bool(report["mission_complete"] and all(p["ok"] for p in phase_results)
                      and all(f["ended_safe"] and f["recovered"] for f in fault_reports))
    plant_kept_up = realtime >= PLANT_REALTIME_MIN
    result = {
        "mission_ok": mission_ok and plant_kept_up,
        "mission_flown_ok": mission_ok,  # the phases and faults alone, whether or not the plant kept real time
        "plant_realtime": realtime,
        "plant_kept_up": plant_kept_up,
        "link": link,
        "plant": plant,
        "bundle": str(bundle),
        "time_scale": time_scale,
        "metrics": {"phases": phase_results},
        "unvalidated_tasks": sorted(t.name for t in policy.spec.tasks if t.validated is not True),
        "latency_us": report["latency_us"],
        "state_wait_us": report["state_wait_us"],
        "link_roundtrip_us": _percentiles(roundtrip) if roundtrip else None,
        "loop_lateness_us": report["lateness_us"],
        "loop_work_us": report["work_us"],
        "faults": fault_reports,
        "frames_rejected": frames_rejected,
        "states_sent": states_sent,
        "daemon": {k: v for k, v in report.items() if k not in ("latency_us", "state_wait_us", "lateness_us",
                                                                 "work_us")},
        "link_counters": lk_counters,
        "log": log_lines,
    }
    return result


def _fault_report(f: Fault, trace) -> dict:
    during = [r for r in trace if f.start_s <= r[0] < f.end_s + 5.0]
    after = [r for r in trace if f.end_s <= r[0] <= f.end_s + 5.0]
    out = {"kind": f.kind, "start_s": f.start_s, "duration_s": f.duration_s, "arg": f.arg}
    if f.kind == "stuck_thruster":
        # The loop cannot switch a stuck valve off: it flies against it. Safe = the speed stays bounded and the loop
        # stays in control; recovered = within 15 s of the fault's end the robot is back within 15 cm of its goal.
        start = next((r for r in trace if r[0] >= f.start_s), None)
        back = [r for r in trace if f.end_s <= r[0] <= f.end_s + 15.0 and r[5] is not None]
        e0 = start[5] if start else None
        e1 = min((r[5] for r in back), default=None)
        max_speed = max((r[6] for r in during), default=0.0)
        out.update(time_to_safe_s=None, max_speed_mps=max_speed, goal_error_at_start_m=e0,
                   goal_error_after_m=e1, ended_safe=bool(max_speed < 1.0),
                   recovered=bool(e1 is not None and e1 <= 0.15))
        return out
    t_safe = next((r[0] for r in during if r[0] >= f.start_s and r[1] and r[2]), None)
    resumed = next((r[0] for r in after if r[4] and r[3] is None), None)
    out.update(time_to_safe_s=None if t_safe is None else round(t_safe - f.start_s, 3),
               recovery_s=None if resumed is None else round(resumed - f.end_s, 3),
               ended_safe=t_safe is not None, recovered=resumed is not None)
    if f.kind == "delay" and t_safe is None:
        out["note"] = "the delayed states were flown (the link gives no way to tell their age)"
    return out


def format_report(r: dict) -> str:
    lines = [f"HIL report: {r['link']} link, {r['plant']} plant, {r['bundle']}"]
    for p in r["metrics"]["phases"]:
        vals = ", ".join(f"{k} {p[k]:.3f}" for k in ("e_p", "e_o", "e_v", "e_w") if k in p)
        if "goals" in p:
            vals = f"goals {p['goals_reached']}/{p['goals']}, " + vals
        flag = "  (not validated in this bundle: flown with --allow-unvalidated)" \
            if p["task"] in r.get("unvalidated_tasks", ()) else ""
        lines.append(f"  phase {p['phase']} {p['task']:20s} {vals}  {'ok' if p['ok'] else 'NOT MET'}{flag}")

    def pct(d):
        return "n/a" if not d or d.get("p50") is None else f"p50 {d['p50']:.0f}  p99 {d['p99']:.0f}  max {d['max']:.0f}"

    lines.append(f"  state-to-command latency (state in hand -> command sent) [us]: {pct(r['latency_us'])}")
    if r.get("state_wait_us"):
        lines.append(f"  state wait for the loop's tick (its phase against the plant's, not the link) [us]: "
                     f"{pct(r['state_wait_us'])}")
    if r.get("link_roundtrip_us"):
        lines.append(f"  link round trip (state sent -> command back) [us]: {pct(r['link_roundtrip_us'])}")
    lines.append(f"  loop lateness [us]: {pct(r['loop_lateness_us'])}   work [us]: {pct(r['loop_work_us'])}")
    c = r["daemon"]["counters"]
    lines.append(f"  cycles {c.get('cycles', 0)}, overruns {c.get('overruns', 0)}, slips {c.get('cycle_slips', 0)}, "
                 f"safe cycles {c.get('safe_cycles', 0)}, frames rejected {r['frames_rejected']}")
    for f in r["faults"]:
        if f["kind"] == "stuck_thruster":
            lines.append(f"  fault {f['kind']} at {f['start_s']:g} s for {f['duration_s']:g} s: flown against, "
                         f"max speed {f['max_speed_mps']:.3f} m/s, goal error at start "
                         f"{f['goal_error_at_start_m'] or 0:.3f} m, best within 15 s after "
                         f"{f['goal_error_after_m'] or 0:.3f} m, recovered {f['recovered']}")
        else:
            tts = "never" if f["time_to_safe_s"] is None else f"{f['time_to_safe_s']:.2f} s"
            rec = "no" if not f["recovered"] else f"{f['recovery_s']:.2f} s after"
            lines.append(f"  fault {f['kind']} at {f['start_s']:g} s for {f['duration_s']:g} s: all-off after {tts}, "
                         f"recovered {rec}" + (f" ({f['note']})" if f.get("note") else ""))
    if not r.get("plant_kept_up", True):
        lines.append(f"  WARNING: the plant kept only {100 * r['plant_realtime']:.0f}% of real time "
                     f"(x{r['time_scale']:g}): this machine cannot step it that fast, so these figures do not "
                     f"show real-time flight; "
                     f"run again with a lower --time-scale")
    lines.append(f"  mission_ok: {r['mission_ok']}")
    return "\n".join(lines)


def run_link_bench(bundle: str | Path, link: str = "mavlink", rate_hz: float = 50.0, seconds: float = 60.0,
                   state_hz: float = 100.0, echo=print) -> dict:
    """The daemon alone over a real link: a light state pump (a held state with a little noise, ``state_hz``)
    instead of a physics plant, so the figures are the daemon's and the link's, not the plant's."""
    from hypergnc.runtime import Policy
    from hypergnc.runtime.daemon import Daemon, DaemonCfg, _percentiles

    policy = Policy.load(bundle)
    spec = policy.spec
    d = 3 if spec.dof == 6 else 2
    goal = [0.3] * d
    phase = hold_pose_phase(spec.dof, goal, seconds + 10)
    transport, lk = _open(link, spec, None)
    daemon = Daemon(policy, transport, [phase], DaemonCfg(rate_hz=rate_hz, arm_on_start=True))
    thread = threading.Thread(target=daemon.run, kwargs={"duration_s": seconds}, name="hgnc-daemon", daemon=True)
    echo(f"bench link: {link}, loop {rate_hz:g} Hz, state {state_hz:g} Hz, {seconds:g} s, {policy.describe()}")
    rng = np.random.default_rng(0)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    thread.start()
    t0 = time.monotonic()
    k = 0
    transport.send_status({"armed": True, "command": np.zeros(spec.action.num_thrusters)})
    while thread.is_alive():
        deadline = t0 + k / state_hz
        now = time.monotonic()
        if now < deadline:
            time.sleep(deadline - now)
        pos = np.zeros(d) + rng.normal(0, 0.01, d)
        state = (pos, 0.0, rng.normal(0, 0.005, d), rng.normal(0, 0.005, 3 if d == 3 else 1))
        lk.send_plant_state(state, quat, False)
        lk.advance(time.monotonic())
        k += 1
    thread.join()
    roundtrip = lk.roundtrip_us()
    report = daemon.report()
    transport.close()
    lk.close()
    return {"link": link, "rate_hz": rate_hz, "state_hz": state_hz, "seconds": seconds,
            "latency_us": report["latency_us"], "state_wait_us": report["state_wait_us"],
            "link_roundtrip_us": _percentiles(roundtrip) if roundtrip else None,
            "loop_lateness_us": report["lateness_us"], "loop_work_us": report["work_us"],
            "counters": report["counters"]}
