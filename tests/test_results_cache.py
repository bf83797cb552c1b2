"""Content-addressed results cache: keys, round trips, foreign / damaged entries, atomicity."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from acquisition.check.cache import ResultsCache, canonical_json, entry_key


def test_key_is_canonical_and_changes_with_any_field() -> None:
    a = {"lfr": "ab", "settings": {"mode": "fast", "sift": True}}
    b = {"settings": {"sift": True, "mode": "fast"}, "lfr": "ab"}
    assert entry_key(a) == entry_key(b) and canonical_json(a) == canonical_json(b)
    assert entry_key(a) != entry_key({**a, "lfr": "ac"})
    assert entry_key(a) != entry_key({**a, "settings": {"mode": "paper", "sift": True}})


def test_arrays_round_trip_and_other_keys_miss(tmp_path: Path) -> None:
    cache = ResultsCache(tmp_path)
    key = {"lfr": "1" * 64, "v": 1}
    arrays = {"x": np.arange(5.0), "d": np.ones((3, 128), np.uint8)}
    path = cache.store_arrays("captures", key, arrays, {"warning": "w"})
    assert path.parent.parent == tmp_path / "v1" / "captures" == path.parents[1]
    assert path == cache.path_of("captures", key)
    got, meta = cache.load_arrays("captures", key)
    assert meta == {"warning": "w"}
    np.testing.assert_array_equal(got["x"], arrays["x"])
    assert got["d"].dtype == np.uint8 and set(got) == {"x", "d"}
    assert cache.load_arrays("captures", {**key, "v": 2}) is None
    assert cache.count("captures") == 1


def test_damaged_entry_is_a_miss_and_is_removed(tmp_path: Path) -> None:
    cache = ResultsCache(tmp_path)
    key = {"k": 1}
    path = cache.store_arrays("captures", key, {"x": np.zeros(1000)}, {})
    path.write_bytes(path.read_bytes()[:50])  # truncated, as by a crash without atomic writes
    assert cache.load_arrays("captures", key) is None
    assert not path.exists()


def test_entry_with_another_key_at_the_address_is_a_miss(tmp_path: Path) -> None:
    cache = ResultsCache(tmp_path)
    p1 = cache.store_arrays("captures", {"k": 1}, {"x": np.zeros(1)}, {})
    p2 = cache.path_of("captures", {"k": 2})
    p2.parent.mkdir(parents=True, exist_ok=True)
    p2.write_bytes(p1.read_bytes())
    assert cache.load_arrays("captures", {"k": 2}) is None


def test_interrupted_write_leaves_no_entry_and_no_temporary(tmp_path: Path, monkeypatch) -> None:
    cache = ResultsCache(tmp_path)

    def interrupted(src: object, dst: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        cache.store_arrays("captures", {"k": 1}, {"x": np.zeros(10)}, {})
    monkeypatch.undo()
    assert cache.load_arrays("captures", {"k": 1}) is None
    assert not list(tmp_path.rglob("*.tmp-*")) and not list(tmp_path.rglob("*.npz"))


def test_folder_entries_are_published_whole(tmp_path: Path) -> None:
    cache = ResultsCache(tmp_path)
    key = {"sfm": 1}

    def fill_then_fail(d: Path) -> None:
        (d / "outcome.json").write_text("{}")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cache.store_dir("sessions", key, fill_then_fail)
    assert cache.load_dir("sessions", key) is None
    assert not list(tmp_path.rglob("*.tmp-*"))
    path = cache.store_dir("sessions", key, lambda d: (d / "outcome.json").write_text("{}"))
    assert cache.load_dir("sessions", key) == path and (path / "outcome.json").is_file()
    # the same entry written again (a re-run task) replaces it, still one entry
    cache.store_dir("sessions", key, lambda d: (d / "outcome.json").write_text("{}"))
    assert cache.count("sessions") == 1


def test_stale_temporaries_are_removed_fresh_ones_kept(tmp_path: Path) -> None:
    cache = ResultsCache(tmp_path)
    cache.store_arrays("captures", {"k": 1}, {"x": np.zeros(1)}, {})
    d = next((tmp_path / "v1" / "captures").iterdir())
    old, new = d / "a.npz.tmp-1-x", d / "b.npz.tmp-2-y"
    old.write_bytes(b"x")
    new.write_bytes(b"y")
    t = time.time() - 3600
    os.utime(old, (t, t))
    assert cache.remove_stale_temporaries(older_than_s=600) == 1
    assert not old.exists() and new.exists() and cache.count("captures") == 1
