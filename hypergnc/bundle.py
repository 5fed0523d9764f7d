"""Bundles (tier 0, numpy-free): the manifest (SHA-256 of every file, format version), the verified read that
refuses an altered or incomplete bundle naming the file, and HMAC signing. The bundle's contract is its
``spec.json`` (``hypergnc.spec``); the embedding check is ``hypergnc.spec.validate_embedding``."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import time
from pathlib import Path

from hypergnc.errors import UserError

BUNDLE_FORMAT_VERSION = 1
MANIFEST = "manifest.json"
MAX_MANIFEST_BYTES = 1 << 20  # a manifest or key larger than this is not ours: refused before it is read
MAX_FILE_BYTES = 64 << 20  # any one bundle file (a policy is kilobytes to a few megabytes)
MAX_BUNDLE_BYTES = 256 << 20  # all files together


class BundleError(UserError, ValueError):
    """A bundle that is incomplete, altered or of an unknown format; the message names the file."""


def read_bounded(path: str | Path, max_bytes: int, what: str = "file", error: type = ValueError,
                 size: int | None = None) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (exactly ``size`` when given), read with that bound:
    a FIFO is never waited on, a device (/dev/zero), a symlink or a huge (sparse) file is refused before a byte
    is read. ``error(message naming the file)`` otherwise."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        raise error(f"{path}: missing") from None
    except OSError as exc:
        raise error(f"{path}: {what} cannot be opened ({exc.strerror or exc}; a symlink is refused)") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):  # a directory, FIFO or device would crash, block or never end
            raise error(f"{path}: {what} is not a regular file")
        if st.st_size > max_bytes:
            raise error(f"{path}: {what} is {st.st_size} bytes, more than the {max_bytes} allowed")
        if size is not None and st.st_size != size:
            raise error(f"{path}: {what} is {st.st_size} bytes, the manifest says {size}")
        chunks, left = [], max_bytes + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > max_bytes:
        raise error(f"{path}: {what} grew past {max_bytes} bytes while read")
    return data


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    return sha256_bytes(Path(path).read_bytes())


def write_manifest(bundle: Path, files: list[str], source_sha256: str | None, extra: dict | None = None) -> dict:
    from hypergnc import __version__

    manifest = {
        "format_version": BUNDLE_FORMAT_VERSION,
        "hypergnc_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "source_checkpoint_sha256": source_sha256,
        "files": {name: {"sha256": sha256_file(bundle / name), "bytes": (bundle / name).stat().st_size}
                  for name in sorted(files)},
    }
    if extra:
        manifest.update(extra)
    tmp = bundle / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2))
    tmp.replace(bundle / MANIFEST)
    return manifest


SIGNATURE = "manifest.sig"  # HMAC-SHA256 of manifest.json's bytes with a lab key, hex (optional)


def read_key_file(path: str | Path) -> bytes:
    """A bundle signing key: at least 32 bytes, raw or as hex text."""
    data = read_bounded(path, 4096, "bundle key", BundleError)
    try:
        text = data.decode().strip()
        key = bytes.fromhex(text) if len(text) >= 64 else b""
    except (UnicodeDecodeError, ValueError):
        key = b""
    key = key or data
    if len(key) < 32:
        raise BundleError(f"{path}: a bundle key needs at least 32 bytes (raw or hex), got {len(key)}")
    return key


def sign_manifest(bundle: str | Path, key: bytes) -> Path:
    """Write manifest.sig: the manifest's integrity (SHA-256 of every file) becomes authenticity for key holders."""
    import hmac

    bundle = Path(bundle)
    tag = hmac.new(key, (bundle / MANIFEST).read_bytes(), "sha256").hexdigest()
    (bundle / SIGNATURE).write_text(tag + "\n")
    return bundle / SIGNATURE


def bundle_dir(path: str | Path) -> Path:
    """A bundle folder, or a model folder holding one in ``bundle/`` (``models/floating_platform``)."""
    path = Path(path)
    if not (path / MANIFEST).exists() and (path / "bundle" / MANIFEST).exists():
        return path / "bundle"
    return path


def read_verified(bundle: str | Path, required: tuple[str, ...] = (),
                  key: bytes | None = None) -> tuple[dict, dict[str, bytes]]:
    """Check the manifest (and with ``key`` its HMAC signature, manifest.sig), then return (manifest,
    {file: bytes}) of every listed file.

    The bytes returned are the bytes that were hashed, so a file cannot change between the check and its use.
    """
    bundle = bundle_dir(bundle)
    if not bundle.is_dir():
        raise BundleError(f"{bundle}: not a bundle directory")
    mpath = bundle / MANIFEST
    if not mpath.exists() and not mpath.is_symlink():
        raise BundleError(f"{mpath}: missing (not an exported bundle?)")
    raw = read_bounded(mpath, MAX_MANIFEST_BYTES, "manifest", BundleError)
    if key is not None:
        import hmac

        spath = bundle / SIGNATURE
        if not spath.exists() and not spath.is_symlink():
            raise BundleError(f"{spath}: missing (a key was given: the bundle must be signed, hypergnc export "
                              "--sign-key)")
        tag = read_bounded(spath, 1024, "signature", BundleError).decode(errors="replace").strip()
        if not hmac.compare_digest(tag, hmac.new(key, raw, "sha256").hexdigest()):
            raise BundleError(f"{spath}: the manifest's signature does not match this key (altered or re-signed)")
    try:
        manifest = json.loads(raw.decode())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BundleError(f"{mpath}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), dict):
        raise BundleError(f"{mpath}: no 'files' table")
    version = manifest.get("format_version")
    if type(version) is not int or version != BUNDLE_FORMAT_VERSION:  # `true == 1` must not pass
        raise BundleError(f"{mpath}: unknown bundle format version {version!r} "
                          f"(this hypergnc reads {BUNDLE_FORMAT_VERSION})")
    for name in required:
        if name not in manifest["files"]:
            raise BundleError(f"{bundle / name}: not listed in {MANIFEST}")
    contents: dict[str, bytes] = {}
    total = 0
    for name, entry in manifest["files"].items():
        if not name or "/" in name or "\\" in name or name.startswith(".") or name == MANIFEST:
            raise BundleError(f"{mpath}: file name {name!r} is not allowed")
        if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str):
            raise BundleError(f"{mpath}: entry for {name!r} needs a 'sha256' string")
        path = bundle / name
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            raise BundleError(f"{path}: missing (listed in {MANIFEST})") from None
        if not stat.S_ISREG(st.st_mode):  # a directory, FIFO, device or symlink would crash or block the read
            raise BundleError(f"{path}: not a regular file")
        size = entry.get("bytes")
        if size is not None and (type(size) is not int or size < 0):
            raise BundleError(f"{mpath}: entry for {name!r} has a bad 'bytes' {size!r}")
        total += st.st_size
        if total > MAX_BUNDLE_BYTES:
            raise BundleError(f"{path}: the bundle's files pass {MAX_BUNDLE_BYTES} bytes together")
        data = read_bounded(path, MAX_FILE_BYTES, "bundle file", BundleError, size=size)
        if sha256_bytes(data) != entry["sha256"]:
            raise BundleError(f"{path}: SHA-256 does not match {MANIFEST} (file altered or corrupted)")
        contents[name] = data
    return manifest, contents
