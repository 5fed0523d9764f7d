"""docs/hypergnc.service starts on a fresh machine: systemd creates what it writes (state and log folders), it runs as
its own user with the hardening options, its command line is one today's `hypergnc run` accepts and it writes the
MCAP log. Checked by parsing the unit, and with `systemd-analyze verify` / `security` where systemd is installed."""

from __future__ import annotations

import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
UNIT = ROOT / "docs" / "hypergnc.service"


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """{section: {key: [values in order]}}: systemd's syntax (comments, continuation lines, repeated keys)."""
    out: dict[str, dict[str, list[str]]] = {}
    section, pending = None, ""
    for raw in text.splitlines():
        line = pending + raw.strip() if pending else raw.strip()
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        pending = ""
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            section = line.strip("[]")
            out.setdefault(section, {})
            continue
        assert section is not None, f"key outside a section: {line!r}"
        key, _, value = line.partition("=")
        out[section].setdefault(key.strip(), []).append(value.strip())
    return out


def _service(text: str | None = None) -> dict[str, list[str]]:
    return parse_unit(text if text is not None else UNIT.read_text())["Service"]


def _run_args(service: dict[str, list[str]]) -> dict[str, str]:
    """The ExecStart's `hypergnc run` options as parsed by today's command (an unknown or stale flag fails)."""
    from hypergnc.cli import main

    argv = shlex.split(service["ExecStart"][-1])
    assert Path(argv[0]).name == "hypergnc" and argv[1] == "run", argv
    ctx = main.commands["run"].make_context("run", argv[2:])
    return {p.name: ctx.params[p.name] for p in main.commands["run"].params}


def check_unit(text: str) -> list[str]:
    """What keeps the unit from starting on a fresh machine, or from running the way its comments say."""
    s, bad = _service(text), []

    def one(key):
        return s.get(key, [None])[-1]

    if one("Type") != "notify" or not one("WatchdogSec"):
        bad.append("Type=notify with WatchdogSec (the daemon pings the watchdog every cycle)")
    if one("DynamicUser") != "yes" and one("User") in (None, "", "root", "0"):
        bad.append("a dedicated user (User= / DynamicUser=yes), not root")
    state, logs = one("StateDirectory"), one("LogsDirectory")
    if not state:
        bad.append("StateDirectory= (the signing key's replay state)")
    if not logs:
        bad.append("LogsDirectory= (the flight logs)")
    try:
        args = _run_args(s)
    except Exception as exc:  # click's UsageError / NoSuchOption: a flag today's command does not have
        return [*bad, f"ExecStart is not a command `hypergnc run` accepts: {exc}"]
    writable = [f"/var/lib/{state}/", f"/var/log/{logs}/"]
    log = args.get("log_path")
    if not log or not log.endswith(".mcap"):
        bad.append(f"--log FILE.mcap (the flight log format; got {log})")
    for name in ("log_path", "signing_state"):
        path = args.get(name)
        if path and not any(path.startswith(w) for w in writable if "None" not in w):
            bad.append(f"{name} {path} is not in the unit's StateDirectory/LogsDirectory (read-only or missing)")
    if args.get("key_file") and not args.get("signing_state"):
        bad.append("--key without --signing-state: the replay state would go next to the key (read-only)")
    if args.get("new_key"):
        bad.append("--new-key in the unit (a restart after a lost state must refuse to arm)")
    hardening = {"NoNewPrivileges": "yes", "ProtectSystem": "strict", "ProtectHome": "yes", "PrivateTmp": "yes",
                 "PrivateDevices": "yes", "ProtectKernelTunables": "yes", "ProtectKernelModules": "yes",
                 "ProtectControlGroups": "yes", "RestrictNamespaces": "yes", "LockPersonality": "yes",
                 "CapabilityBoundingSet": "", "SystemCallArchitectures": "native"}
    bad += [f"{k}={v}" for k, v in hardening.items() if one(k) != v]
    if not s.get("RestrictAddressFamilies") or not s.get("SystemCallFilter"):
        bad.append("RestrictAddressFamilies= and SystemCallFilter=")
    if one("RestrictRealtime") == "yes" and one("CPUSchedulingPolicy") in ("fifo", "rr"):
        bad.append("RestrictRealtime=yes refuses the unit's own real-time scheduling")
    return bad


def test_the_unit_starts_on_a_fresh_machine_and_is_hardened():
    assert check_unit(UNIT.read_text()) == []


def test_the_check_refuses_what_broke_the_old_unit():
    """The unit as it was (root, no folders, a CSV in a log folder nobody created) and single faults in today's."""
    old = ("[Service]\nType=notify\nExecStart=/opt/hypergnc/.venv/bin/hypergnc run --model /opt/m \\\n"
           "    --mavlink udpin:0.0.0.0:14550 --key /etc/hypergnc/mavlink.key --log /var/log/hypergnc/cycles.csv\n"
           "WatchdogSec=2s\n")
    found = "\n".join(check_unit(old))
    for what in ("dedicated user", "StateDirectory", "LogsDirectory", "FILE.mcap", "--signing-state",
                 "NoNewPrivileges"):
        assert what in found, what
    good = UNIT.read_text()
    for old_text, new_text, what in (
            ("--log /var/log/hypergnc/flight.mcap", "--log /var/log/hypergnc/flight.csv", "FILE.mcap"),
            ("--log /var/log/hypergnc/", "--log /srv/", "not in the unit's"),
            ("LogsDirectory=hypergnc\n", "", "LogsDirectory"),
            ("DynamicUser=yes\nUser=hypergnc\n", "", "dedicated user"),
            ("ProtectSystem=strict", "ProtectSystem=full", "ProtectSystem"),
            ("--mavlink udpin", "--mavlink-url udpin", "not a command")):
        assert old_text in good, old_text
        assert any(what in b for b in check_unit(good.replace(old_text, new_text))), what


def _installed(tmp_path: Path, text: str) -> Path:
    """The unit with its ExecStart pointing at this environment's hypergnc (verify checks the program exists)."""
    exe = Path(sys.executable).with_name("hypergnc")
    if not exe.exists():
        pytest.skip("no hypergnc script next to this Python (pip install -e .)")
    unit = tmp_path / "hypergnc.service"
    unit.write_text(text.replace("/opt/hypergnc/.venv/bin/hypergnc", str(exe)))
    return unit


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_accepts_the_unit(tmp_path):
    unit = _installed(tmp_path, UNIT.read_text())
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    # an unknown or misspelt key is only a warning (exit 0): any output is a failure
    assert r.returncode == 0 and not r.stdout.strip() and not r.stderr.strip(), r.stdout + r.stderr
    bad = _installed(tmp_path, UNIT.read_text().replace("PrivateTmp=yes", "PrivateTemp=yes"))
    r = subprocess.run(["systemd-analyze", "verify", str(bad)], capture_output=True, text=True, timeout=60)
    assert "PrivateTemp" in r.stdout + r.stderr


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_rates_the_unit_safe(tmp_path):
    """`systemd-analyze security` (offline) scores exposure 0-10 (--threshold in tenths): this unit 2.0 (OK), the
    unit as it was 9.6 (UNSAFE)."""
    unit = _installed(tmp_path, UNIT.read_text())
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--threshold=30", "--no-pager", str(unit)],
                       capture_output=True, text=True, timeout=60)
    if "--offline" in r.stderr and "unrecognized" in r.stderr:
        pytest.skip("systemd-analyze without --offline (systemd < 250)")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
