"""The kernel: geometry, the sample types, units and the error bases. It imports nothing of seapose's.

drivers, fusion, calibration_store and app all import it; the layering contract in pyproject
(``[tool.importlinter]``, run by ``make test``) keeps it at the bottom.
"""
