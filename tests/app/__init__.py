"""Tests of app/: one subfolder a subpackage of app, shared fixtures in conftest.py."""
