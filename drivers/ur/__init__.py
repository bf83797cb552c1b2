"""Universal Robots arm over RTDE (``ur-rtde``): :class:`drivers.ur.arm.URArm` and its settings."""
