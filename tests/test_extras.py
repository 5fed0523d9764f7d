"""Installs with fewer extras: every command run without the extra it needs says which one to install (no
traceback), the `flight` extra is exactly what the flight daemon needs, and the extras named in the messages are
pyproject.toml's."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import click
import pytest

from hypergnc.cli import EXTRAS, main

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parent.parent
FP = "models/floating_platform/bundle"
OPTIONAL = sorted(EXTRAS)  # every optional top-level module the commands import

BLOCKER = """
import sys
BLOCK = set(sys.argv[1].split(",")) - {""}
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Block())
from hypergnc.cli import main
main(sys.argv[2:], prog_name="hypergnc")
"""


def hypergnc(args: list[str], blocked, timeout=120) -> subprocess.CompletedProcess:
    """``hypergnc ARGS`` in a fresh interpreter where the ``blocked`` modules cannot be imported (as if their
    extras were not installed)."""
    return subprocess.run([sys.executable, "-c", BLOCKER, ",".join(blocked), *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


def _extras() -> dict[str, set[str]]:
    """pyproject.toml's extras as distribution names, with hypergnc[...] references resolved."""
    raw = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]

    def names(extra, seen=()):
        out = set()
        for req in raw[extra]:
            m = re.match(r"hypergnc\[([\w,]+)\]", req)
            if m:
                for e in m.group(1).split(","):
                    out |= names(e, (*seen, extra))
            else:
                out.add(re.split(r"[<>=!~\[ ;]", req, maxsplit=1)[0].lower())
        return out

    return {e: names(e) for e in raw}


def test_every_extra_named_installs_its_package():
    extras = _extras()
    for module, (dist, extra) in EXTRAS.items():
        assert dist in extras[extra], f"{module}: the '{extra}' extra does not install {dist}"
    assert extras["hil"] >= extras["flight"]  # the links' own messages name `hil`


# Each command with arguments that get it past its own checks, and the extra it must name on a bare install
# (numpy, click and pyyaml only); None: it works there.
COMMANDS = {
    "train": (["train", "--iterations", "1", "--run-dir", "{tmp}/run"], "train"),
    "eval": (["eval", "models/intball2/checkpoint.pt"], "train"),
    "export": (["export", "models/intball2/checkpoint.pt", "--out", "{tmp}/b"], "train"),
    "verify": (["verify", FP], None),
    "bench sim": (["bench", "sim", "--robot", "intball2"], "train"),
    "bench env": (["bench", "env", "--robot", "intball2"], "train"),
    "bench train": (["bench", "train", "--robot", "intball2"], "train"),
    "bench runtime": (["bench", "runtime", FP, "--calls", "100", "--no-torch"], None),
    "bench fuzz": (["bench", "fuzz", "--cases", "3", "--interface", "mavlink"], "hil"),
    "bench link": (["bench", "link"], "hil"),
    "demo": (["demo"], "train"),
    "hil": (["hil"], "twin"),
    "plot": (["plot", "{tmp}/none.mcap", "--out", "{tmp}/p"], "log"),
    "run": (["run", "--model", FP, "--mavlink", "udpin:127.0.0.1:0"], "flight"),
    "twin xml": (["twin", "xml", "--robot", "intball2", "--out", "{tmp}/a.xml"], None),
    "twin run": (["twin", "run", "--task", "docking", "--episodes", "1"], "train"),
    "twin compare": (["twin", "compare", "--robot", "intball2"], "train"),
}


def _leaf_commands(cmd=main, path=()):
    if isinstance(cmd, click.Group):
        for name, sub in cmd.commands.items():
            yield from _leaf_commands(sub, (*path, name))
    else:
        yield " ".join(path)


def test_every_command_is_checked_on_a_bare_install():
    assert set(_leaf_commands()) == set(COMMANDS)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_command_without_its_extra_names_the_extra(command, tmp_path):
    args, extra = COMMANDS[command]
    r = hypergnc([a.format(tmp=tmp_path) for a in args], OPTIONAL)
    out = r.stdout + r.stderr
    assert "Traceback" not in out, out[-3000:]
    if extra is None:
        assert r.returncode == 0, out[-3000:]
    else:
        named = re.findall(r"pip install '?hypergnc\[(\w+)\]", out)
        assert r.returncode == 1 and named == [extra], out[-3000:]


def _flight_modules() -> list[str]:
    flight = _extras()["flight"]
    return sorted(m for m, (dist, _) in EXTRAS.items() if dist in flight)


def _fly(tmp_path, link_args, blocked):
    tmp_path.mkdir(exist_ok=True)
    log = tmp_path / "flight.mcap"
    r = hypergnc(["run", "--model", FP, *link_args, "--duration", "0.6", "--log", str(log)], blocked)
    return r, log


LINKS = {"mavlink": ["--mavlink", "udpin:127.0.0.1:0"], "can": ["--can", "hgnc-test", "--can-interface", "virtual"]}


@pytest.mark.parametrize("link", sorted(LINKS))
def test_the_flight_extra_is_what_the_daemon_needs(link, tmp_path):
    """With only the flight extra's packages (no torch, onnx, mujoco, matplotlib, DDS) the daemon flies over MAVLink
    and CAN and writes its MCAP log; without any one of them, one of the two cannot, and says which extra to
    install."""
    flight = _flight_modules()
    assert set(flight) == {"pymavlink", "can", "cantools", "mcap"}
    others = [m for m in OPTIONAL if m not in flight]
    r, log = _fly(tmp_path, LINKS[link], others)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    assert log.exists() and log.stat().st_size > 0
    assert "left out: stabilization" in r.stdout  # the default mission names the phase it does not fly
    needed = {"mavlink": ["pymavlink", "mcap"], "can": ["can", "cantools", "mcap"]}[link]
    for module in needed:
        r, _ = _fly(tmp_path / module, LINKS[link], [*others, module])
        out = r.stdout + r.stderr
        assert r.returncode != 0 and "Traceback" not in out and "pip install" in out, (module, out[-2000:])


@pytest.mark.parametrize("command", [["run", "--model", FP, "--mavlink", "udpin:127.0.0.1:0", "--duration", "0.1"],
                                     ["hil", "--plant", "sim"]])
def test_the_live_view_without_its_extra_names_it(command):
    """`run --foxglove` / `hil --foxglove` without foxglove-sdk: the 'live' extra is named before anything flies."""
    r = hypergnc([*command, "--foxglove"], ["foxglove"])
    out = r.stdout + r.stderr
    assert r.returncode == 1 and "Traceback" not in out, out[-3000:]
    assert re.findall(r"pip install '?hypergnc\[(\w+)\]", out) == ["live"], out[-3000:]
