"""Tests of app/config/."""
