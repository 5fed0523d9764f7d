"""Attacks 7 and 9 (flight safety, round 3) through `hypergnc run` itself: every file the daemon opens at start (link
key, replay state, mission, log) is read with a bound and a bad one gives a clear message or a loud refusal to
arm, never a traceback or a hang."""

from __future__ import annotations

import os
import signal
import threading

import pytest
from click.testing import CliRunner
from conftest import FP

from hypergnc.cli import main
from hypergnc.hil.rig import free_udp_port


@pytest.fixture(autouse=True)
def _no_signal_handlers(monkeypatch):
    monkeypatch.setattr(signal, "signal", lambda *a: None)  # the command runs in a thread here


def _run(args, seconds=20.0):
    """`hypergnc run ...` in a thread (CliRunner): the result, or None when it hung."""
    out = {}

    def go():
        out["r"] = CliRunner().invoke(main, ["run", "--model", str(FP), *args], catch_exceptions=True)

    thread = threading.Thread(target=go, daemon=True)
    thread.start()
    thread.join(seconds)
    return out.get("r")


def _clean(result) -> bool:
    """Exited by itself, with no exception other than click's own exit."""
    return result is not None and (result.exception is None or isinstance(result.exception, SystemExit))


@pytest.mark.parametrize("content", ["1e999", '{"tx_timestamp": 1e999, "streams": {}}', "folder", "\xff\xfe"])
def test_a_corrupt_replay_state_starts_and_refuses_arm_loudly(tmp_path, content):
    """Attack 9: a state file holding 1e999, or a folder at the default KEY.state, crashed the start with a
    traceback. Now the daemon starts and says at once that it will refuse every ARM, and why."""
    key = tmp_path / "link.key"
    key.write_bytes(os.urandom(32))
    state = tmp_path / "link.key.state"
    if content == "folder":
        state.mkdir()
    else:
        state.write_text(content)
    r = _run(["--mavlink", f"udpin:127.0.0.1:{free_udp_port()}", "--key", str(key), "--duration", "0.3"])
    assert _clean(r), r and (r.output, r.exception)
    assert "ARM refused" in r.output and "--new-key" in r.output


@pytest.mark.parametrize("which", ["key", "mission", "log"])
def test_a_fifo_where_the_daemon_opens_a_file_is_refused_not_waited_on(tmp_path, which):
    """Attack 7, the daemon's other files: a FIFO as the link key or the mission blocked the start for ever (a log
    FIFO until someone read it)."""
    path = tmp_path / {"key": "link.key", "mission": "mission.json", "log": "flight.csv"}[which]
    os.mkfifo(path)
    arg = {"key": "--key", "mission": "--mission", "log": "--log"}[which]
    r = _run(["--mavlink", f"udpin:127.0.0.1:{free_udp_port()}", arg, str(path), "--duration", "0.3"],
             seconds=10.0)
    if r is None:  # unblock the hung thread before failing
        with open(path, "w" if which != "log" else "r"):
            pass
    assert r is not None, f"`hypergnc run {arg} FIFO` hung"
    assert _clean(r) and r.exit_code != 0 and "regular file" in r.output, (r.output, r.exception)
