"""Headless chromium walks the BNO055 wizard page against the emulated chip (scripted motion) and saves."""

from __future__ import annotations

import time

import pytest
from dashboard_browser_fixtures import browser_page, chromium_or_skip, external

from tests.app.live_server import TOKEN
from tests.app.wizards.imu_motion import ScriptedMotion, start_emulated_server

pytestmark = pytest.mark.browser


def test_wizard_page_walks_steps_and_saves(tmp_path):
    chromium_or_skip()
    msg = "() => document.getElementById('action-msg').textContent.startsWith('{}')"
    # a long still phase: the page must see the restarted script at its first step, "gyro"
    srv = start_emulated_server(tmp_path / "cfg", TOKEN, motion=ScriptedMotion(still_s=4.0))
    try:
        with browser_page(tmp_path) as (page, seen):
            page.goto(srv.url + f"/static/imu_wizard.html#token={TOKEN}", wait_until="domcontentloaded")
            page.wait_for_selector("#steps li")
            # chromium's start-up on a loaded host can outlast the first faces: script from here
            srv.motion.restart()
            page.click("#btn-start")
            page.wait_for_function("() => { const li = document.querySelector('#steps li.current');"
                                   " return li && li.dataset.step === 'gyro'; }", timeout=60_000)
            steps: list[str] = []
            t_end = time.monotonic() + srv.motion.total_s + 20
            while time.monotonic() < t_end:
                cur = page.evaluate("""() => { const li = document.querySelector('#steps li.current');
                    return li ? li.dataset.step : (document.querySelectorAll('#steps li.done').length === 4
                    ? 'done' : null); }""")
                if cur and (not steps or steps[-1] != cur):
                    steps.append(cur)
                n_faces = page.locator("#faces div.done").count()
                if cur == "done" and n_faces == 6:
                    break
                page.wait_for_timeout(150)
            order = ["gyro", "mag", "accel", "system", "done"]
            assert steps == order, steps
            assert page.locator("#faces div.done").count() == 6
            assert page.locator("#complete").is_visible()
            assert "power-off" in page.locator("#power-warning").inner_text()
            page.click("#btn-straighten")
            page.wait_for_function("() => !document.getElementById('straight-note').classList"
                                   ".contains('hidden')")
            page.click("#btn-save")
            page.wait_for_function(msg.format("Saved 22"))
            res = srv.store.load()
            assert res.ok and res.calibration.imu.bno055_offsets is not None
            assert res.calibration.imu.levels["sys"] == 3
            page.click("#btn-load")
            page.wait_for_function(msg.format("Loaded"))
            assert external(seen) == []
    finally:
        srv.close()
