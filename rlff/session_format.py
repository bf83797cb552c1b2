"""Compatibility name for :mod:`rlff.session`, where the session file format now lives
(layout, writer, reader, integrity check, recovery). New code imports ``rlff.session``."""

from rlff.session import *  # noqa: F403 - this module is exactly rlff.session's public API
from rlff.session import __all__  # noqa: F401
