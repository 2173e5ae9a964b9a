"""Tests of app/commands/."""
