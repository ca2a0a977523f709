"""Batch inputs: paths, globs and URLs (fsspec) expanded to recordings, hashed, and staged for reading.

A recording is named by a URL: a plain path (made absolute), ``file://...``, or any
fsspec scheme (``memory://``, ``s3://``...). The MCAP reader needs a seekable local
file, so ``local_copy`` gives the path itself for local files and otherwise streams
the object once into a scratch file (hashing it on the way); nothing is copied into
the archive or the output folder.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

RECORDING_SUFFIX = ".mcap"
HASH_CHUNK_BYTES = 4 << 20
LOCAL_PROTOCOLS = ("file", "local")
DRIVER_ONLY_PROTOCOLS = ("memory",)
"""Schemes whose objects live in the driver process only: the driver stages them before dispatch."""


class InputError(ValueError):
    """An input that names nothing readable; the message names the input."""


def url_fs(url: str):
    """``(file system, path)`` of ``url``, its listings fresh; ``InputError`` for a scheme that cannot open.

    fsspec keeps one file-system instance per process and caches what it listed (s3fs, HTTP):
    an archive that changed since an earlier batch of this process must not look unchanged.
    """
    import fsspec

    try:
        fs, path = fsspec.core.url_to_fs(url)
    except (ValueError, ImportError) as exc:
        raise InputError(f"{url}: cannot open this scheme ({exc})") from None
    fs.invalidate_cache()
    return fs, path


def protocol_of(url: str) -> str:
    """The fsspec scheme of ``url`` (``"file"`` for a plain path)."""
    fs, _ = url_fs(url)
    proto = fs.protocol
    return proto[0] if isinstance(proto, (tuple, list)) else proto


def is_local(url: str) -> bool:
    """True when ``url`` is a file on this machine's file system (plain path or ``file://``)."""
    return protocol_of(url) in LOCAL_PROTOCOLS


def _canonical(fs, path: str) -> str:
    proto = fs.protocol[0] if isinstance(fs.protocol, (tuple, list)) else fs.protocol
    if proto in LOCAL_PROTOCOLS:
        return str(Path(path).resolve())
    return fs.unstrip_protocol(path)


def read_list_file(path: str) -> list[str]:
    """Input specs listed in a text file: one path, glob or URL a line; ``#`` starts a comment."""
    fs, p = url_fs(path)
    try:
        with fs.open(p, "rt", encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the input list ({exc})") from None
    specs = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            specs.append(line)
    return specs


def expand_inputs(specs: Iterable[str]) -> list[str]:
    """Recording URLs named by ``specs`` (files, globs, folders searched for ``*.mcap``), sorted, unique.

    ``InputError`` names a spec that matches nothing.
    """
    out: set[str] = set()
    for spec in specs:
        fs, path = url_fs(spec)
        if any(ch in path for ch in "*?["):
            found = [p for p in fs.glob(path) if fs.isfile(p)]
        elif fs.isdir(path):
            found = [p for p in fs.glob(path.rstrip("/") + "/**/*" + RECORDING_SUFFIX) if fs.isfile(p)]
        elif fs.isfile(path):
            found = [path]
        else:
            found = []
        if not found:
            raise InputError(f"{spec}: no such recording (no file, folder or glob match)")
        out.update(_canonical(fs, p) for p in found)
    return sorted(out)


def content_hash(url: str) -> str:
    """SHA-256 of the object's bytes, hex."""
    fs, path = url_fs(url)
    digest = hashlib.sha256()
    try:
        with fs.open(path, "rb") as f:
            while chunk := f.read(HASH_CHUNK_BYTES):
                digest.update(chunk)
    except OSError as exc:
        raise InputError(f"{url}: cannot read ({exc})") from None
    return digest.hexdigest()


class LocalCopy:
    """A local, seekable path for a recording URL; a scratch copy for remote ones, removed on ``close``.

    Attributes:
        path: The file to read.
        sha256: Content hash (computed while copying, or by reading the local file).
    """

    def __init__(self, url: str, scratch_dir: str | None = None) -> None:
        self.url = url
        self._temp: str | None = None
        if is_local(url):
            _, p = url_fs(url)
            self.path = p
            self.sha256 = content_hash(p)
            return
        fs, p = url_fs(url)
        fd, name = tempfile.mkstemp(prefix="fsglove-batch-", suffix=RECORDING_SUFFIX, dir=scratch_dir)
        self._temp = name
        digest = hashlib.sha256()
        try:
            with os.fdopen(fd, "wb") as out, fs.open(p, "rb") as f:
                while chunk := f.read(HASH_CHUNK_BYTES):
                    digest.update(chunk)
                    out.write(chunk)
        except OSError as exc:
            self.close()
            raise InputError(f"{url}: cannot read ({exc})") from None
        self.path = name
        self.sha256 = digest.hexdigest()

    def close(self) -> None:
        """Remove the scratch copy (nothing for a local file). Idempotent."""
        if self._temp is not None:
            try:
                os.unlink(self._temp)
            except FileNotFoundError:
                pass
            self._temp = None

    def __enter__(self) -> "LocalCopy":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
