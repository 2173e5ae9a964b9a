"""The seapose configuration: one ``Config`` dataclass tree read from TOML, then env, then the CLI.

Where a value comes from, lowest to highest precedence:

1. ``default``: the defaults below (each setting documents its own);
2. ``file``: ``config.toml`` (``--config FILE``, else ``$SEAPOSE_CONFIG``, else
   ``<config dir>/config.toml``; a missing default file is fine, a missing named one is not);
3. ``env``: ``SEAPOSE_<SECTION>_<KEY>``, e.g. ``SEAPOSE_SERVER_PORT=9000``
   (``SEAPOSE_CONFIG_DIR`` is ``paths.config_dir``);
4. ``cli``: the ``overrides`` mapping a command passes (``{"server.port": 9000}``).

Every value is checked when it is loaded (type, range, choices); an unknown
section or key, or a bad value, raises ``ConfigError`` naming the key and where
it came from. ``Config.describe()`` lists every setting with its value, source
and documentation (``seapose config --show``).

Example ``config.toml``::

    [source]
    kind = "live"

    [camera]
    flip = "both"      # the thesis's upside-down mount

    [server]
    port = 8080
Where each part lives: ``sections`` (the dataclasses, one a TOML table, and ``setting``),
``model`` (``Config`` and the field specs), ``load`` (``load_config``, env, ``template``).
Every public name is importable from here.
"""

from __future__ import annotations

import logging

from app.config.load import (
    CONFIG_FILE,
    ENV_CONFIG_DIR,
    ENV_CONFIG_FILE,
    ENV_PREFIX,
    SOURCES,
    default_config_file,
    load_config,
    source_overrides,
    template,
)
from app.config.model import Config
from app.config.sections import (
    OUTPUT_SECTIONS,
    SECTIONS,
    TOKEN_FILE,
    CameraConfig,
    ConfigError,
    FilterConfig,
    FoxgloveOutputConfig,
    ImuConfig,
    MavlinkOutputConfig,
    OutputsConfig,
    PathsConfig,
    RecordingConfig,
    ServerConfig,
    SourceConfig,
    SseOutputConfig,
    TagsConfig,
    Viz3dOutputConfig,
    setting,
)

log = logging.getLogger(__name__)

__all__ = [
    "CONFIG_FILE", "ENV_CONFIG_DIR", "ENV_CONFIG_FILE", "ENV_PREFIX", "OUTPUT_SECTIONS", "SECTIONS",
    "SOURCES", "TOKEN_FILE", "CameraConfig", "Config", "ConfigError", "FilterConfig",
    "FoxgloveOutputConfig", "ImuConfig", "MavlinkOutputConfig", "OutputsConfig", "PathsConfig",
    "RecordingConfig", "ServerConfig", "SourceConfig", "SseOutputConfig", "TagsConfig",
    "Viz3dOutputConfig", "default_config_file", "load_config", "setting", "source_overrides", "template",
]
