"""The bases of seapose's error tree, so that every layer can raise and catch them without
importing another layer (a driver's error reaches the app as a ``SeaposeError``)."""

from __future__ import annotations


class SeaposeError(Exception):
    """Base of every error seapose raises on purpose (bad input, a failed device, a bad file)."""


class SourceError(SeaposeError, ValueError):
    """An unknown or unusable ``--source``, or a recording that cannot be read."""
