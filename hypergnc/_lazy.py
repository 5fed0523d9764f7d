"""A module imported on first use: lets torch-free code import files whose classes use torch only in their methods.

The task files (``hypergnc/tasks/``) hold both a task's torch-free description and its torch ``Task``; with
``torch = LazyModule("torch")`` the description reads without torch installed, and the first ``torch.<name>`` a
method evaluates imports the real module (one dictionary lookup per access afterwards).
"""

from __future__ import annotations

import importlib
from types import ModuleType


class LazyModule:
    __slots__ = ("_name", "_module")

    def __init__(self, name: str) -> None:
        self._name = name
        self._module: ModuleType | None = None

    def __getattr__(self, attr: str):
        module = self._module
        if module is None:
            module = self._module = importlib.import_module(self._name)
        return getattr(module, attr)

    def __repr__(self) -> str:
        return f"<lazy module {self._name!r} ({'loaded' if self._module is not None else 'not loaded'})>"


torch = LazyModule("torch")
"""``from hypergnc._lazy import torch``: torch, imported the first time a function uses it."""
