"""Headless Chromium on the dashboard: the filter state in the pill, recovery from a server restart
without a reload, a refused video stream said on the page, and a 360 px screen with no sideways scroll."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from tests.app.live_server import TOKEN, LiveServer, free_port, make_rig, stop_wsgi_server
from tests.browser.browser_helpers import external

pytestmark = pytest.mark.browser


def _serve(config_dir: Path, port: int, extra: dict | None = None) -> LiveServer:
    """The real server (runtime over the simulated rig, waitress) on a given port."""
    from app.compose import build_runtime
    from app.config import Config
    from app.server import create_app, create_wsgi_server
    from calibration_store.store import CalibrationStore

    runtime = build_runtime(Config(), make_rig(), store=CalibrationStore(config_dir / "calibration.json"))
    runtime.start()
    config = {"AUTH": True, "API_TOKEN": TOKEN, "CONFIG_DIR": str(config_dir), "DATA_DIR": str(config_dir),
              "RECORDINGS_DIR": str(config_dir)}
    config.update(extra or {})
    app = create_app(overrides=config, runtime=runtime)
    server = create_wsgi_server(app, "127.0.0.1", port)
    thread = threading.Thread(target=server.run, name="waitress-recovery", daemon=True)
    thread.start()
    return LiveServer(f"http://127.0.0.1:{port}", app, runtime, server, thread, config_dir)


def _close(srv: LiveServer) -> None:
    stop_wsgi_server(srv.server, srv.thread)
    srv.runtime.stop()


def test_pill_state_and_recovery_after_a_server_restart(chromium, browser_page, tmp_path):
    port = free_port()
    srv = _serve(tmp_path, port)
    try:
        with browser_page() as (page, seen):
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(srv.url + "/")
            # the pill tells the filter's state, in colour (the tank run starts on its tags)
            page.wait_for_function("""() => { const p = document.getElementById('state-pill');
                return ['initializing', 'tracking', 'coasting', 'lost'].includes(p.dataset.state); }""",
                                   timeout=30_000)
            # its colour follows the state (on a loaded machine the filter may not be tracking yet)
            colour = {"tracking": "ok", "initializing": "warn", "coasting": "warn", "lost": "bad"}
            # state, class and text read in one go: the pill may change between two reads (tracking
            # to coasting when a loaded host delays frames past the tracking timeout)
            st, cls, text = page.evaluate("""() => { const p = document.getElementById('state-pill');
                return [p.dataset.state, p.className, p.textContent]; }""")
            assert colour[st] in cls.split()
            if st == "coasting":
                assert "since a tag" in text
            page.wait_for_function("document.getElementById('f-sigma-att').textContent !== '–'",
                                   timeout=30_000)
            page.wait_for_function("document.getElementById('video').naturalWidth > 0", timeout=30_000)
            _close(srv)
            page.wait_for_function("document.getElementById('state-pill').dataset.state === 'reconnecting'",
                                   timeout=30_000)
            expect_text = page.locator("#state-pill").text_content()
            assert "reconnecting" in expect_text
            n_before = len(seen)
            srv = _serve(tmp_path, port)
            t_back = time.monotonic()
            # no reload: the events and the video come back by themselves
            page.wait_for_function("document.getElementById('state-pill').dataset.state !== 'reconnecting'",
                                   timeout=30_000)
            back_s = time.monotonic() - t_back
            page.wait_for_function("""() => performance.getEntriesByType('navigation').length === 1 &&
                document.getElementById('video').src.includes('t=')""", timeout=10_000)
            later = seen[n_before:]
            assert any("/api/v1/camera.mjpg" in u for u in later), later
            assert any("/api/v1/stream" in u for u in later), later
            page.wait_for_function("document.getElementById('video').naturalWidth > 0", timeout=30_000)
            print(f"events back {back_s:.1f} s after the server's return")
            assert errors == []
            assert external(seen) == []
    finally:
        _close(srv)


def test_a_refused_video_stream_is_said_on_the_page(chromium, browser_page, tmp_path):
    srv = _serve(tmp_path, free_port(), {"MAX_MJPEG_STREAMS": 0})
    try:
        with browser_page() as (page, _):
            page.goto(srv.url + "/")
            page.wait_for_function("document.getElementById('video-msg').textContent.includes('503')",
                                   timeout=30_000)
            assert "too many concurrent mjpeg streams" in page.locator("#video-msg").text_content()
    finally:
        _close(srv)


def test_360_px_no_sideways_scroll_and_no_viser(chromium, browser_page, tmp_path):
    viser_port = free_port()  # nothing listens there: the page must not even try
    srv = _serve(tmp_path, free_port(), {"VISER_PORT": viser_port})
    try:
        pages = ["/", "/static/imu_wizard.html", "/static/camera_wizard.html", "/static/calibration.html",
                 "/static/recordings.html", "/static/survey.html"]
        with browser_page(viewport=(360, 800)) as (page, seen):
            for path in pages:
                page.goto(srv.url + path)
                page.wait_for_load_state("load")
                page.wait_for_timeout(500)  # let scripts fill the tables
                width = page.evaluate("document.documentElement.scrollWidth")
                assert width <= 360, f"{path} is {width} px wide at 360 px"
            page.goto(srv.url + "/")
            off = page.locator("#view3d-off")
            page.wait_for_function("!document.getElementById('view3d-off').classList.contains('hidden')",
                                   timeout=15_000)
            assert "narrow screen" in off.text_content()
            assert not any(f":{viser_port}" in u for u in seen)
    finally:
        _close(srv)


def test_plot_keeps_its_trail_over_a_reload_and_its_zoom_ignores_outliers(chromium, browser_page, tmp_path):
    srv = _serve(tmp_path, free_port())
    try:
        with browser_page() as (page, _):
            page.goto(srv.url + "/")
            page.wait_for_function("window.seaposePlot && window.seaposePlot.tracks.tag.length >= 5",
                                   timeout=60_000)
            page.wait_for_timeout(2500)  # saved every 2 s
            n = page.evaluate("JSON.parse(sessionStorage.getItem('seapose.plot2d.tracks')).tag.length")
            assert n >= 5
            page.reload()
            page.wait_for_function("window.seaposePlot !== undefined")
            assert page.evaluate("window.seaposePlot.tracks.tag.length") >= n
            zoom = page.evaluate("""() => {
                const p = new TopDownPlot(document.createElement('canvas'));
                p.tracks = { fused: [], tag: [], truth: [] };
                p.setTagmap({ tags: [{ id: 0, size: 0.1, position: [0, 0, 0] },
                                     { id: 1, size: 0.1, position: [2, 2, 0] }] });
                for (let i = 0; i < 300; i++) {
                    p.tracks.fused.push([2 * (i % 30) / 30, 2 * Math.floor(i / 30) / 10]);
                }
                p.tracks.fused.push([50, 50], [-40, 60]);  // a divergence spike
                return { b: p.bounds(), s1: TopDownPlot.scaleLength(0.7),
                         s2: TopDownPlot.scaleLength(3.2) }; }""")
            x0, x1, y0, y1 = zoom["b"]
            assert -1 < x0 and x1 < 3 and -1 < y0 and y1 < 3, zoom
            assert zoom["s1"] == 0.5 and zoom["s2"] == 2
    finally:
        _close(srv)
