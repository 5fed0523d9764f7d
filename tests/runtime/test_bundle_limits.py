"""Attack 7 (flight safety, round 3): loading a bundle could be made to hang or exhaust memory before its signature
was checked, even with --bundle-key. Every file the daemon opens is now read with a bound: a regular file only,
of a bounded size (the manifest's own ``bytes`` for data files), the signature checked before any data is read."""

from __future__ import annotations

import os
import shutil
import threading

import pytest
from conftest import FP

from hypergnc.bundle import MANIFEST, SIGNATURE, BundleError, sign_manifest
from hypergnc.runtime import Policy

KEY = b"s" * 32


def _load_within(path, seconds=10.0, **kw):
    """Policy.load in a thread: what it raised (or returned), or TimeoutError when it hung."""
    out = {}

    def run():
        try:
            out["result"] = Policy.load(path, **kw)
        except BaseException as exc:  # noqa: BLE001 - the finding
            out["result"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    return out.get("result", TimeoutError("Policy.load hung"))


@pytest.fixture
def bundle(tmp_path):
    copy = tmp_path / "b"
    shutil.copytree(FP, copy)
    sign_manifest(copy, KEY)
    return copy


def _sparse(path, size=2 << 30):
    path.unlink()
    with open(path, "wb") as f:
        f.truncate(size)  # no disk, no memory: only a read would make it real


@pytest.mark.parametrize("case", ["manifest fifo", "manifest /dev/zero", "signature sparse 2 GiB",
                                  "weights sparse 2 GiB", "signature fifo"])
def test_a_hostile_bundle_file_is_refused_at_once_not_read(bundle, case):
    what, _, how = case.partition(" ")
    path = bundle / {"manifest": MANIFEST, "signature": SIGNATURE, "weights": "weights.npz"}[what]
    if how == "fifo":
        path.unlink()
        os.mkfifo(path)
    elif how == "/dev/zero":
        path.unlink()
        path.symlink_to("/dev/zero")
    else:
        _sparse(path)
    result = _load_within(bundle, key=KEY)
    assert isinstance(result, BundleError), f"{case}: {result!r}"
    assert path.name in str(result)


def test_a_sparse_data_file_is_refused_by_size_without_a_key(bundle):
    _sparse(bundle / "policy.h")
    result = _load_within(bundle)
    assert isinstance(result, BundleError) and "bytes" in str(result), repr(result)


def test_the_shipped_bundle_still_loads_with_its_key(bundle):
    assert isinstance(_load_within(bundle, key=KEY), Policy)
