"""``hypergnc run`` (the flight daemon over a link), ``hil`` (the daemon against the rig) and ``plot`` (a flight
log drawn). The links come from ``hypergnc.links.LINKS`` alone: `run` has one option per link, `hil --link` one
choice per link."""

from __future__ import annotations

import click

from hypergnc.cli.options import (
    LINK_CHOICE,
    default_bundle,
    foxglove_options,
    json_option,
    mission_arg,
    model_option,
    require,
    seed_option,
    write_json,
)
from hypergnc.links import LINKS


class _RunCommand(click.Command):
    """`hypergnc run`: one option per flight link (``LinkInfo.option``), read from ``LINKS`` when the command line
    is parsed, so a link added to the registry is flown with no edit here. Its value reaches the callback as
    ``link_<name>``."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        links = [click.Option([info.flag, f"link_{name}"], metavar=info.metavar, is_flag=info.metavar is None,
                              help=info.help) for name, info in LINKS.items()]
        return params[:1] + links + params[1:]  # after --model


@click.command("hil")
@model_option()
@click.option("--can-channel", help="--link can: a SocketCAN interface (vcan0, can0) instead of the in-process "
              "virtual bus, so candump can watch; needs --can-interface socketcan.")
@click.option("--can-interface", "can_interface", type=click.Choice(("virtual", "socketcan")), default="virtual",
              show_default=True, help="--link can: python-can interface.")
@click.option("--link", type=LINK_CHOICE, default="mavlink", show_default=True,
              help="The flight link (hypergnc.links.LINKS), its rig end on a loopback: MAVLink 2 over UDP, CAN on a "
                   "python-can virtual bus, ROS 2 (or px4_msgs) over DDS.")
@click.option("--plant", type=click.Choice(("twin", "sim")), default="twin", show_default=True,
              help="The robot on the far side: the MuJoCo twin or the torch simulator.")
@click.option("--mission", "mission_file", type=click.Path(dir_okay=False),
              help="Mission file (JSON/YAML phases; default docking -> inspection -> stabilization).")
@click.option("--fault", "faults", multiple=True, metavar="KIND:START_S:DURATION_S[:ARG]",
              help="Inject a fault (mission time): link_drop, corrupt[:fraction], delay[:seconds], "
                   "stuck_thruster[:index]. Repeatable, e.g. --fault link_drop:10:2.")
@click.option("--time-scale", type=click.FloatRange(min=0.1, max=20), default=1.0, show_default=True,
              help="Run the mission this many times faster than real time (1 = real time, as on hardware).")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=0.5, max=100), help="Loop rate [Hz] (default: spec).")
@click.option("--key", "key_file", type=click.Path(dir_okay=False), help="MAVLink signing key file (both ends).")
@seed_option
@click.option("--nominal", is_flag=True,
              help="Nominal robot (default: randomized as the policy was trained, from its spec).")
@json_option("the report")
@click.option("--log", "log_path", type=click.Path(dir_okay=False),
              help="Flight log of the daemon: FILE.mcap (a ROS 2 bag: state, command, goal, cycle, timing, events; "
                   "`hypergnc plot` draws it) or a CSV.")
@click.option("--events/--no-events", "show_log", default=True, show_default=True,
              help="Print the daemon's events as they happen.")
@foxglove_options
@click.option("--allow-unvalidated", is_flag=True,
              help="Fly mission phases whose task the bundle does not mark as validated (the report says which).")
def hil_cmd(bundle, can_channel, can_interface, link, plant, mission_file, faults, time_scale, rate_hz, key_file,
            seed, nominal, json_path,
            log_path, show_log, allow_unvalidated, foxglove_port, foxglove_host) -> None:
    """Hardware-in-the-loop: the flight daemon flies a bundle over a real link (MAVLink UDP loopback or a CAN
    virtual bus) against a simulated robot and thruster board, with optional faults; prints the daemon's events as
    they happen, then the report (task metrics, latency, loop timing, each fault's time to all-off and recovery,
    frames rejected). --foxglove serves the flight live to Foxglove, --log writes it."""
    from hypergnc.hil.harness import format_report, parse_fault, run_hil

    if foxglove_port is not None:
        require("foxglove")
    bundle = default_bundle(bundle)
    phases = mission_arg(mission_file)
    key = None
    if key_file:
        from hypergnc.links import read_key

        key = read_key(key_file)  # a missing or malformed key file: LinkConfigError, a UserError (one line)
    parsed = [parse_fault(f) for f in faults]
    if phases is None:
        from hypergnc.demo import default_phases
        from hypergnc.runtime import Policy

        phases = default_phases(Policy.load(bundle).spec, allow_unvalidated, click.echo)
    # a link that cannot be opened here raises LinkUnavailable, a UserError: one line, anything else its traceback
    result = run_hil(bundle, link, plant, phases, parsed, seed, time_scale, key, randomize=not nominal,
                     allow_unvalidated=allow_unvalidated, rate_hz=rate_hz, echo=click.echo, log_path=log_path,
                     events=show_log, foxglove_port=foxglove_port, foxglove_host=foxglove_host,
                     can_bus=(can_interface, can_channel) if link == "can" and
                     (can_channel or can_interface != "virtual") else None)
    click.echo(format_report(result))
    write_json(json_path, result)


@click.command("plot")
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, help="Folder for the PNGs.")
def plot_cmd(log, out_dir) -> None:
    """Draw a flight log (`run --log FILE.mcap`, `hil --log FILE.mcap`): trajectory with goals and obstacles,
    distance to goal and speed per mission phase with the safe cycles, thruster commands, latency and loop timing."""
    from hypergnc.logplot import plot_log

    for path in plot_log(log, out_dir):  # a LogError (a user error) names what the file lacks
        click.echo(f"wrote {path}")


@click.command("run", cls=_RunCommand)
@model_option("Bundle to fly.", required=True)
@click.option("--can-interface", type=click.Choice(("socketcan", "virtual")), default="socketcan",
              show_default=True)
@click.option("--domain", type=click.IntRange(0, 232), default=0, show_default=True, help="ROS 2 / DDS domain id.")
@click.option("--namespace", default="hypergnc", show_default=True, help="ROS 2 topic namespace NS.")
@click.option("--px4-namespace", default="", help="--px4: PX4's multi-vehicle namespace (its uXRCE-DDS client's, "
                                                  "e.g. px4_1 for /px4_1/fmu/out/vehicle_odometry); none by default.")
@click.option("--mission", "mission_file", type=click.Path(dir_okay=False), help="Mission file (JSON/YAML phases).")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=0.5, max=100), help="Loop rate [Hz] (default: spec).")
@click.option("--stale-periods", type=click.FloatRange(min=1), default=3.0, show_default=True,
              help="All thrusters off after this many periods without fresh state.")
@click.option("--key", "key_file", type=click.Path(dir_okay=False),
              help="Link key (32 bytes raw or 64 hex). MAVLink: sign out, drop unsigned commands. CAN: act only on "
                   "ground commands with a valid HGNC_COMMAND_AUTH (counter + HMAC under the loop's challenge). "
                   "ROS 2: commands only on /NS/command, authenticated (docs: hypergnc.links.ros2).")
@click.option("--system-id", type=click.IntRange(1, 255), default=1, show_default=True,
              help="This daemon's MAVLink system id: COMMAND_LONG must target it.")
@click.option("--component-id", type=click.IntRange(1, 255), default=1, show_default=True,
              help="This daemon's MAVLink component id (commands target it or 0).")
@click.option("--ground-system", "ground_systems", type=click.IntRange(1, 255), multiple=True,
              help="Accept MAVLink commands only from this system id (repeatable; default: any, with a warning).")
@click.option("--sign-state", is_flag=True,
              help="With --key: also drop unsigned or badly signed state messages (default: state may be unsigned).")
@click.option("--signing-state", type=click.Path(),
              help="MAVLink with --key: the replay state kept across restarts (default: the key file + '.state'). "
                   "CAN needs none (its challenge is new every run).")
@click.option("--new-key", is_flag=True,
              help="With --key: this key was never used, start its replay state afresh. Without it a missing, empty "
                   "or unsealed replay state refuses every ARM (a captured command could be replayed).")
@click.option("--peer", metavar="HOST:PORT",
              help="MAVLink UDP: send thruster commands and replies to this address only (default for udpin: the "
                   "sender of the last valid signed message with --key, the first accepted sender without).")
@click.option("--bundle-key", type=click.Path(exists=True, dir_okay=False),
              help="Refuse the bundle unless its manifest is signed with this key (export --sign-key).")
@click.option("--arm", is_flag=True, help="Arm at start (default: wait for an arm command).")
@click.option("--allow-unvalidated", is_flag=True,
              help="Fly tasks that the bundle marks as not validated (they failed `hypergnc eval`).")
@click.option("--duration", type=click.FloatRange(min=0), help="Stop after this many seconds (default: run on).")
@click.option("--log", "log_path", type=click.Path(dir_okay=False),
              help="Flight log, one record per cycle: FILE.mcap (a ROS 2 bag: state, command, goal, cycle, timing, "
                   "events; rosbags, ros2 bag, Foxglove and PlotJuggler open it, `hypergnc plot` draws it; never "
                   "overwritten) or a CSV (appended).")
@foxglove_options
@json_option("the final report")
def run_cmd(bundle, can_interface, domain, namespace, px4_namespace, mission_file, rate_hz,
            stale_periods, key_file, system_id, component_id, ground_systems, sign_state, signing_state, new_key,
            peer, bundle_key, arm, allow_unvalidated, duration, log_path, foxglove_port, foxglove_host,
            json_path, **links) -> None:
    """The flight daemon: fixed-rate loop, state in, thruster commands out, mission switch by command, failsafes.
    Stops on SIGTERM/SIGINT with all thrusters off. Under systemd use Type=notify and WatchdogSec
    (docs/hypergnc.service is an example)."""
    import signal

    from hypergnc.bundle import read_key_file
    from hypergnc.runtime import Policy
    from hypergnc.runtime.daemon import Daemon, DaemonCfg
    from hypergnc.runtime.events import EventPrinter

    chosen = [(LINKS[name], links.get(f"link_{name}")) for name in LINKS if links.get(f"link_{name}")]
    if len(chosen) != 1:
        raise click.UsageError("give exactly one link: " + ", ".join(i.option for i in LINKS.values()))
    ((link, target),) = chosen
    require(*link.requires)
    if foxglove_port is not None:
        require("foxglove")
    phases = mission_arg(mission_file)
    policy = Policy.load(bundle, key=read_key_file(bundle_key) if bundle_key else None)
    spec = policy.spec
    # a bad target, key or replay state (LinkConfigError) or a bus that will not open (LinkUnavailable): UserErrors
    transport = link.open(spec, target, dict(
        key_file=key_file, sign_state=sign_state, system_id=system_id, component_id=component_id,
        ground_systems=ground_systems, signing_state=signing_state, new_key=new_key, peer=peer, domain=domain,
        namespace=namespace, px4_namespace=px4_namespace, can_interface=can_interface))
    for warning in getattr(transport, "warnings", []):
        click.echo(f"warning: {warning}", err=True)
    if phases is None:
        from hypergnc.demo import default_phases

        phases = default_phases(spec, allow_unvalidated, click.echo)
    printer = EventPrinter(click.echo)  # the loop notes its events, a thread prints them: a stuck stdout stalls no loop
    daemon = Daemon(policy, transport, phases, DaemonCfg(rate_hz=rate_hz, stale_periods=stale_periods,
                                                         arm_on_start=arm, log_path=log_path,
                                                         foxglove_port=foxglove_port, foxglove_host=foxglove_host,
                                                         allow_unvalidated=allow_unvalidated),
                    echo=printer.put)
    for warning in daemon.warnings:
        click.echo(f"warning: {warning}", err=True)
    click.echo(f"{policy.describe()}; link {transport.name}; {'armed' if arm else 'waiting for an arm command'}")

    def _stop(signum, _frame):
        click.echo(f"signal {signum}: stopping")
        daemon.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        report = daemon.run(duration_s=duration)
    finally:
        transport.close()
        printer.close()
    if report.get("log_path"):
        click.echo(f"flight log: {report['log_path']}")
    live = report.get("live_view")
    if live and live["url"]:
        click.echo(f"live view: {live['published']} messages published, {live['dropped']} dropped"
                   + (f", {live['error']}" if live["error"] else ""))
    c = report["counters"]
    click.echo(f"stopped after {c.get('cycles', 0)} cycles: overruns {c.get('overruns', 0)}, slips "
               f"{c.get('cycle_slips', 0)}, safe cycles {c.get('safe_cycles', 0)}, bad states "
               f"{c.get('bad_states', 0)}, frames rejected {report['link_counters'].get('frames_rejected', 0)}")
    write_json(json_path, report)
