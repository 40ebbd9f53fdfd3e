"""Atomic file writes: a temp file in the same folder, fsync, then ``os.replace``.

A reader never sees a half-written file: either the old one or the new one.
"""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np


def cache_root() -> str:
    """Where datasets, fitted models and trained experts are cached: ``$MBOIL_CACHE``, default
    ``~/.cache/mboil_jax``."""
    return os.environ.get("MBOIL_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "mboil_jax"))


def file_sha256(path: str) -> str:
    """The sha256 of a file's bytes, as hex (which exported policy a report measured, say)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write(path: str, write) -> None:
    """Call ``write(f)`` on a temporary file beside ``path``, then rename it to ``path``: a
    reader sees the old file or the whole new one, never a part."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_savez(path: str, **arrays) -> None:
    """``np.savez`` to ``path`` atomically (``path`` should end in ``.npz``)."""
    atomic_write(path, lambda f: np.savez(f, **arrays))


def atomic_write_json(path: str, obj) -> None:
    atomic_write(path, lambda f: f.write((json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()))


def atomic_write_text(path: str, text: str) -> None:
    atomic_write(path, lambda f: f.write(text.encode()))


def atomic_write_tgz(path: str, root: str, members: list[str], keep=None) -> None:
    """A gzipped tar at ``path`` (atomically, as ``atomic_write``) of ``root/m`` under the name
    ``m`` for each ``m`` in ``members`` (folders with their contents); ``keep(tarinfo) -> bool``
    leaves entries out."""
    import tarfile

    def write(f):
        with tarfile.open(fileobj=f, mode="w:gz") as tar:
            only = None if keep is None else (lambda ti: ti if keep(ti) else None)
            for m in members:
                tar.add(os.path.join(root, m), arcname=m, filter=only)

    atomic_write(path, write)
