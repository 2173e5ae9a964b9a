"""Headless chromium opens the dashboard: no external request, video and IMU live, the 3D view renders."""

from __future__ import annotations

import time

import pytest
from dashboard_browser_fixtures import browser_page, chromium_or_skip, external

from tests.app.live_server import TOKEN, free_port, start_live_server

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    chromium_or_skip()
    from app.outputs.viz3d import Viz3D

    srv = start_live_server(tmp_path_factory.mktemp("cfg"))
    viz = Viz3D(host="127.0.0.1", port=free_port())
    srv.runtime.add_output(viz)  # the runtime runs: started at once, fed from the next event
    srv.viz = viz  # the iframe is switched on only in the 3D test (software WebGL is costly on 2 cores)
    yield srv
    srv.close()  # the runtime closes its outputs, the 3D view among them


def test_dashboard_loads_offline_with_live_video_and_imu(live, tmp_path):
    with browser_page(tmp_path) as (page, seen):
        page.goto(live.url + "/", wait_until="domcontentloaded")
        page.wait_for_function("() => window.seaposeStats && window.seaposeStats.imu >= 3")
        page.wait_for_function("() => { const i = document.getElementById('video');"
                               " return i.complete && i.naturalWidth === 640; }")
        box = page.locator("#video").bounding_box()
        shot1 = page.screenshot(clip=box)
        first = page.locator("#a-z").inner_text()
        imu1 = page.evaluate("() => window.seaposeStats.lastImu.t_ns")
        time.sleep(1.0)
        shot2 = page.screenshot(clip=box)
        imu2 = page.evaluate("() => window.seaposeStats.lastImu.t_ns")
        assert shot1 != shot2, "the video did not change"
        assert imu2 > imu1 and first not in ("", "–")
        levels = page.locator("[data-level-num='gyro']").inner_text()
        assert levels in ("0", "1", "2", "3")
        # one EventSource only, and the page asked for nothing outside this machine
        n_streams = sum(1 for u in seen if "/api/v1/stream" in u)
        assert n_streams == 1, [u for u in seen if "/api/v1/stream" in u]
        assert external(seen) == []
        assert page.locator("#noauth-banner").is_hidden()


@pytest.fixture
def with_3d(live):
    live.app.config["VISER_PORT"] = live.viz.port
    yield live
    live.app.config["VISER_PORT"] = None


def test_viser_iframe_connects_and_webgl_renders(with_3d, tmp_path):
    live = with_3d
    with browser_page(tmp_path) as (page, seen):
        sockets: list[str] = []
        page.on("websocket", lambda ws: sockets.append(ws.url))
        page.goto(live.url + "/", wait_until="domcontentloaded")
        frame_el = page.wait_for_selector("#view3d:not(.hidden)")
        assert f":{live.viz.port}/" in frame_el.get_attribute("src")
        frame = frame_el.content_frame()
        frame.wait_for_selector("canvas", state="attached", timeout=30000)
        deadline = time.monotonic() + 20
        while not any(f":{live.viz.port}" in s for s in sockets) and time.monotonic() < deadline:
            page.wait_for_timeout(200)
        assert any(f":{live.viz.port}" in s for s in sockets), f"no websocket to viser: {sockets}"
        frame.wait_for_function("() => [...document.querySelectorAll('canvas')].some(c => c.width > 0)",
                                timeout=30000)
        info = frame.evaluate("""() => {
            const all = [...document.querySelectorAll('canvas')].filter(c => c.width > 0)
                .sort((a, b) => b.width * b.height - a.width * a.height);
            const c = all.find(c => c.getContext('webgl2') || c.getContext('webgl'));
            if (!c) return null;
            const gl = c.getContext('webgl2') || c.getContext('webgl');
            const dbg = gl.getExtension('WEBGL_debug_renderer_info');
            const r = dbg ? gl.getParameter(dbg.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
            return {renderer: r,
                    w: c.width, h: c.height, lost: gl.isContextLost()};
        }""")
        assert info is not None, "viser drew no WebGL canvas"
        assert info["renderer"] and not info["lost"] and info["w"] > 0, info
        page.wait_for_timeout(1500)
        assert external(seen) == [], external(seen)
        assert live.viz.updates > 10


def test_token_flow_in_the_browser(live, tmp_path):
    with browser_page(tmp_path) as (page, _seen):
        page.goto(live.url + "/", wait_until="domcontentloaded")
        status = page.evaluate("""async () => (await fetch('/api/v1/auth/check', {method: 'POST'})).status""")
        assert status == 401
        page.click("#token-btn")
        page.fill("#token-input", "wrong")
        page.click("#token-dialog button[value=ok]")
        page.wait_for_function("() => document.getElementById('token-msg').textContent.length > 0")
        page.fill("#token-input", TOKEN)
        page.click("#token-dialog button[value=ok]")
        page.wait_for_function("() => localStorage.getItem('seapose.token') !== null")
        status = page.evaluate("""async () => (await fetch('/api/v1/auth/check', {method: 'POST',
            headers: {Authorization: 'Bearer ' + localStorage.getItem('seapose.token')}})).status""")
        assert status == 200
        # kept: a reload does not ask again
        page.reload(wait_until="domcontentloaded")
        assert page.evaluate("() => localStorage.getItem('seapose.token')") == TOKEN
        assert page.locator("#token-btn").inner_text() == "Token set"


def test_token_from_the_logged_url_is_kept(live, tmp_path):
    with browser_page(tmp_path) as (page, _seen):
        page.goto(live.url + f"/#token={TOKEN}", wait_until="domcontentloaded")
        page.wait_for_function("() => localStorage.getItem('seapose.token') !== null")
        assert "token" not in page.url


def test_small_screen_shows_the_top_down_plot(with_3d, tmp_path):
    live = with_3d
    with browser_page(tmp_path, viewport=(420, 900)) as (page, _seen):
        page.goto(live.url + "/", wait_until="domcontentloaded")
        page.wait_for_function("() => window.seaposeStats && window.seaposeStats.status >= 1")
        assert page.locator("#plot2d").is_visible()
        # the 3D view gives way on small screens: it says why, and viser is not loaded at all
        page.wait_for_selector("#view3d-off:not(.hidden)")
        assert "narrow screen" in page.locator("#view3d-off").inner_text()
        assert not page.locator("#view3d").is_visible()
        assert page.evaluate("document.getElementById('view3d').getAttribute('src')") in (None, "")


def test_pose_changes_on_the_page_with_the_simulated_rig(tmp_path):
    """With the simulator: the page's tag-based pose values change over time."""
    from drivers.sim.rig import SimRig

    srv = start_live_server(tmp_path / "cfg", rig=SimRig("bench", seed=0, realtime=True))
    try:
        with browser_page(tmp_path) as (page, seen):
            page.goto(srv.url + "/", wait_until="domcontentloaded")
            page.wait_for_function("() => document.getElementById('t-x').textContent !== '–'", timeout=30000)
            x1 = [page.locator(f"#t-{k}").inner_text() for k in ("x", "y", "z", "yaw")]
            page.wait_for_timeout(1500)
            x2 = [page.locator(f"#t-{k}").inner_text() for k in ("x", "y", "z", "yaw")]
            assert x1 != x2, "the pose did not change"
            assert int(page.locator("#t-ntags").inner_text()) >= 1
            assert external(seen) == []
    finally:
        srv.close()


def test_calibration_page_upload_history_restore_and_tag_edit(live, tmp_path):
    import json

    from calibration_store.schema import Calibration

    doc = Calibration().to_dict()
    doc["camera"]["K"][0][0] = 633.25
    upload = tmp_path / "calibration.json"
    upload.write_text(json.dumps(doc))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": "seapose.calibration/1", "camera": {"K": [[-1, 0, 1]]}}))
    with browser_page(tmp_path) as (page, seen):
        page.goto(live.url + f"/static/calibration.html#token={TOKEN}", wait_until="domcontentloaded")
        page.wait_for_function("() => document.getElementById('cam-f').textContent !== '–'")
        page.set_input_files("#upload", str(upload))
        page.wait_for_function("() => document.getElementById('cam-f').textContent.startsWith('633.25')")
        assert live.runtime.calibration.camera.fx == 633.25
        page.set_input_files("#upload", str(bad))
        page.wait_for_function("() => document.getElementById('cal-msg').textContent.includes('refused')")
        assert "camera.K" in page.locator("#cal-msg").inner_text()
        assert live.runtime.calibration.camera.fx == 633.25
        page.set_input_files("#upload", str(upload))  # a second save puts the first in history
        page.wait_for_selector("#history button")
        page.locator("#history button").first.click()
        page.wait_for_function("() => document.getElementById('cal-msg').textContent.startsWith('Restored')")
        if live.runtime.tagmap.tags:
            tid = live.runtime.tagmap.tags[0].id
            row = page.locator(f"#tags tr[data-id='{tid}']")
            row.locator("input").first.fill("0.2")
            row.locator("button", has_text="Save").click()
            page.wait_for_function(f"() => document.getElementById('tm-msg').textContent"
                                   f" === 'Tag {tid} saved.'")
            assert live.runtime.tagmap.by_id()[tid].size == 0.2
        assert external(seen) == []
