"""Lytro Illum over USB + ADB: :class:`drivers.illum.camera.IllumCamera` and its pyusb transport."""
