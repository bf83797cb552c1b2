"""Backends register by their config ``type``; the registry validates settings and builds them.

A backend module decorates its class::

    @ARMS.register("sim", SimArmSettings)
    class FakeArm(Arm): ...

and is imported by :mod:`acquisition.backends` (the one place that wires packages together).
Vendor SDKs are imported inside the backends' ``connect()``, so registering costs nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from pydantic import BaseModel

from drivers.base import Arm, LightFieldCamera, NullSyncBox, SyncBox
from drivers.clock import Clock
from drivers.errors import BackendNotFound
from drivers.settings import ArmSettings, CameraSettings, SyncSettings

T = TypeVar("T")
S = TypeVar("S")
Factory = Callable[[Any, "BuildContext"], T]


@dataclass(frozen=True)
class BuildContext:
    """What a backend may need besides its settings: the clock, and shared objects looked up
    by type with :meth:`get` (the simulated rig that the fake arm and camera share, a USB bus
    override for the Illum driver). ``drivers`` defines no simulator types; each backend asks
    for the type it knows."""

    clock: Clock
    shared: tuple[object, ...] = ()

    def get(self, cls: type[S]) -> S | None:
        """The shared object of type ``cls``, or None when the session has none."""
        return next((o for o in self.shared if isinstance(o, cls)), None)


@dataclass(frozen=True)
class Backend(Generic[T]):
    type: str
    settings_cls: type[BaseModel]
    factory: Callable[[Any, BuildContext], T]


class Registry(Generic[T]):
    """Backends of one hardware role, keyed by config ``type``."""

    def __init__(self, role: str) -> None:
        self.role = role
        self._backends: dict[str, Backend[T]] = {}

    def register(self, type_name: str, settings_cls: type[BaseModel]
                 ) -> Callable[[Factory[T]], Factory[T]]:
        """Decorator registering a backend class or factory ``(settings, context) -> T``."""

        def decorate(factory: Factory[T]) -> Factory[T]:
            if type_name in self._backends:
                raise ValueError(f"{self.role} backend {type_name!r} registered twice")
            self._backends[type_name] = Backend(type_name, settings_cls, factory)
            return factory
        return decorate

    def types(self) -> list[str]:
        return sorted(self._backends)

    def get(self, type_name: str) -> Backend[T]:
        try:
            return self._backends[type_name]
        except KeyError:
            raise BackendNotFound(
                f"{self.role}.type={type_name!r} is not a known backend; "
                f"choose one of {self.types()}") from None

    def settings_cls(self, type_name: str) -> type[BaseModel]:
        return self.get(type_name).settings_cls

    def build(self, settings: BaseModel, context: BuildContext) -> T:
        """Construct (not connect) the backend named by ``settings.type``."""
        return self.get(str(settings.type)).factory(settings, context)


ARMS: Registry[Arm] = Registry("arm")
CAMERAS: Registry[LightFieldCamera] = Registry("camera")
SYNC_BOXES: Registry[SyncBox] = Registry("sync")

SYNC_BOXES.register("none", SyncSettings)(lambda s, ctx: NullSyncBox(s, ctx.clock))

__all__ = ["ARMS", "CAMERAS", "SYNC_BOXES", "ArmSettings", "BuildContext", "CameraSettings",
           "Registry", "SyncSettings"]
