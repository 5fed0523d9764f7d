import os

import pytest
import torch

torch.set_num_threads(int(os.environ.get("HYPERGNC_TEST_THREADS", "2")))

STRICT = os.environ.get("HYPERGNC_REQUIRE_ALL") == "1"
"""Set by `make test` (and so by CI): what `make setup` installs must be importable and a C compiler must be there —
a broken install fails the suite instead of silently skipping the tests that need it."""


def require(module: str):
    """``pytest.importorskip`` outside `make test`; a hard import under it."""
    if STRICT:
        import importlib

        return importlib.import_module(module)
    return pytest.importorskip(module)


def pytest_collection_modifyitems(config, items):
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)
