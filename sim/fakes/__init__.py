"""Stateful simulators of the driver interfaces (arm, LF camera) that the orchestrator drives in
tests and in ``type: sim`` sessions; they enforce the real preconditions and inject faults."""
