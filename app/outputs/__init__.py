"""Outputs: every consumer of the pipeline's results (recorder, 3D view, SSE; later MAVLink, Foxglove).

Each output implements ``app.outputs.base.Output`` and is fed on the pipeline thread, so none
may block it: an output doing I/O queues to its own thread (``QueuedOutput``). Its settings
are its ``[outputs.NAME]`` section of ``Config``; ``app.compose`` builds the enabled ones.
"""
