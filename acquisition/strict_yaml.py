"""Strict YAML for configs and waypoint files: a safe subset that cannot hang or mislead.

Compared with ``yaml.safe_load`` this refuses anchors and aliases (``&a`` / ``*a``: nine
nested aliases expand to gigabytes), duplicate mapping keys (a second ``arm:`` section would
silently replace the first), nesting deeper than :data:`MAX_DEPTH` levels and texts longer
than :data:`MAX_CHARS` characters. Every problem raises :class:`StrictYamlError` with one
line naming it and its line number (no multi-line caret context).
"""

from __future__ import annotations

from typing import Any

import yaml

MAX_DEPTH = 32
MAX_CHARS = 1_000_000  # a 10,000-waypoint config is ~0.6 MB; parsing 1 MB takes ~3 s


class StrictYamlError(ValueError):
    """The text is not acceptable YAML for a config; the message is one line."""


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader without anchors/aliases and duplicate keys, with a depth cap."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        line = event.start_mark.line + 1
        if isinstance(event, yaml.AliasEvent):
            raise StrictYamlError(f"line {line}: YAML aliases (*{event.anchor}) are not allowed "
                                  "in a config; write the value out")
        anchor = getattr(event, "anchor", None)
        if anchor is not None:
            raise StrictYamlError(f"line {line}: YAML anchors (&{anchor}) are not allowed in a "
                                  "config; write the value out")
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise StrictYamlError(f"line {line}: nested deeper than {MAX_DEPTH} levels")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: dict[Any, int] = {}
        for key_node, _value in node.value:
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            try:
                first = seen.get(key)
            except TypeError:
                raise StrictYamlError(f"line {line}: a mapping key must be a plain value, "
                                      f"not {type(key).__name__}") from None
            if first is not None:
                where = f"on line {first} and line {line}" if first != line \
                    else f"twice on line {line}"
                raise StrictYamlError(f"duplicate key {key!r} {where}; keep one")
            seen[key] = line
        return super().construct_mapping(node, deep)


def _one_line(text: str, limit: int = 200) -> str:
    flat = " ".join(str(text).split())
    return flat if len(flat) <= limit else flat[:limit - 3] + "..."


def loads(text: str) -> Any:
    """Parse ``text``; raises StrictYamlError (one line) for anything unacceptable."""
    if len(text) > MAX_CHARS:
        raise StrictYamlError(f"{len(text)} characters, more than the {MAX_CHARS} a config "
                              "may have")
    loader = _StrictLoader(text)
    try:
        return loader.get_single_data()
    except StrictYamlError:
        raise
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        what = ", ".join(p for p in (e.context, e.problem) if p)
        raise StrictYamlError(_one_line(f"{where}{what}")) from None
    except yaml.YAMLError as e:
        raise StrictYamlError(_one_line(str(e))) from None
    except (ValueError, OverflowError, RecursionError, MemoryError) as e:
        raise StrictYamlError(_one_line(f"{type(e).__name__}: {e}")) from None
    finally:
        loader.dispose()
