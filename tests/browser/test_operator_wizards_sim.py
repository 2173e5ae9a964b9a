"""Headless Chromium does the operator's calibrations on the simulated rig of ``make run`` (sim-uart).

The real server (runtime, waitress) runs ``--source sim-uart``: frames from the simulator,
the IMU through the BNO055 emulator in its own process and the real UART driver. The
camera wizard shows the simulated checkerboard, moved with the page's buttons, up to a
saved calibration; the IMU wizard starts from level 0 and reaches 3 only through the
motions the page offers, then saves; the Calibration page puts the previous file back.
"""

from __future__ import annotations

import pytest
from dashboard_browser_fixtures import browser_page, chromium_or_skip, external

from tests.app.live_server import TOKEN, start_live_server

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# The operator's moves (place, tilt, distance), in the order the guidance asks for them.
MOVES = [("centre", "flat", "mid"), ("top-left", "flat", "mid"), ("top-right", "flat", "mid"),
         ("bottom-right", "flat", "mid"), ("bottom-left", "flat", "mid"), ("top", "flat", "mid"),
         ("bottom", "flat", "mid"), ("left", "flat", "mid"), ("right", "flat", "mid"),
         ("centre", "up", "mid"), ("centre", "down", "mid"), ("centre", "left", "mid"),
         ("centre", "right", "mid"), ("centre", "flat", "near"), ("centre", "up", "near"),
         ("top-left", "flat", "far"), ("bottom-right", "flat", "far"), ("centre", "down", "near"),
         ("top-right", "left", "mid"), ("bottom-left", "right", "mid")]


@pytest.fixture
def sim_uart_server(tmp_path):
    chromium_or_skip()
    from drivers.sim_uart import SimUartRig

    cfg = tmp_path / "cfg"
    cfg.mkdir()
    srv = start_live_server(cfg, rig=SimUartRig("tank", realtime=True))
    try:
        yield srv
    finally:
        wiz = srv.app.extensions.get("seapose.camera_wizard")
        if wiz is not None:
            wiz.close()
        srv.close()


def _samples(page) -> int:
    return int(page.locator("#n-samples").text_content() or 0)


def test_camera_wizard_to_a_saved_calibration_then_back(sim_uart_server, tmp_path):
    from playwright.sync_api import expect

    srv = sim_uart_server
    before = srv.runtime.calibration.camera
    srv.runtime.store.save(srv.runtime.calibration)  # the rig's calibration.json before this session
    with browser_page(tmp_path) as (page, seen):
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(srv.url + f"/static/camera_wizard.html#token={TOKEN}")
        expect(page.locator("#state")).to_have_text("idle", timeout=20_000)
        expect(page.locator("#video")).to_have_css("visibility", "hidden")  # no broken-image icon
        page.click("#start-btn")
        expect(page.locator("#state")).to_contain_text("collecting", timeout=20_000)
        expect(page.locator("#sim-panel")).to_be_visible()
        page.wait_for_function("document.getElementById('video').naturalWidth > 0", timeout=30_000)
        pose = {"place": "centre", "tilt": "flat", "distance": "mid"}
        for place, tilt, distance in MOVES:
            if page.locator("#calibrate-btn").is_enabled():
                break
            n0 = _samples(page)
            for key, value in (("place", place), ("tilt", tilt), ("distance", distance)):
                if pose[key] != value or (key == "place" and (place, tilt, distance) == MOVES[0]):
                    page.click(f"#sim-{key}-{value}")
                    pose[key] = value
            # the board gets there and stays still; the wizard keeps the view or judges it (too like
            # a kept one, ...): anything but "moving" once the board is still
            page.wait_for_function(
                """([n0, target]) => {
                    const pose = document.getElementById('sim-pose').textContent;
                    if (!pose.includes(target + ' (still)')) return false;
                    const v = document.getElementById('verdict').textContent;
                    return parseInt(document.getElementById('n-samples').textContent) > n0 ||
                        v.startsWith('too like') || v.startsWith('image blurred'); }""",
                arg=[n0, f"{place}, {tilt}, {distance}"], timeout=120_000)
        expect(page.locator("#calibrate-btn")).to_be_enabled(timeout=30_000)
        assert _samples(page) >= 12
        page.click("#calibrate-btn")
        expect(page.locator("#state")).to_have_text("result", timeout=120_000)
        fx = float(page.locator("#result-table tr").nth(1).locator("td").nth(1).text_content())
        true_fx = srv.runtime.rig.board_scene.camera.fx
        assert abs(fx - true_fx) / true_fx < 0.02
        page.click("#accept-btn")
        expect(page.locator("#state")).to_have_text("accepted", timeout=20_000)
        expect(page.locator("#sim-panel button").first).to_be_disabled()
        saved = srv.runtime.store.load()
        assert saved.ok and saved.exists
        assert abs(saved.calibration.camera.fx - true_fx) / true_fx < 0.02
        assert not srv.runtime.rig.board_scene.active  # back to the tank scene
        # back to the previous calibration from the Calibration page's history
        page.goto(srv.url + "/static/calibration.html")
        restore = page.locator("#history button", has_text="Restore").first
        expect(restore).to_be_visible(timeout=20_000)
        restore.click()
        page.wait_for_function(
            "() => document.body.innerText.includes('Restored')", timeout=20_000)
        assert errors == []
        assert external(seen) == []
    restored = srv.runtime.store.load().calibration.camera
    assert restored.fx == pytest.approx(before.fx)
    assert srv.runtime.calibration.camera.fx == pytest.approx(before.fx)


def test_imu_wizard_from_level_0_to_3_and_saved(sim_uart_server, tmp_path):
    from playwright.sync_api import expect

    srv = sim_uart_server
    with browser_page(tmp_path) as (page, seen):
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        # no token in the page: the wizard is readable without one
        page.goto(srv.url + "/static/imu_wizard.html")
        expect(page.locator("#sim-panel")).to_be_visible(timeout=30_000)
        page.wait_for_function("document.querySelectorAll('#steps li').length === 4", timeout=30_000)
        levels = srv.get("/api/v1/wizards/imu").json()["levels"]
        assert levels["gyro"] == 0 and levels["accel"] == 0 and levels["sys"] == 0, levels
        assert page.locator("[data-level-num='accel']").text_content() == "0"
        page.evaluate(f"localStorage.setItem('seapose.token', '{TOKEN}')")
        page.click("#btn-start")
        level = "(k) => document.querySelector(`[data-level-num='${k}']`).textContent === '3'"
        page.click("#sim-still")
        page.wait_for_function(level, arg="gyro", timeout=30_000)
        assert page.locator("#steps li.current").get_attribute("data-step") == "mag"
        page.click("#sim-figure8")
        page.wait_for_function(level, arg="mag", timeout=60_000)
        assert page.locator("#steps li.current").get_attribute("data-step") == "accel"
        page.click("#sim-faces")
        page.wait_for_function(level, arg="accel", timeout=90_000)
        page.wait_for_function(level, arg="sys", timeout=30_000)
        expect(page.locator("#complete")).to_be_visible(timeout=10_000)
        assert page.locator("#faces div.done").count() >= 5
        page.click("#btn-save")
        page.wait_for_function("document.getElementById('action-msg').textContent.startsWith('Saved 22')",
                               timeout=20_000)
        res = srv.runtime.store.load()
        assert res.ok and res.calibration.imu.bno055_offsets is not None
        assert any(res.calibration.imu.bno055_offsets)
        assert res.calibration.imu.levels == {"sys": 3, "gyro": 3, "accel": 3, "mag": 3}
        page.click("#sim-dive")
        expect(page.locator("#sim-now")).to_contain_text("simulated dive")
        assert errors == []
        assert external(seen) == []
