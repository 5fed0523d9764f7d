"""The ``hypergnc`` command line: one click group, one module per command group (``train``: train, eval, export;
``flight``: run, hil, plot; ``bench``; ``twin``; ``misc``: verify, demo), the options they share in ``options``.
Each command is a thin wrapper over the module that owns its behaviour; heavy packages are imported inside commands.

Errors: a ``hypergnc.errors.UserError`` (a bad bundle, mission, config, checkpoint...) and click's own errors are
printed as one line (exit 1, usage errors 2); any other exception is a fault in the code and shows its traceback. A
missing optional package names the extra that installs it.
"""

from __future__ import annotations

import click

from hypergnc import __version__
from hypergnc.cli import bench, flight, misc, train, twin
from hypergnc.cli.options import RECIPE_CHOICE
from hypergnc.errors import UserError

# The optional packages the commands import, by top-level module: (distribution, the extra in pyproject.toml that
# installs it). A command that needs a missing one says which extra to install instead of printing a traceback.
EXTRAS = {
    "torch": ("torch", "train"), "rsl_rl": ("rsl-rl-lib", "train"), "tensordict": ("rsl-rl-lib", "train"),
    "tensorboard": ("tensorboard", "train"), "rich": ("rich", "train"),
    "onnx": ("onnx", "export"), "onnxruntime": ("onnxruntime", "export"),
    "mujoco": ("mujoco", "twin"), "gymnasium": ("gymnasium", "twin"), "imageio": ("imageio", "twin"),
    "pymavlink": ("pymavlink", "flight"), "can": ("python-can", "flight"), "cantools": ("cantools", "flight"),
    "mcap": ("mcap", "log"), "matplotlib": ("matplotlib", "log"), "cyclonedds": ("cyclonedds", "ros2"),
    "foxglove": ("foxglove-sdk", "live"),
}


def missing_extra(module: str, command: str | None = None) -> click.ClickException:
    """The error for a command run without the extra that installs ``module``."""
    dist, extra = EXTRAS[module]
    what = f"`hypergnc {command}`" if command else "this command"
    return click.ClickException(f"{what} needs {dist}, which the '{extra}' extra installs: "
                                f"pip install 'hypergnc[{extra}]'")


class _Main(click.Group):
    def parse_args(self, ctx, args):
        ctx.meta["hypergnc.argv"] = list(args)
        return super().parse_args(ctx, args)

    def _command_path(self, ctx) -> str:
        """The command's words (``twin run``) from the arguments, for the message."""
        words, cmd = [], self
        for arg in ctx.meta.get("hypergnc.argv", []):
            if isinstance(cmd, click.Group) and arg in cmd.commands:
                words.append(arg)
                cmd = cmd.commands[arg]
        return " ".join(words) or None

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except UserError as exc:  # what the user gave is wrong: one line, exit 1 (anything else keeps its traceback)
            raise click.ClickException(str(exc)) from None
        except ModuleNotFoundError as exc:
            top = (exc.name or "").split(".")[0]
            if top not in EXTRAS:
                raise
            raise missing_extra(top, self._command_path(ctx)) from None
        except (ImportError, RuntimeError) as exc:  # a module's own "needs X (pip install hypergnc[extra])"
            if "pip install hypergnc[" not in str(exc):
                raise
            raise click.ClickException(str(exc)) from None


@click.group(cls=_Main, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="hypergnc")
@click.option("--log-level", type=click.Choice(("debug", "info", "warning", "error")), default=None,
              help="Python logging of the hypergnc.* loggers to stderr (the daemon's events: info; failsafes: "
                   "warning), as journald expects (no timestamps under systemd).")
def main(log_level) -> None:
    """hypergnc: train one hypernetwork policy for many GNC tasks on thruster-driven space robots, export it to a
    verified static bundle, and fly it (runtime daemon, MAVLink/CAN bridges, MuJoCo twin).

    Robots: intball2 (6-DOF free flyer, 8 propellers) and floating_platform (3-DOF air bearing, 8 binary thrusters).
    """
    if log_level:
        import logging
        import os

        fmt = "%(levelname)s %(name)s: %(message)s" if os.environ.get("INVOCATION_ID") else \
            "%(asctime)s %(levelname)s %(name)s: %(message)s"
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter(fmt))
        root = logging.getLogger("hypergnc")
        root.addHandler(handler)
        root.setLevel(log_level.upper())


for _command in (train.train, train.eval_cmd, train.export_cmd, flight.run_cmd, flight.hil_cmd, flight.plot_cmd,
                 bench.bench, twin.twin, misc.verify_cmd, misc.demo):
    main.add_command(_command)

__all__ = ["EXTRAS", "RECIPE_CHOICE", "main", "missing_extra"]
