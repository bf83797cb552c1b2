"""Watching a session live in Foxglove: the WebSocket server and its bounded queues
(``server.py``), the planned path and frusta (``layout.py``), the on-line SfM result
(``sfm.py``) and replaying a recorded session (``replay.py``)."""
