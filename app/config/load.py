"""Loading the configuration: defaults, then the TOML file, then ``SEAPOSE_*`` env, then the CLI,
every value coerced and checked on the way in; and the commented template of every setting."""

from __future__ import annotations

import difflib
import logging
import math
import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from app.config.model import Config, _num_text, _Spec, _specs
from app.config.sections import OUTPUT_SECTIONS, SECTIONS, TOKEN_FILE, ConfigError, OutputsConfig
from calibration_store.store import CALIBRATION_FILE, TAGMAP_FILE, default_config_dir

log = logging.getLogger(__name__)

CONFIG_FILE = "config.toml"
ENV_PREFIX = "SEAPOSE_"
ENV_CONFIG_FILE = "SEAPOSE_CONFIG"
ENV_CONFIG_DIR = "SEAPOSE_CONFIG_DIR"
SOURCES = ("default", "file", "env", "cli")
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


# -- value coercion ------------------------------------------------------------------------------


def _coerce(spec: _Spec, raw: Any, key: str, origin: str, *, text: bool, base_dir: Path) -> Any:
    """A raw value (TOML native, or text from env / CLI) -> the checked value, or ConfigError."""

    def bad(problem: str) -> ConfigError:
        return ConfigError(key, problem, origin)

    if isinstance(raw, str) and spec.none is not None and raw.strip().lower() == spec.none:
        return None
    if spec.base is bool:
        if isinstance(raw, bool):
            return raw
        if isinstance(raw, str) and raw.strip().lower() in _TRUE + _FALSE:
            return raw.strip().lower() in _TRUE
        raise bad(f"must be true/false (or on/off), got {raw!r}")
    if spec.base is int:
        v = raw
        if isinstance(raw, str) and text:
            try:
                v = int(raw.strip(), 0)
            except ValueError:
                raise bad(_expect_text(spec, raw, "an integer")) from None
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad(_expect_text(spec, raw, "an integer"))
        return _check_range(spec, v, bad)
    if spec.base is float:
        v = raw
        if isinstance(raw, str) and text:
            try:
                v = float(raw.strip())
            except ValueError:
                raise bad(_expect_text(spec, raw, "a number")) from None
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise bad(_expect_text(spec, raw, "a number"))
        if not math.isfinite(v):
            raise bad(f"must be a finite number, got {raw!r}")
        return _check_range(spec, float(v), bad)
    if not isinstance(raw, str):
        raise bad(_expect_text(spec, raw, "a string"))
    s = raw.strip() if text else raw
    if not s:
        raise bad("must not be empty")
    if spec.choices is not None:
        if s not in spec.choices:
            extra = f" (or {spec.none})" if spec.none else ""
            raise bad(f"must be one of {', '.join(spec.choices)}{extra}, got {raw!r}")
        return s
    if spec.base is Path:
        p = Path(s).expanduser()
        return p if p.is_absolute() else (base_dir / p)
    if spec.pattern is not None and not re.fullmatch(spec.pattern[0], s):
        raise bad(f"must be {spec.pattern[1]}, got {raw!r}")
    return s


def _expect_text(spec: _Spec, raw: Any, what: str) -> str:
    alt = f" or {spec.none!r}" if spec.none else ""
    return f"must be {what}{alt}, got {raw!r}"


def _check_range(spec: _Spec, v: float, bad) -> float:
    if (spec.lo is not None and v < spec.lo) or (spec.hi is not None and v > spec.hi):
        raise bad(f"must be in {_num_text(spec.lo)}..{_num_text(spec.hi)}, got {v!r}")
    return v


def _unknown(name: str, known: list[str]) -> str:
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown key{hint} (known: {', '.join(known)})"


# -- loading -------------------------------------------------------------------------------------


def default_config_file(env: Mapping[str, str] | None = None) -> Path:
    """``$SEAPOSE_CONFIG``, else ``<config dir>/config.toml``."""
    env = os.environ if env is None else env
    if env.get(ENV_CONFIG_FILE):
        return Path(env[ENV_CONFIG_FILE]).expanduser()
    return default_config_dir(env) / CONFIG_FILE


def _read_toml(path: Path) -> dict:
    origin = str(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError("(file)", "not found", origin) from None
    except IsADirectoryError:
        raise ConfigError("(file)", "is a directory, not a TOML file", origin) from None
    except OSError as exc:
        raise ConfigError("(file)", f"cannot read: {exc.strerror or exc}", origin) from None
    except UnicodeDecodeError:
        raise ConfigError("(file)", "not UTF-8 text", origin) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("(file)", f"invalid TOML: {exc}", origin) from None


def _flatten(d: Mapping, origin: str) -> dict[str, Any]:
    """``{"server": {"port": 1}}`` or ``{"server.port": 1}`` -> ``{"server.port": 1}``, keys checked."""
    out: dict[str, Any] = {}
    specs = _specs()
    for k, v in _outputs_tables(d, origin).items():
        if not isinstance(k, str):
            raise ConfigError(str(k), "keys must be strings", origin)
        if k in specs:  # a whole table, e.g. "server" or "outputs.viz3d"
            section, dot, name = k, "", ""
        elif k.startswith("outputs."):  # a dotted key three deep
            section, dot, name = k.rpartition(".")
        else:
            section, dot, name = k.partition(".")
        if section not in specs:
            close = difflib.get_close_matches(section, list(specs), n=1)
            hint = f"; did you mean [{close[0]}]?" if close else ""
            raise ConfigError(k, f"unknown section{hint} (known: {', '.join(specs)})", origin)
        if dot:
            items = [(name, v)]
        elif isinstance(v, Mapping):
            items = list(v.items())
        else:
            raise ConfigError(section, f"must be a [{section}] table of settings, got {v!r}", origin)
        for n, val in items:
            key = f"{section}.{n}"
            if n not in specs[section]:
                raise ConfigError(key, _unknown(n, list(specs[section])), origin)
            if isinstance(val, Mapping):
                raise ConfigError(key, f"must be a value, not a table {dict(val)!r}", origin)
            out[key] = val
    return out


def _outputs_tables(d: Mapping, origin: str) -> dict:
    """``{"outputs": {"viz3d": {...}}}`` (TOML's ``[outputs.viz3d]``) -> ``{"outputs.viz3d": {...}}``."""
    out = {k: v for k, v in d.items() if k != "outputs"}
    if "outputs" not in d:
        return out
    tables = d["outputs"]
    if not isinstance(tables, Mapping):
        raise ConfigError("outputs", "must hold one [outputs.NAME] table per output", origin)
    for name, v in tables.items():
        if not isinstance(v, Mapping):
            close = difflib.get_close_matches(str(name), list(OUTPUT_SECTIONS), n=1)
            hint = f"; did you mean [outputs.{close[0]}]?" if close else ""
            raise ConfigError(f"outputs.{name}", f"must be an [outputs.NAME] table{hint}", origin)
        out[f"outputs.{name}"] = v
    return out


def _env_values(env: Mapping[str, str]) -> dict[str, tuple[str, str]]:
    """``SEAPOSE_<SECTION>_<KEY>`` variables -> ``{dotted key: (text, variable name)}``."""
    out: dict[str, tuple[str, str]] = {}
    specs = _specs()
    for var in sorted(env):
        if not var.startswith(ENV_PREFIX) or var == ENV_CONFIG_FILE:
            continue
        if var == ENV_CONFIG_DIR:
            out["paths.config_dir"] = (env[var], var)
            continue
        rest = var[len(ENV_PREFIX):].lower()
        for section in sorted(specs, key=len, reverse=True):
            if rest.startswith(section.replace(".", "_") + "_"):
                name = rest[len(section) + 1:]
                key = f"{section}.{name}"
                if name not in specs[section]:
                    raise ConfigError(key, _unknown(name, list(specs[section])), f"env {var}")
                out[key] = (env[var], var)
                break
        # other SEAPOSE_* variables are not settings (e.g. a client's token): left alone
    return out


def load_config(path: str | os.PathLike | None = None, env: Mapping[str, str] | None = None,
                overrides: Mapping[str, Any] | None = None) -> Config:
    """Read the effective configuration: defaults, then the TOML file, then env, then ``overrides``.

    Parameters
    ----------
    path : path, optional
        Config file (``--config``); default ``$SEAPOSE_CONFIG``, else
        ``<config dir>/config.toml`` (which may be absent).
    env : mapping, optional
        Environment (default ``os.environ``).
    overrides : mapping, optional
        Command-line values, dotted (``{"server.port": 9000}``) or nested
        (``{"server": {"port": 9000}}``); a None value means "not given" and is skipped.
        Strings are parsed like env values (``"9000"``, ``"off"``, ``"auto"``).

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        Unknown section or key, or a bad value: ``key``, ``problem`` and ``origin`` say which.
    """
    env = os.environ if env is None else env
    specs = _specs()
    values: dict[str, Any] = {f"{s}.{n}": sp.default for s, d in specs.items() for n, sp in d.items()}
    sources: dict[str, str] = {}
    cwd = Path.cwd()

    file_path: Path | None
    if path is not None:
        file_path, must_exist = Path(path).expanduser(), True
    elif env.get(ENV_CONFIG_FILE):
        file_path, must_exist = Path(env[ENV_CONFIG_FILE]).expanduser(), True
    else:
        file_path, must_exist = default_config_dir(env) / CONFIG_FILE, False
    if not file_path.is_absolute():
        file_path = cwd / file_path
    used_file: Path | None = None
    if must_exist or file_path.exists():
        raw = _read_toml(file_path)
        used_file = file_path
        origin = str(file_path)
        for key, val in _flatten(raw, origin).items():
            section, name = key.rsplit(".", 1)
            values[key] = _coerce(specs[section][name], val, key, origin, text=False,
                                  base_dir=file_path.parent)
            sources[key] = "file"

    for key, (text, var) in _env_values(env).items():
        section, name = key.rsplit(".", 1)
        values[key] = _coerce(specs[section][name], text, key, f"env {var}", text=True, base_dir=cwd)
        sources[key] = "env"

    if overrides:
        for key, val in _flatten(overrides, "cli").items():
            if val is None:
                continue
            section, name = key.rsplit(".", 1)
            spec = specs[section][name]
            if isinstance(val, os.PathLike):
                val = os.fspath(val)
            values[key] = _coerce(spec, val, key, "cli", text=isinstance(val, str), base_dir=cwd)
            sources[key] = "cli"

    _fill_derived(values, env)
    _check_together(values, sources, used_file)
    sections: dict[str, Any] = {}
    outputs: dict[str, Any] = {}
    for section, cls in SECTIONS.items():
        made = cls(**{n: values[f"{section}.{n}"] for n in specs[section]})
        if section.startswith("outputs."):
            outputs[section.split(".", 1)[1]] = made
        else:
            sections[section] = made
    cfg = Config(**sections, outputs=OutputsConfig(**outputs), file=used_file, sources=sources)
    log.debug("configuration: file %s, %d values not default", used_file, len(sources))
    return cfg


def _fill_derived(values: dict[str, Any], env: Mapping[str, str]) -> None:
    if values["paths.config_dir"] is None:
        values["paths.config_dir"] = default_config_dir({k: v for k, v in env.items()
                                                         if k != ENV_CONFIG_DIR})
    cdir: Path = values["paths.config_dir"]
    if values["paths.calibration"] is None:
        values["paths.calibration"] = cdir / CALIBRATION_FILE
    if values["tags.map"] is None:
        values["tags.map"] = cdir / TAGMAP_FILE
    if values["server.token_file"] is None:
        values["server.token_file"] = cdir / TOKEN_FILE
    if values["recording.dir"] is None:
        xdg = env.get("XDG_DATA_HOME")
        home = Path(env["HOME"]) if env.get("HOME") else Path.home()
        base = Path(xdg) if xdg and os.path.isabs(xdg) else home / ".local" / "share"
        values["recording.dir"] = base / "seapose" / "recordings"


def _check_together(values: dict[str, Any], sources: dict[str, str], file: Path | None) -> None:
    def origin(key: str) -> str:
        s = sources.get(key, "default")
        return str(file) if s == "file" and file else s

    if values["source.kind"] == "replay" and values["source.replay"] is None:
        raise ConfigError("source.replay", "required when source.kind = 'replay'", origin("source.kind"))
    if values["server.port"] == values["server.viser_port"]:
        raise ConfigError("server.viser_port", f"must differ from server.port ({values['server.port']})",
                          origin("server.viser_port"))
    lat, lon = values["outputs.mavlink.origin_lat_deg"], values["outputs.mavlink.origin_lon_deg"]
    if (lat is None) != (lon is None):
        key = "outputs.mavlink.origin_lon_deg" if lon is None else "outputs.mavlink.origin_lat_deg"
        raise ConfigError(key, "set origin_lat_deg and origin_lon_deg together (or neither)", origin(key))
    if values["outputs.foxglove.enabled"] and values["outputs.foxglove.port"] in (values["server.port"],
                                                                                  values["server.viser_port"]):
        raise ConfigError("outputs.foxglove.port", "must differ from server.port and server.viser_port",
                          origin("outputs.foxglove.port"))


def source_overrides(spec: str) -> dict[str, Any]:
    """A ``--source`` argument (``sim[:SCENARIO]``, ``sim-uart[:SCENARIO]``, ``live``,
    ``replay:FILE.mcap``) -> overrides for ``load_config``."""
    kind, _, arg = spec.partition(":")
    out: dict[str, Any] = {"source.kind": kind}
    if kind in ("sim", "sim-uart") and arg:
        out["source.scenario"] = arg
    elif kind == "replay":
        out["source.replay"] = arg or None
    elif arg:
        raise ConfigError("source.kind", f"{kind!r} takes no argument, got {spec!r}", "cli")
    return out


def template() -> str:
    """A commented ``config.toml`` with every setting at its default (``seapose config --template``)."""
    lines = ["# seapose configuration (TOML). Every setting is shown commented out (#key = value) at its",
             "# default; uncomment and edit what you need. Env: SEAPOSE_<SECTION>_<KEY> overrides a value.",
             ""]
    for section, specs in _specs().items():
        lines.append(f"[{section}]")
        for name, spec in specs.items():
            lines.append(f"# {spec.describe_doc()}")
            if spec.derived is not None or spec.default is None:
                example = spec.none if spec.none and spec.derived is None else None
                lines.append(f'#{name} = "{example}"' if example else f'#{name} = "..."')
            else:
                lines.append(f"#{name} = {_toml_value(spec.default)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'
