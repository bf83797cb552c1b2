"""Content-addressed store of ``check`` results, so a rerun does no decoding.

Layout (version ``v1``) under the cache root (``--cache-dir``, default
``$RLFF_CACHE_DIR`` or ``~/.cache/rlff-capture/check``)::

    v1/captures/<k[:2]>/<k>.npz     one capture's analysis: numpy arrays + ``__meta__`` (JSON)
    v1/sessions/<k[:2]>/<k>/        one SfM run: ``result.json`` + ``model/`` (COLMAP binary)

``k`` is the SHA-256 of the canonical JSON of the entry's key (:func:`entry_key`): for a
capture the LFR's SHA-256, the calibration archive's SHA-256 and the decode / feature settings;
for an SfM run the keys of its captures (in order), the arm poses, the method and the SfM
settings. Changing only SfM settings therefore reuses every capture entry. The key is also
stored in the entry and compared on read, so a file is never taken for another.

Writes are atomic: an entry is written under a temporary name in its final folder and then
renamed (``os.replace``); an interrupted run (Ctrl-C, a killed worker) leaves complete entries
and at most stray ``*.tmp-*`` files, which :meth:`ResultsCache.remove_stale_temporaries`
deletes. Two workers writing the same entry write the same content; the last rename wins.
An unreadable entry is treated as missing (and removed). Safe for several processes on a
shared file system that supports atomic rename (local disks, NFS).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import time
import uuid
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

CACHE_VERSION = "v1"
META = "__meta__"


def default_cache_dir() -> Path:
    """``$RLFF_CACHE_DIR`` or ``~/.cache/rlff-capture/check``."""
    env = os.environ.get("RLFF_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "rlff-capture" / "check"


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no spaces (floats as Python repr): the hashed form of a key."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True)


def entry_key(fields: Mapping[str, Any]) -> str:
    """SHA-256 hex of the canonical JSON of ``fields`` (the entry's address)."""
    return hashlib.sha256(canonical_json(dict(fields)).encode()).hexdigest()


def _tmp_name(path: Path) -> Path:
    return path.with_name(f"{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


class ResultsCache:
    """The store rooted at ``root`` (created on first write). Methods block on file I/O only."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.base = self.root / CACHE_VERSION

    def _path(self, kind: str, key: str, suffix: str = "") -> Path:
        return self.base / kind / key[:2] / f"{key}{suffix}"

    def path_of(self, kind: str, fields: Mapping[str, Any], folder: bool = False) -> Path:
        """Where the entry for ``fields`` is (or would be): ``.npz`` file or folder."""
        return self._path(kind, entry_key(fields), "" if folder else ".npz")

    # ---- arrays (per-capture entries) -----------------------------------------------------
    def load_arrays(self, kind: str, fields: Mapping[str, Any]
                    ) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
        """(arrays, meta) of the entry for ``fields``, or None when absent or unreadable."""
        key = entry_key(fields)
        path = self._path(kind, key, ".npz")
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(str(arrays.pop(META)))
            if meta.get("key") != canonical_json(dict(fields)):
                return None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # truncated
            path.unlink(missing_ok=True)
            return None
        return arrays, meta["meta"]

    def store_arrays(self, kind: str, fields: Mapping[str, Any],
                     arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> Path:
        """Write the entry atomically; returns its path. Raises OSError (disk full ...)."""
        path = self._path(kind, entry_key(fields), ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = canonical_json({"key": canonical_json(dict(fields)), "meta": dict(meta)})
        buf = io.BytesIO()
        np.savez_compressed(buf, **{META: np.array(doc)}, **dict(arrays))
        tmp = _tmp_name(path)
        try:
            with tmp.open("wb") as f:
                f.write(buf.getbuffer())
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return path

    # ---- folders (per-SfM-run entries) ----------------------------------------------------
    def load_dir(self, kind: str, fields: Mapping[str, Any]) -> Path | None:
        """The entry's folder (holding ``key.json`` and what ``fill`` wrote) or None."""
        path = self._path(kind, entry_key(fields))
        try:
            if json.loads((path / "key.json").read_text()) != canonical_json(dict(fields)):
                return None
        except (OSError, ValueError):
            return None
        return path

    def store_dir(self, kind: str, fields: Mapping[str, Any],
                  fill: Callable[[Path], None]) -> Path:
        """Create the entry: ``fill(tmp_dir)`` writes its files, then one rename publishes it."""
        path = self._path(kind, entry_key(fields))
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _tmp_name(path)
        tmp.mkdir()
        try:
            fill(tmp)
            # key.json last: a folder without it is never read as an entry
            (tmp / "key.json").write_text(json.dumps(canonical_json(dict(fields))))
            if path.exists():  # same content written by another task; keep one
                shutil.rmtree(path, ignore_errors=True)
            try:
                os.replace(tmp, path)
            except OSError:  # another writer published the same entry in between
                if not (path / "key.json").is_file():
                    raise
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        return path

    # ---- housekeeping ---------------------------------------------------------------------
    def remove_stale_temporaries(self, older_than_s: float = 600.0) -> int:
        """Delete ``*.tmp-*`` left by interrupted writers older than ``older_than_s``."""
        if not self.base.is_dir():
            return 0
        now, n = time.time(), 0
        for p in self.base.glob("*/*/*.tmp-*"):
            try:
                if now - p.stat().st_mtime < older_than_s:
                    continue
                shutil.rmtree(p) if p.is_dir() else p.unlink()
                n += 1
            except OSError:
                continue
        return n

    def count(self, kind: str) -> int:
        """Number of complete entries of ``kind``."""
        d = self.base / kind
        if not d.is_dir():
            return 0
        return sum(1 for p in d.glob("*/*") if ".tmp-" not in p.name)
