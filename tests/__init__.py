"""The test suite: tests/app is a package mirroring app/, so its helpers import as `tests.app.<module>`."""
