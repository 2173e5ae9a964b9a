"""Headless Chromium walks the camera wizard page: start, live view, progress, calibrate, drop, accept."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from dashboard_browser_fixtures import ARGS, chromium_or_skip

from tests.app.live_server import stop_wsgi_server
from tests.app.wizards.board_runtime import TRUE_CAMERA, BoardRuntime, quick_camera

pytestmark = pytest.mark.browser

TOKEN = "camera-wizard-browser-token-0123456789"


@pytest.fixture
def server(tmp_path, port):
    chromium_or_skip()
    from app.server import create_app, create_wsgi_server
    from calibration_store.store import CalibrationStore

    store = CalibrationStore(tmp_path / "calibration.json")
    rt = BoardRuntime(quick_camera(seed=1), store=store)
    app = create_app(overrides={
        "API_TOKEN": TOKEN, "CONFIG_DIR": str(tmp_path), "DATA_DIR": str(tmp_path),
        "RECORDINGS_DIR": str(tmp_path)}, runtime=rt)
    srv = create_wsgi_server(app, "127.0.0.1", port)
    thread = threading.Thread(target=srv.run, daemon=True, name="waitress-camera-wizard")
    thread.start()
    yield f"http://127.0.0.1:{port}", rt, store
    wiz = app.extensions.get("seapose.camera_wizard")
    if wiz is not None:
        wiz.close()
    rt.stop()
    stop_wsgi_server(srv, thread)


def test_walk_the_wizard_page(server):
    from playwright.sync_api import expect, sync_playwright

    url, rt, store = server
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium_or_skip(), args=ARGS)
        try:
            page = browser.new_page()
            page.add_init_script(f"localStorage.setItem('seapose.token', '{TOKEN}')")
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{url}/static/camera_wizard.html")
            expect(page.locator("#state")).to_have_text("idle", timeout=10_000)
            page.fill("#board-cols", "10")
            page.fill("#board-rows", "7")
            page.fill("#board-square", "25")
            page.click("#start-btn")
            expect(page.locator("#state")).to_contain_text("collecting", timeout=10_000)
            # the live view shows frames, samples are kept, the bars fill and the coverage map is drawn
            page.wait_for_function("document.getElementById('video').naturalWidth > 0", timeout=20_000)
            page.wait_for_function("parseInt(document.getElementById('n-samples').textContent) >= 3",
                                   timeout=60_000)
            assert page.locator("#guidance li").count() >= 1
            assert page.locator("#thumbs img").count() >= 3
            expect(page.locator("#calibrate-btn")).to_be_enabled(timeout=90_000)
            assert page.locator("#pct-X").text_content() == "100%"
            painted = page.evaluate("""() => {
                const c = document.getElementById('coverage');
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let green = 0;
                for (let i = 0; i < d.length; i += 4) if (d[i + 1] > d[i] + 40) green++;
                return green; }""")
            assert painted > 1000
            page.click("#calibrate-btn")
            expect(page.locator("#result-panel")).to_be_visible(timeout=30_000)
            expect(page.locator("#state")).to_have_text("result")
            rows = page.locator("#views-table tbody tr")
            n_views = rows.count()
            assert n_views >= 12
            fx_text = page.locator("#result-table tr").nth(1).locator("td").nth(1).text_content()
            assert abs(float(fx_text) - TRUE_CAMERA.fx) / TRUE_CAMERA.fx < 0.01
            assert "Held-out" in page.locator("#held-out").text_content()
            page.wait_for_function("document.getElementById('undistorted').naturalWidth > 0", timeout=20_000)
            # drop one view: the table is recomputed without it
            rows.nth(0).locator("button.drop").click()
            expect(rows).to_have_count(n_views - 1, timeout=30_000)
            page.click("#accept-btn")
            expect(page.locator("#state")).to_have_text("accepted", timeout=10_000)
            expect(page.locator("#guidance")).to_contain_text("Saved")
            assert errors == []
        finally:
            browser.close()
    saved = store.load()
    assert saved.ok and saved.exists
    assert abs(saved.calibration.camera.fx - TRUE_CAMERA.fx) / TRUE_CAMERA.fx < 0.01
    assert np.allclose(rt.calibration.camera.K, saved.calibration.camera.K)
