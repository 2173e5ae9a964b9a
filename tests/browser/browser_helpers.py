"""Helpers of the browser tests: chromium's path and flags, a Playwright page on it, off-machine requests.

The fixtures built on them (``chromium``, ``browser_page``) are in ``tests/browser/conftest.py``.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import urlparse

CHROMIUM = os.environ.get("SEAPOSE_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def chromium_path() -> str | None:
    """Debian's chromium (``$SEAPOSE_CHROMIUM`` or on the PATH), or None."""
    return CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium")


@contextmanager
def open_page(exe: str, tmp_path: Path, *, viewport=(1280, 900)):
    """A fresh persistent context (temp --user-data-dir) and one page; yields (page, requests list)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"), executable_path=exe, headless=True, args=ARGS,
            viewport={"width": viewport[0], "height": viewport[1]})
        requests_seen: list[str] = []
        ctx.on("request", lambda r: requests_seen.append(r.url))
        page = ctx.pages[0] if ctx.pages else ctx.new_page()
        page.set_default_timeout(15000)
        try:
            yield page, requests_seen
        finally:
            ctx.close()


def external(urls: list[str]) -> list[str]:
    """Requests that left this machine (anything but loopback, data: and blob:)."""
    out = []
    for u in urls:
        pr = urlparse(u)
        if pr.scheme in ("data", "blob", "about", "chrome", "chrome-extension", "devtools"):
            continue
        if pr.hostname not in ("127.0.0.1", "localhost", "::1"):
            out.append(u)
    return out
