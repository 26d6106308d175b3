"""The evaluation's dataset cache: ``.cache/eval/`` (git-ignored), one ``.npz`` per entry, keyed
by the content of everything that makes the data (input files, parameters, the code that
generates it), never by a name or a date — change any input and the key changes.

Entries are written atomically (temporary file + rename); an entry that does not load is rebuilt
with a warning, never trusted.

Usage::

    key = content_key("ares", {"seed": 0}, file_digest("models/robots/ares.xml"), source_digest(SOURCES))
    arrays = read_entry(cache_dir, "ares", key)          # dict of arrays, or None
    write_entry(cache_dir, "ares", key, frames=..., times=...)
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CACHE_DIR = REPO / ".cache" / "eval"
#: Bump when the layout of cached entries changes.
CACHE_FORMAT = 1

log = logging.getLogger("ares.eval.cache")
_digests: dict[tuple[str, int, int], str] = {}


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (memoized per path, size and modification time)."""
    path = Path(path)
    st = path.stat()
    memo = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if memo not in _digests:
        h = hashlib.sha256()
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _digests[memo] = h.hexdigest()
    return _digests[memo]


def source_digest(paths: list[str | Path]) -> str:
    """One digest over source files or directories of ``*.py`` (the code that makes a dataset)."""
    h = hashlib.sha256()
    for p in paths:
        p = Path(p) if Path(p).is_absolute() else REPO / p
        files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
        for f in files:
            h.update(str(f.relative_to(REPO)).encode())
            h.update(file_digest(f).encode())
    return h.hexdigest()


def content_key(*parts: Any) -> str:
    """SHA-256 of the canonical JSON of ``parts`` (and the cache format)."""
    text = json.dumps([CACHE_FORMAT, *parts], sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def entry_path(cache_dir: str | Path, kind: str, key: str) -> Path:
    return Path(cache_dir) / kind / f"{key[:24]}.npz"


def read_entry(cache_dir: str | Path, kind: str, key: str) -> dict[str, np.ndarray] | None:
    """The cached arrays for ``key``, or None if absent or unreadable (then it is rebuilt)."""
    path = entry_path(cache_dir, kind, key)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError) as exc:
        log.warning("cache entry %s does not load (%s); rebuilding it", path, exc)
        return None
    if str(arrays.get("_key", "")) != key:
        log.warning("cache entry %s belongs to another key; rebuilding it", path)
        return None
    return arrays


def write_entry(cache_dir: str | Path, kind: str, key: str, **arrays: np.ndarray) -> Path:
    path = entry_path(cache_dir, kind, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, _key=np.array(key), **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
