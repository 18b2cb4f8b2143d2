"""TOML configuration loaded into frozen dataclasses and validated on load.

Every config type in the project is a frozen dataclass whose fields carry their
expectation in ``metadata`` (``unit``, ``min``, ``max``, ``doc``). :func:`from_mapping`
builds one from a parsed TOML table and raises :class:`ConfigError` naming the file, the
dotted key and what was expected for any missing, unknown, ill-typed or out-of-range key.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

T = TypeVar("T")

REPO_ROOT = Path(__file__).resolve().parent.parent


def _config_dir() -> Path:
    """The default config directory: installed package data, else the source tree's ``config/``.

    ``pip install .`` installs the repository's ``config/`` as ``companion/defaults/`` (setup.py);
    in a checkout (editable install or PYTHONPATH) the files are read where they are.
    """
    installed = importlib.resources.files("companion") / "defaults"
    if installed.is_dir():
        return Path(str(installed))
    return REPO_ROOT / "config"


CONFIG_DIR = _config_dir()


def resolve(path: str | Path) -> Path:
    """``path`` as given if it exists; a missing relative ``config/...`` path falls back to CONFIG_DIR.

    So the README's ``config/scenarios/paper_case1.toml`` works from any directory once installed.
    """
    path = Path(path)
    if not path.exists() and not path.is_absolute() and path.parts[:1] == ("config",):
        candidate = CONFIG_DIR.joinpath(*path.parts[1:])
        if candidate.exists():
            return candidate
    return path


class ConfigError(ValueError):
    """A config file is malformed: names the file, the dotted key and the expectation."""

    def __init__(self, source: str | Path, key: str, expected: str, got: Any = dataclasses.MISSING):
        self.source, self.key, self.expected = str(source), key, expected
        msg = f"{source}: {key or '<top level>'}: expected {expected}"
        if got is not dataclasses.MISSING:
            msg += f", got {got!r}"
        super().__init__(msg)


def spec(default: Any = dataclasses.MISSING, *, unit: str = "", lo: float | None = None,
         hi: float | None = None, doc: str = "", lo_open: bool = False) -> Any:
    """A dataclass field with validation metadata (inclusive bounds unless ``lo_open``)."""
    meta = {"unit": unit, "min": lo, "max": hi, "doc": doc, "lo_open": lo_open}
    if isinstance(default, (list, dict)):
        raise TypeError("use a tuple default")
    return dataclasses.field(default=default, metadata=meta)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing, unreadable, non-UTF-8 or malformed file is a ConfigError naming it."""
    path = resolve(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(path, "", "an existing TOML file (no such file)") from None
    except IsADirectoryError:
        raise ConfigError(path, "", "a TOML file, not a directory") from None
    except OSError as exc:
        raise ConfigError(path, "", f"a readable TOML file ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "", f"UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "", f"valid TOML ({exc})") from None


def load(cls: type[T], path: str | Path) -> T:
    """Load ``path`` into dataclass ``cls``."""
    return from_mapping(cls, read_toml(path), source=path)


@functools.lru_cache(maxsize=None)
def _type_hints(cls: type) -> dict[str, Any]:
    """get_type_hints(cls), once per class: it evaluates every annotation's text each call (with ``from __future__
    import annotations``), a third of loading a settings file; the classes do not change (read only)."""
    return get_type_hints(cls)


def from_mapping(cls: type[T], data: Any, *, source: str | Path, prefix: str = "") -> T:
    """Build dataclass ``cls`` from a parsed mapping, validating every key."""
    if not isinstance(data, dict):
        raise ConfigError(source, prefix, f"a table for {cls.__name__}", data)
    hints = _type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        key = _join(prefix, unknown[0])
        raise ConfigError(source, key, f"one of the known keys {sorted(fields)}")
    kwargs = {}
    for name, f in fields.items():
        key = _join(prefix, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(source, key, f"a value ({_describe(hints[name])}) but the key is missing")
            continue
        value = _convert(hints[name], data[name], source, key)
        _check_range(f, value, source, key)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(source, prefix, str(exc)) from None


def _join(prefix: str, name: str | int) -> str:
    if isinstance(name, int):
        return f"{prefix}[{name}]"
    return f"{prefix}.{name}" if prefix else name


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"an array of {_describe(args[0])}"
        return f"an array of {len(args)} ({', '.join(_describe(a) for a in args)})"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(tp))
    if dataclasses.is_dataclass(tp):
        return f"a table ({tp.__name__})"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string",
            type(None): "nothing"}.get(tp, str(tp))


def _convert(tp: Any, value: Any, source: str | Path, key: str) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        errors = []
        for arg in get_args(tp):
            if arg is type(None):
                if value is None:
                    return None
                continue
            try:
                return _convert(arg, value, source, key)
            except ConfigError as exc:
                errors.append(exc)
        raise ConfigError(source, key, _describe(tp), value)
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(source, key, _describe(tp), value)
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(source, key, _describe(tp), value)
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source, _join(key, i)) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(source, key, _describe(tp), value)
        return tuple(_convert(a, v, source, _join(key, i)) for i, (a, v) in enumerate(zip(args, value)))
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, source=source, prefix=key)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(source, key, "a finite number", value)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, "an integer", value)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, "true or false", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, "a string", value)
        return value
    raise TypeError(f"unsupported config type {tp!r} at {key}")


def _check_range(f: dataclasses.Field, value: Any, source: str | Path, key: str) -> None:
    lo, hi = f.metadata.get("min"), f.metadata.get("max")
    if lo is None and hi is None:
        return
    values = value if isinstance(value, tuple) else (value,)
    unit = f.metadata.get("unit", "")
    for v in values:
        if not isinstance(v, (int, float)):
            continue
        too_low = lo is not None and (v <= lo if f.metadata.get("lo_open") else v < lo)
        if too_low or (hi is not None and v > hi):
            lo_s = "-inf" if lo is None else f"{lo:g}"
            hi_s = "inf" if hi is None else f"{hi:g}"
            bracket = "(" if f.metadata.get("lo_open") else "["
            raise ConfigError(source, key, f"a value in {bracket}{lo_s}, {hi_s}] {unit}".rstrip(), v)
