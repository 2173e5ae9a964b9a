"""Tests of app/wizards/."""
