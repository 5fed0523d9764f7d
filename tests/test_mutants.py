"""The mutation check (benchmarks/mutants.py) stays runnable: every mutant's text is still in its file exactly once
and every test it names still exists. A refactor that moves a line would otherwise leave the check to fail halfway
through its run, or silently test nothing."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("mutants", ROOT / "benchmarks" / "mutants.py")
mutants = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mutants)


@pytest.mark.parametrize("name", sorted(mutants.MUTANTS))
def test_mutant_text_and_tests_exist(name):
    path, old, new, tests, what = mutants.MUTANTS[name]
    source = (ROOT / path).read_text()
    assert source.count(old) == 1, f"{name}: its text is found {source.count(old)} times in {path}"
    assert old != new and what
    for selection in tests:
        file, _, test = selection.partition("::")
        assert (ROOT / file).is_file(), f"{name}: {file} does not exist"
        if test:
            base = test.split("[")[0]
            assert re.search(rf"^def {re.escape(base)}\(", (ROOT / file).read_text(), re.M), \
                f"{name}: {selection} does not exist"
