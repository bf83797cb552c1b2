"""Protocol-level emulators (UR controller: RTDE, script port, dashboard; Illum ADB device on a
fake USB bus; serial sync box) so the real driver code runs in CI without hardware."""
