"""The base of every error a user can cause and fix (tier 0: no imports).

A ``UserError`` is a bad input: a bundle that fails its checks, a mission file, a config key, a checkpoint that does
not fit the run. The command line prints it as one line (``hypergnc.cli``); any other exception is a fault in the
code and keeps its traceback. The project's errors derive from it and keep their older base (``ValueError`` or
``RuntimeError``) for code that catches that.
"""

from __future__ import annotations


class UserError(Exception):
    """An error in what the user gave (a file, an option, a value); its message says what and where."""


class ConfigError(UserError, ValueError):
    """A training or environment configuration that cannot be run: an unknown key, a value out of its range, a saved
    state that belongs to another configuration. The message names the field."""


__all__ = ["ConfigError", "UserError"]
