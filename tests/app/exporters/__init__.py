"""Tests of app/exporters/."""
