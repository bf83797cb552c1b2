"""Generate the README's config reference from the settings models themselves.

``python -m acquisition.config_reference`` prints Markdown; a test checks the README holds
exactly this text, so the reference cannot drift from the code.
"""

from __future__ import annotations

import typing
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

import acquisition.backends  # noqa: F401  (registers every backend)
from acquisition.config import CaptureSection, EmulateSection, QualitySection, SessionSection
from acquisition.trajectory import TrajectorySpec
from drivers.registry import ARMS, CAMERAS, SYNC_BOXES
from drivers.settings import ExposureSettings

BEGIN = "<!-- config-reference:begin -->"
END = "<!-- config-reference:end -->"


def _default(field: Any) -> str:
    if field.default is not PydanticUndefined:
        return f"`{field.default!r}`" if field.default is not None else "`None`"
    if field.default_factory is not None:
        return "(see below)" if isinstance(field.default_factory(), BaseModel) else \
            f"`{field.default_factory()!r}`"
    return "**required**"


def _table(title: str, model: type[BaseModel], skip: tuple[str, ...] = ()) -> str:
    rows = [f"**{title}**", "", "| key | default | meaning |", "|---|---|---|"]
    for name, field in model.model_fields.items():
        if name in skip:
            continue
        desc = (field.description or "").replace("|", "/")
        rows.append(f"| `{name}` | {_default(field)} | {desc} |")
    return "\n".join(rows) + "\n"


def reference() -> str:
    parts = [_table("session", SessionSection), _table("capture", CaptureSection)]
    for registry in (ARMS, CAMERAS, SYNC_BOXES):
        for t in registry.types():
            parts.append(_table(f"{registry.role} (type: {t})", registry.settings_cls(t)))
    parts.append(_table("camera.exposure", ExposureSettings))
    for cls in typing.get_args(typing.get_args(TrajectorySpec)[0]):  # every trajectory type
        name = cls.model_fields["type"].annotation.__args__[0]  # type: ignore[union-attr]
        parts.append(_table(f"trajectory (type: {name})", cls))
    parts.append(_table("quality", QualitySection))
    parts.append(_table("emulate", EmulateSection))
    return "\n".join(parts)


def readme_block() -> str:
    return f"{BEGIN}\n{reference()}{END}"


def update_readme(path: str = "README.md") -> bool:
    """Rewrite the block between the markers in ``path``; True if it changed."""
    from pathlib import Path

    p = Path(path)
    text = p.read_text()
    start, end = text.index(BEGIN), text.index(END) + len(END)
    new = text[:start] + readme_block() + text[end:]
    p.write_text(new)
    return new != text


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["--write"]:
        print("README.md updated" if update_readme() else "README.md already up to date")
    else:
        print(reference())
