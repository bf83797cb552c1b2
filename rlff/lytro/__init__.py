"""The Lytro camera's formats: LFR/LFP container, raw packings, frame metadata, white-image
calibration and decoding of a raw lenslet image into a calibrated :class:`rlff.LightField`."""
