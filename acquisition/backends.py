"""The one place that imports every backend so it registers with :mod:`drivers.registry`.

Importing this module registers them all. Real drivers import their vendor SDKs lazily (inside
``connect``), so this is cheap. To add a backend, import its module here.
"""

from __future__ import annotations

import drivers.illum.camera
import drivers.sync_box.box
import drivers.ur.arm
import sim.fakes.arm
import sim.fakes.camera

BACKEND_MODULES = tuple(m.__name__ for m in (
    sim.fakes.arm, sim.fakes.camera, drivers.ur.arm, drivers.illum.camera, drivers.sync_box.box))
