"""Configs in and out: nested dicts (:func:`from_dict`) and TOML files (:func:`load`,
:func:`dumps`, :func:`save`); every config read in is validated."""

from __future__ import annotations

import functools
import json
import os
import tomllib
import types
import typing
from dataclasses import fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from rcvbench.atomic import atomic_write_text
from rcvbench.config.checks import validate
from rcvbench.config.schema import PRESETS, Config, flatten, preset, to_dict
from rcvbench.errors import ConfigError


def _coerce(value: Any, hint: Any, key: str, source: str) -> Any:
    """Convert a TOML value to the dataclass field's type, or raise naming the key."""
    origin = typing.get_origin(hint)
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif origin is tuple and isinstance(value, list):
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], key, source) for v in value)
        if len(args) == len(value):
            return tuple(_coerce(v, a, key, source) for v, a in zip(value, args))
    elif origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            try:
                return _coerce(value, arg, key, source)
            except ConfigError:
                pass
    name = getattr(hint, "__name__", str(hint))
    raise ConfigError(f"{source}: {key} = {value!r} has the wrong type (expected {name})")


def _merge(obj: Any, overrides: dict[str, Any], source: str, prefix: str = "") -> Any:
    hints = typing.get_type_hints(type(obj))
    known = {f.name for f in fields(obj)}
    changes: dict[str, Any] = {}
    for k, v in overrides.items():
        key = f"{prefix}{k}"
        if k not in known:
            raise ConfigError(
                f"{source}: unknown key {key!r} (expected one of {', '.join(sorted(known))})"
            )
        current = getattr(obj, k)
        if is_dataclass(current):
            if not isinstance(v, dict):
                raise ConfigError(f"{source}: {key} must be a table ([{key}])")
            changes[k] = _merge(current, v, source, f"{key}.")
        else:
            changes[k] = _coerce(v, hints[k], key, source)
    return replace(obj, **changes)


def from_dict(d: dict[str, Any], source: str = "config", base: Config | None = None) -> Config:
    """A validated Config: ``base`` (else the preset named in ``d``, else paper) + ``d``.

    A whole config as :func:`dumps` writes it (every field but ``omit_default`` ones, e.g. a
    run's config.toml) goes onto the fields' defaults instead of its preset: an option it
    lacks was added after it was written, so it had the option's default (the old
    behaviour), whatever the preset says now."""
    d = dict(d)
    name = d.get("preset", base.preset if base else "paper")
    if not isinstance(name, str):
        raise ConfigError(f"{source}: preset = {name!r} must be a string")
    if base is None:
        if name not in PRESETS:
            raise ConfigError(f"{source}: preset = {name!r} is not one of {', '.join(PRESETS)}")
        base = Config(preset=name) if _is_whole(d) else preset(name)
    return validate(_merge(base, d, source), source)


@functools.cache
def _whole_keys() -> frozenset[str]:
    return frozenset(_required_keys(Config()))


def _required_keys(obj: Any, prefix: str = "") -> set[str]:
    """Dotted keys of every field a whole config holds (``omit_default`` ones excepted)."""
    keys: set[str] = set()
    for f in fields(obj):
        value = getattr(obj, f.name)
        if is_dataclass(value):
            keys |= _required_keys(value, f"{prefix}{f.name}.")
        elif not f.metadata["omit_default"]:
            keys.add(f"{prefix}{f.name}")
    return keys


def _is_whole(d: dict[str, Any]) -> bool:
    return _whole_keys() <= set(flatten(d))


def load(path: str | os.PathLike[str], overrides: dict[str, Any] | None = None) -> Config:
    """Read a TOML config file; ``overrides`` (nested dict) are applied on top."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    cfg = from_dict(d, str(path))
    if overrides:
        cfg = from_dict(overrides, str(path), base=cfg)
    return cfg


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def dumps(cfg: Config) -> str:
    """The resolved config as TOML text that :func:`load` reads back to an equal Config."""
    d = to_dict(cfg)
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for section, table in d.items():
        if isinstance(table, dict):
            lines.append(f"\n[{section}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def save(cfg: Config, path: str | os.PathLike[str]) -> None:
    """Write the resolved config atomically."""
    atomic_write_text(path, dumps(cfg))
