"""Headless Chromium on the Calibration page: the tag map's family selector lists every family, a
family whose ids do not cover the map is refused with the tag named, another one is applied."""

from __future__ import annotations

import pytest
from dashboard_browser_fixtures import ARGS, chromium_or_skip

from tests.app.live_server import TOKEN, start_live_server

pytestmark = pytest.mark.browser


def test_family_selector(tmp_path):
    from playwright.sync_api import expect, sync_playwright

    chromium_or_skip()
    live = start_live_server(tmp_path)
    try:
        n_tags = len(live.runtime.tagmap.tags)  # the tank's 35: ids 0..34
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium_or_skip(), args=ARGS)
            try:
                page = browser.new_page()
                page.add_init_script(f"localStorage.setItem('seapose.token', '{TOKEN}')")
                errors: list[str] = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(f"{live.url}/static/calibration.html")
                sel = page.locator("#tm-family")
                expect(sel.locator("option")).to_have_count(8, timeout=10_000)
                expect(sel).to_have_value("tag36h11")
                sel.select_option("tag16h5")  # 30 ids: the map's 30..34 do not fit
                expect(page.locator("#tm-msg")).to_contain_text("tag16h5 id 0..29", timeout=10_000)
                expect(sel).to_have_value("tag36h11")
                assert live.runtime.tagmap.family == "tag36h11"
                sel.select_option("tag25h9")  # 35 ids: they do
                expect(page.locator("#tm-msg")).to_contain_text("set to tag25h9", timeout=10_000)
                expect(sel).to_have_value("tag25h9")
                assert live.runtime.tagmap.family == "tag25h9" and len(live.runtime.tagmap.tags) == n_tags
                assert errors == []
            finally:
                browser.close()
    finally:
        live.close()
