"""Headless Chromium walks the Survey page on the simulated ``survey`` scenario: start -> live guidance
-> stop -> solve with progress -> review -> accept into tagmap.json (with history)."""

from __future__ import annotations

import numpy as np
import pytest
from dashboard_browser_fixtures import browser_page, chromium_or_skip, external

from tests.app.live_server import TOKEN, make_rig, start_live_server

pytestmark = pytest.mark.browser


def test_start_stop_solve_accept(tmp_path):
    from playwright.sync_api import expect

    from calibration_store.store import TagMapStore

    chromium_or_skip()
    cfg = tmp_path / "cfg"
    cfg.mkdir()
    srv = start_live_server(cfg, rig=make_rig("survey"), extra={"RECORDINGS_DIR": str(cfg)})
    store = TagMapStore(cfg / "tagmap.json")
    store.save(srv.runtime.tagmap)
    srv.app.extensions["seapose.tagmap_store"] = store  # as `seapose serve --source live` has it
    try:
        with browser_page(tmp_path, viewport=(1280, 900)) as (page, seen):
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(srv.url + f"/static/survey.html#token={TOKEN}")
            expect(page.locator("nav a[href='/static/survey.html']")).to_have_count(1)
            expect(page.locator("#sv-start")).to_be_enabled(timeout=20_000)
            expect(page.locator("#sv-solve")).to_be_disabled()
            page.click("#sv-start")
            expect(page.locator("#sv-live")).to_contain_text("recording survey-", timeout=20_000)
            expect(page.locator("#sv-steps li.current")).to_have_attribute("data-step", "record")
            # the guidance table fills and turns rows green as tags get their views (a loaded machine
            # renders few frames a second: wait on the rows, not on a time)
            page.wait_for_function("document.querySelectorAll('#sv-guide tbody tr.enough').length >= 2",
                                   timeout=180_000)
            expect(page.locator("#sv-thresholds")).to_contain_text("6 views")
            page.click("#sv-stop")
            expect(page.locator("#sv-solve")).to_be_enabled(timeout=20_000)
            page.click("#sv-solve")
            expect(page.locator("#sv-review")).to_be_visible(timeout=240_000)
            expect(page.locator("#sv-stage")).to_have_text("solved")
            assert page.evaluate("document.getElementById('sv-progress').style.width") == "100%"
            expect(page.locator("#sv-steps li.current")).to_have_attribute("data-step", "review")
            rows = page.locator("#sv-result tbody tr")
            assert rows.count() >= 2
            expect(page.locator("#sv-summary")).to_contain_text("tags surveyed")
            history_before = len(store.history())
            page.click("#sv-accept")
            expect(page.locator("#sv-msg")).to_contain_text("Accepted", timeout=20_000)
            expect(page.locator("#sv-review")).to_be_hidden(timeout=20_000)
            expect(page.locator("#sv-live")).to_contain_text("accepted the survey")
            assert len(store.history()) == history_before + 1
            loaded = store.load()
            assert loaded.ok and any(t.sigma_position_m is not None for t in loaded.tagmap.tags)
            # in force as saved (the quaternions through a rotation matrix and back: to 1e-9)
            in_force = {t.id: t.T_world_tag for t in srv.runtime.tagmap.tags}
            assert set(in_force) == {t.id for t in loaded.tagmap.tags}
            for t in loaded.tagmap.tags:
                assert np.allclose(in_force[t.id].t, t.T_world_tag.t, atol=1e-9)
                assert np.allclose(in_force[t.id].R, t.T_world_tag.R, atol=1e-9)
            assert errors == []
            assert external(seen) == []
    finally:
        session = srv.app.extensions.get("seapose.survey")
        if session is not None:
            session.close()
        srv.close()
