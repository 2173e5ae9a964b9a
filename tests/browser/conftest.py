"""Fixtures of the browser tests: Debian's chromium (or a skip) and a fresh Playwright page on it."""

from __future__ import annotations

import logging

import pytest

from tests.browser.browser_helpers import chromium_path, open_page

log = logging.getLogger(__name__)


@pytest.fixture(scope="session")
def chromium() -> str:
    """The chromium executable; the test is skipped when it is not installed."""
    path = chromium_path()
    if not path:
        pytest.skip("Debian's chromium is not installed (make test installs it with apt-get)")
    return path


@pytest.fixture
def browser_page(chromium, tmp_path):
    """``browser_page(viewport=(w, h))``: a context manager yielding (page, requests seen), in a
    fresh profile under the test's ``tmp_path``."""

    def open_(*, viewport=(1280, 900)):
        return open_page(chromium, tmp_path, viewport=viewport)

    return open_
