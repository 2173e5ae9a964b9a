"""Fixtures of the app tests, in the Flask tutorial's style: ``make_app`` builds a web app for a
test (``app`` and ``client`` are the plain one), ``live`` a real server over the simulated rig."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.app.live_server import TOKEN, start_live_server


def _make_app(runtime=None, *, config_dir: Path, data_dir: Path | None = None,
              recordings_dir: Path | None = None, token: str | None = TOKEN, **flask_keys):
    """A web app over ``runtime`` (None: data endpoints answer 503) with token auth on ``token``
    (None: auth off), its config in ``config_dir`` and its recordings in ``recordings_dir``
    (default ``data_dir``, default ``config_dir``); ``flask_keys`` go over these."""
    from app.server import create_app

    data_dir = config_dir if data_dir is None else data_dir
    overrides = {"TESTING": True, "AUTH": token is not None, "CONFIG_DIR": str(config_dir),
                 "DATA_DIR": str(data_dir), "RECORDINGS_DIR": str(recordings_dir or data_dir)}
    if token is not None:
        overrides["API_TOKEN"] = token
    return create_app(overrides={**overrides, **flask_keys}, runtime=runtime)


@pytest.fixture(scope="session")
def make_app():
    """``make_app(runtime=None, *, config_dir, data_dir=None, recordings_dir=None, token=TOKEN,
    **flask_keys)``: a fresh web app (a factory, so module-scoped fixtures can use it too)."""
    return _make_app


@pytest.fixture
def app(make_app, tmp_path):
    """A fresh web app with no source (data endpoints answer 503), token auth on (``TOKEN``)."""
    return make_app(config_dir=tmp_path, recordings_dir=tmp_path / "recordings")


@pytest.fixture
def client(app):
    return app.test_client()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A real waitress server on a free port over the simulated tank, for a test module."""
    srv = start_live_server(tmp_path_factory.mktemp("cfg"))
    yield srv
    srv.close()
