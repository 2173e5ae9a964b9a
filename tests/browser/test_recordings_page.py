"""Headless Chromium records, lists, downloads, reports and deletes on the Recordings page (simulated rig)."""

from __future__ import annotations

import pytest
from dashboard_browser_fixtures import browser_page, chromium_or_skip, external

from tests.app.live_server import TOKEN, start_live_server

pytestmark = pytest.mark.browser


def test_record_list_download_report_delete(tmp_path):
    from playwright.sync_api import expect

    chromium_or_skip()
    cfg = tmp_path / "cfg"
    cfg.mkdir()
    srv = start_live_server(cfg, extra={"RECORDINGS_DIR": str(cfg)})
    try:
        with browser_page(tmp_path, viewport=(1280, 900)) as (page, seen):
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(srv.url + f"/static/recordings.html#token={TOKEN}")
            expect(page.locator("#recs-empty")).to_be_visible(timeout=20_000)
            page.fill("#rec-name", "dive1")
            page.click("#rec-start")
            expect(page.locator("#rec-live")).to_contain_text("recording dive1.mcap", timeout=20_000)
            expect(page.locator("#rec-stop")).to_be_enabled()
            # the live duration and size grow while it records
            page.wait_for_function("""() => { const m = /: ([0-9.]+) s, ([0-9.]+) (KB|MB)/.exec(
                document.getElementById('rec-live').textContent); return m && parseFloat(m[1]) >= 2; }""",
                                   timeout=30_000)
            live = page.locator("tr.live[data-name='dive1.mcap']")
            expect(live).to_be_visible()
            # on a loaded machine the simulator may render few frames: record until some are in
            expect(live).to_contain_text("/camera/image", timeout=60_000)
            page.click("#rec-stop")
            expect(page.locator("#rec-live")).to_have_text("not recording", timeout=20_000)
            row = page.locator("tr[data-name='dive1.mcap']")
            expect(row).to_contain_text("complete", timeout=20_000)
            expect(row).to_contain_text("/camera/image")
            expect(row).to_contain_text("/imu")
            assert "20" in row.locator("td").nth(1).text_content()  # a UTC start time
            # download: the browser gets the very file
            with page.expect_download(timeout=30_000) as dl:
                row.locator("a.dl").click()
            got = tmp_path / "downloaded.mcap"
            dl.value.save_as(got)
            assert got.read_bytes() == (cfg / "dive1.mcap").read_bytes()
            # the replay report, made by the same pipeline as `seapose replay`
            row.locator("button.report").click()
            expect(page.locator("#report-state")).to_contain_text("done", timeout=240_000)
            expect(page.locator("#report-table")).to_contain_text("frames / with a tag pose")
            expect(page.locator("#report-table")).to_contain_text("rmse")  # a simulated recording has truth
            page.wait_for_function("""() => [...document.querySelectorAll('#report-plots img')]
                .some((i) => i.naturalWidth > 0)""", timeout=30_000)
            # delete: a second press confirms
            row.locator("button.delete").click()
            expect(row.locator("button.delete")).to_have_text("Really delete?")
            assert (cfg / "dive1.mcap").exists()
            row.locator("button.delete").click()
            expect(page.locator("tr[data-name='dive1.mcap']")).to_have_count(0, timeout=20_000)
            expect(page.locator("#recs-empty")).to_be_visible()
            assert not (cfg / "dive1.mcap").exists()
            assert errors == []
            assert external(seen) == []
    finally:
        jobs = srv.app.extensions.get("seapose.recording_reports")
        if jobs is not None:
            jobs.close()
        srv.close()
