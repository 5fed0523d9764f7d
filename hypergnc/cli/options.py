"""What the commands share: the options that recur (defined once here), choices read from the registries where
they are defined, and the small helpers every command group uses (JSON out, the bundle argument, the mission file).

Only torch-free modules are imported at the top, so ``hypergnc --help`` and every command's ``--help`` load no
torch: the registries read here (``ROBOTS``, ``TASKS``, ``LINKS``, ``train.methods.METHODS``, ``train.recipes.
RECIPES``) are all torch-free.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

import click

from hypergnc.links import LINKS
from hypergnc.robots import DEFAULT_ROBOT, ROBOTS
from hypergnc.spec import EMBEDDING_DIMS
from hypergnc.tasks import TASKS
from hypergnc.train.methods import METHODS
from hypergnc.train.recipes import RECIPES


class RegistryChoice(click.Choice):
    """A name of a registry (a dict), read when the command line is parsed: an entry added to the registry (a new
    link, task, method or recipe) is a choice with no edit here."""

    def __init__(self, registry: Mapping) -> None:
        self.registry = registry
        super().__init__(tuple(registry))

    @property
    def choices(self):
        return tuple(self.registry)

    @choices.setter
    def choices(self, _value) -> None:
        pass


ROBOT_CHOICE = RegistryChoice(ROBOTS)
TASK_CHOICE = RegistryChoice(TASKS)  # the registry in hypergnc/tasks/ (torch-free)
METHOD_CHOICE = RegistryChoice(METHODS)
RECIPE_CHOICE = RegistryChoice(RECIPES)
LINK_CHOICE = RegistryChoice(LINKS)


def robot_option(default: str | None = None, help: str | None = None):
    """--robot: required when there is no ``default`` (a command about one robot must be told which)."""
    return click.option("--robot", type=ROBOT_CHOICE, required=default is None, default=default,
                        show_default=default is not None, help=help)


def task_option(help: str):
    return click.option("--task", type=TASK_CHOICE, help=help)


def seed_option(f):
    return click.option("--seed", type=int, default=0, show_default=True)(f)


def device_option(help: str | None = None):
    return click.option("--device", default="cpu", show_default=True, help=help)


def json_option(what: str, writable: bool = False):
    """--json FILE: write ``what`` (the command's figures, metrics or report) as JSON."""
    return click.option("--json", "json_path", type=click.Path(dir_okay=False, writable=writable),
                        help=f"Write {what} as JSON.")


MODEL_HELP = "a bundle folder, or a model folder (models/ROBOT) holding one in bundle/"


def model_option(help: str = "Bundle to fly (default: the shipped Floating Platform policy).", required=False):
    """--model BUNDLE, the bundle a command flies or measures: everywhere a bundle or a model folder holding one
    (``bundle.bundle_dir``); its value reaches the command as ``bundle``."""
    return click.option("--model", "bundle", type=click.Path(file_okay=False), required=required, metavar="BUNDLE",
                        help=f"{help} BUNDLE: {MODEL_HELP}.")


def bundle_argument_and_model(f):
    """BUNDLE as an argument or as --model (the name every other command uses); ``bundle_arg`` takes one of them."""
    f = click.option("--model", "model", type=click.Path(file_okay=False), metavar="BUNDLE",
                     help=f"The bundle, as BUNDLE ({MODEL_HELP}).")(f)
    return click.argument("bundle", required=False, type=click.Path(file_okay=False))(f)


def foxglove_options(f):
    """--foxglove [PORT] and --foxglove-host, the live view (``hypergnc.runtime.liveview``) of `run` and `hil`."""
    f = click.option("--foxglove-host", default="127.0.0.1", show_default=True,
                     help="The live view's address (0.0.0.0: every interface; anyone who reaches it can watch, "
                          "no one can send).")(f)
    return click.option("--foxglove", "foxglove_port", type=click.IntRange(0, 65535), is_flag=False,
                        flag_value=8765, default=None, metavar="[PORT]",
                        help="Serve the flight log's topics live over the Foxglove WebSocket protocol (Foxglove: "
                             "Open connection, ws://HOST:PORT) on PORT (default 8765; 0: any free port). A server "
                             "that cannot start is reported and the flight goes on; needs the 'live' extra.")(f)


EMBEDDING_METAVAR = ",".join(EMBEDDING_DIMS)


def parse_embedding(text: str | None):
    """``--embedding`` text: one number per embedding dimension (``spec.EMBEDDING_DIMS``), comma-separated."""
    if text is None:
        return None
    n = len(EMBEDDING_DIMS)
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise click.BadParameter(f"{text!r}: expected {n} comma-separated numbers, e.g. 1,1,0,1,0") from None
    if len(values) != n:
        raise click.BadParameter(f"{text!r}: expected {n} numbers [{', '.join(EMBEDDING_DIMS)}], got {len(values)}")
    return values


def write_json(path: str | None, payload) -> None:
    if path:
        with open(path, "w") as fh:
            json.dump(payload, fh, indent=2)
        click.echo(f"wrote {path}")


def require(*modules: str) -> None:
    """Fail early, naming the extra (``hypergnc.cli.EXTRAS``), when one of ``modules`` is not installed."""
    import importlib.util

    for m in modules:
        if importlib.util.find_spec(m) is None:
            raise ModuleNotFoundError(f"No module named {m!r}", name=m)


def bundle_arg(positional, option):
    """BUNDLE as an argument or as --model, not both."""
    if positional and option and positional != option:
        raise click.UsageError("give the bundle once: as BUNDLE or as --model")
    if not (positional or option):
        raise click.UsageError("missing the bundle: BUNDLE or --model B (a bundle or a model folder)")
    return positional or option


def default_bundle(bundle):
    """The bundle folder of --model, or of the shipped Floating Platform model when none is given."""
    from hypergnc.bundle import bundle_dir
    from hypergnc.demo import shipped_bundle

    bundle = bundle or shipped_bundle("floating_platform")
    if bundle is None:
        raise click.ClickException("no --model given and no shipped model under models/")
    return bundle_dir(bundle)


def mission_arg(mission_file):
    """The phases of --mission FILE (a ``MissionError``, a user error, names what is wrong), or None."""
    from hypergnc.runtime.mission import load_mission_file

    return load_mission_file(mission_file) if mission_file else None


__all__ = ["DEFAULT_ROBOT", "LINK_CHOICE", "METHOD_CHOICE", "RECIPE_CHOICE", "ROBOT_CHOICE", "TASK_CHOICE",
           "RegistryChoice", "bundle_arg", "bundle_argument_and_model", "default_bundle", "device_option",
           "foxglove_options", "json_option", "mission_arg", "model_option", "parse_embedding", "require",
           "robot_option", "seed_option", "task_option", "write_json"]
