"""The one progress display (hypergnc/progress.py): the ETA from the timed units after the warm-up, the compile notice,
and plain lines wherever the output is not a terminal. The clock is injected: every time here is exact."""

from __future__ import annotations

import io
import math
import re

import pytest

from hypergnc.cli.train_run import Progress as TrainProgress
from hypergnc.progress import Eta, Progress, format_eta


class Clock:
    """A clock the test moves by hand."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_format_eta():
    assert format_eta(math.inf) == "?" and format_eta(math.nan) == "?"
    assert format_eta(0) == "0m00s" and format_eta(247.9) == "4m07s"
    assert format_eta(3600 + 5 * 60 + 59) == "1h05m" and format_eta(61 * 3600) == "61h00m"


def test_eta_ignores_the_compile_inflated_first_unit():
    """A 300 s first iteration (the compile) then 10 s ones: 7 iterations left are 70 s, not 7 x 320/3 s."""
    clock = Clock()
    eta = Eta(total=10, warmup=1, clock=clock)
    assert eta.remaining() == math.inf  # nothing timed yet: unknown, not a guess
    clock.t = 300.0
    eta.update(1)
    assert eta.remaining() == math.inf  # the warm-up unit only starts the timed span
    for done, t in ((2, 310.0), (3, 320.0)):
        clock.t = t
        eta.update(done)
    assert eta.timed == 2 and eta.seconds_per_unit() == 10.0
    assert eta.remaining() == 70.0
    clock.t = 390.0
    eta.update(10)
    assert eta.remaining() == 0.0


def test_eta_of_a_resumed_run_counts_from_where_it_resumed():
    clock = Clock(1000.0)
    eta = Eta(total=1526, start=1500, warmup=1, clock=clock)
    clock.t = 1200.0  # iteration 1501 compiles again in the new process
    eta.update(1501)
    clock.t = 1230.0
    eta.update(1503)
    assert eta.remaining() == (1526 - 1503) * 15.0


def test_eta_without_warmup_times_from_the_start_and_a_window_follows_the_pace():
    clock = Clock()
    eta = Eta(total=100, warmup=0, clock=clock)
    clock.t = 5.0
    eta.update(1)
    assert eta.remaining() == 99 * 5.0
    clock = Clock()
    eta = Eta(total=100, warmup=0, window=2, clock=clock)
    for done, t in ((1, 1.0), (2, 2.0), (3, 12.0), (4, 22.0)):  # the pace drops from 1 s to 10 s a unit
        clock.t = t
        eta.update(done)
    assert eta.seconds_per_unit() == 10.0 and eta.remaining() == 96 * 10.0
    with pytest.raises(ValueError):
        Eta(total=1, window=0)


def test_plain_lines_when_not_a_terminal():
    """A log file gets whole lines, the first, each ``every``-th and the last, each with its ETA, and no control
    characters (no carriage returns, no ANSI escapes)."""
    clock, out = Clock(), io.StringIO()
    p = Progress(25, "eval", every=10, stream=out, clock=clock)
    assert not p.live
    p.notice("evaluating x.pt")
    for done in range(1, 26):
        clock.t = 2.0 * done
        p.update(done, f"unit {done}")
    p.close()
    lines = out.getvalue().splitlines()
    assert lines == ["evaluating x.pt", "eval 1/25  unit 1  ETA ?", "eval 10/25  unit 10  ETA 0m30s",
                     "eval 20/25  unit 20  ETA 0m10s", "eval 25/25  unit 25  ETA 0m00s"]
    assert out.getvalue().endswith("\n") and not re.search(r"[\r\x1b]", out.getvalue())


def test_plain_lines_by_time_and_no_unit_lines_when_asked():
    clock, out = Clock(), io.StringIO()
    p = Progress(1000, "fuzz can", every=None, every_s=25.0, stream=out, clock=clock)
    for done in range(1, 1001):
        clock.t = done * 0.125  # 125 s in all: a line at the first case, one 25 s after the last line, the last
        p.update(done)
    assert [ln.split("  ")[0] for ln in out.getvalue().splitlines()] == [
        f"fuzz can {n}/1000" for n in (1, 201, 401, 601, 801, 1000)]
    out = io.StringIO()
    p = Progress(3, "bench sim", every=None, eta=False, stream=out, clock=clock)
    p.notice("[1/3] num_envs=1024: compiling, then 100 timed steps")
    p.update(1)
    p.echo("a result")
    p.update(3)
    assert out.getvalue().splitlines() == ["[1/3] num_envs=1024: compiling, then 100 timed steps", "a result"]


class _Runner:
    precision = "fp32"

    class cfg:  # noqa: N801 (the runner's config attribute)
        compile_models = True


def _record(it: int, **extra) -> dict:
    return {"iteration": it, "env_steps_per_s": 1564.2, "learning_rate": 3e-3,
            "returns": {"docking": 463.21, "track_velocities": math.nan}, **extra}


def test_training_log_keeps_its_line_format_and_notices_the_compile():
    """Not a terminal: the compile notice first, then the training log's lines (iteration 1, every 10th, the last) in
    the format docs and log readers use; the ETA from the iterations after the first (compile) one."""
    clock, out = Clock(), io.StringIO()
    p = TrainProgress(total=30, start=0, stream=out, clock=clock)
    p.notice_compile(compiled=True)
    assert out.getvalue() == ("iteration 1/30: compiling the simulator and networks: the first iteration takes "
                              "minutes; the ETA follows from the next ones\n")
    clock.t = 180.0  # the first iteration compiles: 3 min
    p(_Runner(), _record(1), 30)
    for it in range(2, 31):
        clock.t = 180.0 + 2.0 * (it - 1)
        p(_Runner(), _record(it, **({"probe": {"docking_obstacles": {"success": 0.5}}} if it == 20 else {})), 30)
    p.close()
    lines = out.getvalue().splitlines()[1:]
    assert lines[0] == "it     1/30     1,564 steps/s (fp32)  lr 3.0e-03  return: docking   463.21  ETA ?"
    # 20 iterations left at 2 s each, not at (180 + 18) / 10 s
    assert lines[1] == "it    10/30     1,564 steps/s (fp32)  lr 3.0e-03  return: docking   463.21  ETA 0m40s"
    assert lines[2].startswith("it    20/30 ") and lines[3] == "probe it 20: docking_obstacles success 0.500"
    assert lines[4].startswith("it    30/30 ") and lines[4].endswith("ETA 0m00s") and len(lines) == 5
    for line in lines[:3] + lines[4:]:
        assert re.fullmatch(r"it +\d+/\d+ +[\d,]+ steps/s \(\w+( eager)?\)  lr \S+  return: .*  ETA \S+", line)


def test_training_notice_names_an_eager_warm_up_and_a_resumed_iteration():
    out = io.StringIO()
    TrainProgress(total=1526, start=70, stream=out).notice_compile(compiled=False)
    assert out.getvalue().startswith("iteration 71/1526: first iteration (warm-up)")


def test_a_terminal_gets_the_live_display():
    pytest.importorskip("rich")
    clock, out = Clock(), Tty()
    p = Progress(4, "eval", stream=out, clock=clock)
    assert p.live  # a terminal: rich, not lines
    p.notice("evaluating x.pt")
    for done in range(1, 5):
        clock.t = 10.0 * done
        p.update(done, f"docking: seed {done}/4 done")
    assert p.eta_text() == "0m00s"
    p.echo("a result")
    p.close()
    text = out.getvalue()
    assert "a result" in text and "4/4" in text and "ETA" in text
    assert not Progress(4, "eval", stream=Tty(), terminal=False).live
