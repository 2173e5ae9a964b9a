"""``Config``, the effective configuration, and the field specs it reads from the sections'
``setting`` metadata (type, bounds, choices, the word for None)."""

from __future__ import annotations

import dataclasses
import functools
import logging
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app.config.sections import (
    SECTIONS,
    CameraConfig,
    FilterConfig,
    ImuConfig,
    OutputsConfig,
    PathsConfig,
    RecordingConfig,
    ServerConfig,
    SourceConfig,
    TagsConfig,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config:
    """The effective configuration; ``sources`` says where each dotted key's value came from.

    Attributes
    ----------
    source, imu, camera, tags, filter, server, recording, paths : section dataclasses
        All paths are absolute once loaded (``tags.map``, ``paths.calibration`` ... filled in).
    outputs : OutputsConfig
        One section per output (``outputs.viz3d``, ``outputs.sse``); keys are three deep,
        ``outputs.viz3d.rate_hz``.
    file : Path or None
        The config file that was read, if any.
    sources : dict[str, str]
        ``"server.port" -> "default" | "file" | "env" | "cli"``.
    """

    source: SourceConfig = field(default_factory=SourceConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    tags: TagsConfig = field(default_factory=TagsConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    server: ServerConfig = field(default_factory=ServerConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)
    outputs: OutputsConfig = field(default_factory=OutputsConfig)
    file: Path | None = None
    sources: dict[str, str] = field(default_factory=dict, compare=False, repr=False)

    def get(self, key: str) -> Any:
        """Value of a dotted key (``"server.port"``, ``"outputs.viz3d.rate_hz"``); KeyError if unknown."""
        section, _, name = key.rpartition(".")
        if section not in SECTIONS or name not in _specs()[section]:
            raise KeyError(key)
        obj: Any = self
        for part in section.split("."):
            obj = getattr(obj, part)
        return getattr(obj, name)

    def source_of(self, key: str) -> str:
        """``default``, ``file``, ``env`` or ``cli`` for a dotted key."""
        self.get(key)
        return self.sources.get(key, "default")

    def describe(self) -> list[tuple[str, Any, str, str]]:
        """Every setting as ``(key, value, source, doc)``, in section order.

        ``value`` is JSON-friendly: paths as strings, None as the setting's word
        for it (``auto``, ``default``, ``none``).
        """
        out = []
        for section, specs in _specs().items():
            for name, spec in specs.items():
                key = f"{section}.{name}"
                out.append((key, _display(self.get(key), spec), self.source_of(key), spec.describe_doc()))
        return out

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Nested plain values (``{"server": {"port": 8080, ...}}``), as TOML / JSON would hold them."""
        out: dict[str, dict[str, Any]] = {}
        for section, specs in _specs().items():
            values = {n: _display(self.get(f"{section}.{n}"), s) for n, s in specs.items()}
            head, _, sub = section.partition(".")
            if sub:  # [outputs.viz3d] -> {"outputs": {"viz3d": {...}}}
                out.setdefault(head, {})[sub] = values
            else:
                out[section] = values
        return out

    @property
    def source_spec(self) -> str:
        """The ``--source`` string of ``drivers.registry.open_rig``: ``sim:tank``, ``live``, ``replay:F``."""
        kind = self.source.kind
        if kind in ("sim", "sim-uart"):
            return f"{kind}:{self.source.scenario}"
        if kind == "replay":
            return f"replay:{self.source.replay}"
        return kind

    def rig_options(self) -> dict[str, Any]:
        """Keyword arguments of ``drivers.registry.open_rig`` that come from the configuration."""
        return {"seed": self.source.seed, "imu_port": self.imu.port, "imu_baudrate": self.imu.baudrate,
                "reset_pin": self.imu.reset_pin, "camera_device": self.camera.device,
                "width": self.camera.width, "height": self.camera.height, "fps": self.camera.fps,
                "flip": self.camera.flip, "exposure_s": self.camera.exposure, "imu_hz": self.imu.rate_hz}


# -- field specs ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Spec:
    name: str
    base: type  # int, float, str, bool or Path
    optional: bool
    default: Any
    doc: str
    lo: float | None
    hi: float | None
    choices: tuple[str, ...] | None
    none: str | None
    derived: str | None
    pattern: tuple[str, str] | None

    def describe_doc(self) -> str:
        if self.derived is not None:
            d = self.derived
        elif self.default is None and self.none == "default":
            d = "default (the filter's own value)"
        elif self.default is None:
            d = self.none or "unset"
        else:
            d = _display(self.default, self)
            d = "true" if d is True else "false" if d is False else str(d)
        parts = [self.doc]
        if self.choices:
            parts.append("one of " + ", ".join(self.choices) + (f" or {self.none}" if self.none else ""))
        if self.lo is not None or self.hi is not None:
            rng = f"{_num_text(self.lo)}..{_num_text(self.hi)}"
            parts.append(f"range {rng}" + (f" or {self.none}" if self.none else ""))
        parts.append(f"default {d}")
        return "; ".join(parts)


def _num_text(v: float | None) -> str:
    if v is None:
        return ""
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:g}"


def _unwrap(tp: Any) -> tuple[type, bool]:
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if len(non_none) != 1:
            raise TypeError(f"unsupported config type {tp}")
        return non_none[0], True
    return tp, False


@functools.cache
def _specs() -> dict[str, dict[str, _Spec]]:
    """Section -> field name -> spec, read once from the dataclasses' metadata."""
    out: dict[str, dict[str, _Spec]] = {}
    for section, cls in SECTIONS.items():
        hints = typing.get_type_hints(cls)
        specs = {}
        for f in dataclasses.fields(cls):
            base, optional = _unwrap(hints[f.name])
            m = f.metadata
            specs[f.name] = _Spec(f.name, base, optional, f.default, m["doc"], m["lo"], m["hi"],
                                  m["choices"], m["none"], m["derived"], m["pattern"])
        out[section] = specs
    return out


def _display(v: Any, spec: _Spec) -> Any:
    if v is None:
        return spec.none if spec.none is not None else None
    if isinstance(v, Path):
        return str(v)
    return v
