"""Recordings: the MCAP channel format, the writer, the reader and the replay rig, side by side.

- ``format``: DESIGN.md's channel table, and the encoders / decoders of each channel;
- ``writer``: ``Recorder``, the MCAP writer with its background thread;
- ``reader``: ``Recording``, which indexes a file (complete or cut short) and reads its messages;
- ``replay``: ``ReplayRig``, a recording behind the ``Rig`` interface.
"""
