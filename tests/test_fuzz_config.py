"""Fuzz: config mutation (issue 13). A mutated config (NaN, infinities, huge numbers, booleans,
wrong types, duplicate keys, aliases) is either refused with one one-line ConfigError, quickly,
or accepted with every number finite and every pose inside the workspace."""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from acquisition.config import ConfigError, load_config, parse_config
from tests.conftest import sim_config

CASES = 200
FUZZ = settings(deadline=None, derandomize=True, database=None, max_examples=CASES,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
BASE = sim_config(Path("/nonexistent-rlff-fuzz"))
BASE["session"]["output_dir"] = "/nonexistent-rlff-fuzz/sessions"

HOSTILE = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 10**30, -(10**30), 0, -1,
                     True, False, None, "", "nan", "inf", "1e9", [], {}, [1, 2, 3, 4],
                     [math.nan] * 3, [True, 0, 0], [1e308, 1e308, 1e308], 10**7]),
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**20, 10**20),
    st.text(max_size=8))


def _leaf_paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out: list[tuple[Any, ...]] = []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _leaf_paths(v, (*prefix, k))
    elif isinstance(node, list):
        out.append(prefix)
        for i, v in enumerate(node):
            out += _leaf_paths(v, (*prefix, i))
    else:
        out.append(prefix)
    return out


PATHS = [p for p in _leaf_paths(BASE) if p[-1] != "type"]
EXTRA_KEYS = [("arm", "max_speed_m_s"), ("arm", "move_timeout_s"), ("arm", "home"),
              ("capture", "retry_delay_s"), ("quality", "max_wait_s"),
              ("trajectory", "direction"), ("camera", "transfer_rate_mb_s"),
              ("session", "notes"), ("quality", "stop_when_registered")]


@st.composite
def mutated(draw: st.DrawFn) -> dict[str, Any]:
    cfg = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(PATHS + EXTRA_KEYS))
        cur: Any = cfg
        for p in path[:-1]:
            if isinstance(cur, dict):
                cur = cur.setdefault(p, {})
            elif isinstance(cur, list) and isinstance(p, int) and p < len(cur):
                cur = cur[p]
            else:  # an earlier mutation replaced this branch by a scalar
                cur = None
                break
        if isinstance(cur, dict) or (isinstance(cur, list) and isinstance(path[-1], int)
                                     and path[-1] < len(cur)):
            cur[path[-1]] = draw(HOSTILE)
    return cfg


def _finite_numbers(node: Any) -> bool:
    if isinstance(node, bool):
        return True
    if isinstance(node, int | float):
        return math.isfinite(node)
    if isinstance(node, dict):
        return all(_finite_numbers(v) for v in node.values())
    if isinstance(node, list | tuple):
        return all(_finite_numbers(v) for v in node)
    return True


def _accepted_is_safe(config: Any) -> None:
    assert _finite_numbers(config.model_dump(mode="python"))
    ws = config.arm.workspace
    for pose in config.poses():
        p = pose.translation_m
        assert np.all(np.isfinite(p)) and ws.violation(p) is None and ws.contains(p)
    assert config.arm.speed_m_s <= config.arm.max_speed_m_s < 10


@FUZZ
@given(mutated())
def test_mutated_configs_are_refused_cleanly_or_safe(cfg: dict[str, Any]) -> None:
    t0 = time.perf_counter()
    try:
        config = parse_config(cfg)
    except ConfigError as e:
        assert "\n" not in str(e) and str(e)
    else:
        _accepted_is_safe(config)
    assert time.perf_counter() - t0 < 3.0


@st.composite
def hostile_yaml(draw: st.DrawFn) -> str:
    text = yaml.safe_dump(BASE, sort_keys=False)
    lines = text.splitlines()
    kind = draw(st.sampled_from(["duplicate", "alias", "nest", "tab", "junk", "swap"]))
    i = draw(st.integers(0, len(lines) - 1))
    if kind == "duplicate":
        lines.insert(draw(st.integers(i, len(lines))), lines[i])
    elif kind == "alias":
        lines.insert(0, "x: &a [1, 2]")
        lines.append("y: *a")
    elif kind == "nest":
        depth = draw(st.integers(30, 5_000))
        lines[i] = lines[i].split(":")[0] + ": " + "[" * depth + "]" * depth \
            if ":" in lines[i] else lines[i]
    elif kind == "tab":
        lines[i] = "\t" + lines[i]
    elif kind == "junk":
        lines[i] = lines[i][:draw(st.integers(0, len(lines[i])))] + draw(
            st.sampled_from(["{", "]", ": :", "&", "*", "!!python/object:os.system", "'", "%"]))
    else:
        j = draw(st.integers(0, len(lines) - 1))
        lines[i], lines[j] = lines[j], lines[i]
    return "\n".join(lines) + "\n"


@FUZZ
@given(hostile_yaml())
def test_hostile_yaml_text_is_refused_in_one_line(tmp_path_factory: Any, text: str) -> None:
    path = tmp_path_factory.getbasetemp() / "fuzz_config.yaml"
    path.write_text(text)
    t0 = time.perf_counter()
    try:
        config = load_config(path)
    except ConfigError as e:
        assert "\n" not in str(e) and str(e)
    else:
        _accepted_is_safe(config)
    assert time.perf_counter() - t0 < 3.0
