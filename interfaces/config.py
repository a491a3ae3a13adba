"""Typed configuration: YAML into dataclasses, `--set key=value` overrides, errors that name the field.

A config class is a plain `@dataclass` whose fields may carry metadata:

    gyro_noise: float = field(default=1.7e-4, metadata={"units": "rad/s/sqrt(Hz)", "range": (0.0, None)})

`build(cls, data, path)` checks every field's type and range and raises `ConfigError` naming
the dotted path of the field (`plant.imu.gyro_noise`) and what was allowed. Unknown keys are
errors too, so a typo never silently falls back to a default. A class may define
`validate(self) -> None` for checks across fields; it raises `ConfigError` with the field name.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import yaml


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, or out of its allowed range."""

    def __init__(self, field_path: str, message: str):
        self.field_path = field_path
        super().__init__(f"config field '{field_path}': {message}")


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping from a file; the error names the file when it is not a mapping."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ConfigError(str(p), "file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(p), f"not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(str(p), f"top level must be a mapping, got {type(data).__name__}")
    return data


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split `a.b.c=value` into its key path and a YAML-parsed value."""
    if "=" not in text:
        raise ConfigError(text, "override must look like key.path=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(text, "override has an empty key")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise ConfigError(key, f"override value {raw!r} is not valid YAML: {exc}") from None
    return key.split("."), value


def apply_overrides(data: dict[str, Any], overrides: list[str] | None) -> dict[str, Any]:
    """Return a copy of `data` with each `key.path=value` set (intermediate mappings created)."""
    out = _deep_copy(data)
    for text in overrides or []:
        keys, value = parse_override(text)
        node = out
        for i, k in enumerate(keys[:-1]):
            nxt = node.get(k)
            if nxt is None:
                nxt = node[k] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(".".join(keys[: i + 1]), "is a value, not a section; cannot set a key under it")
            node = nxt
        node[keys[-1]] = value
    return out


def _deep_copy(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


def build(cls: type, data: dict[str, Any] | None, path: str = "") -> Any:
    """Build dataclass `cls` from a mapping, checking types, ranges and unknown keys."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path or cls.__name__, f"must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(_join(path, unknown[0]), f"unknown key; allowed keys: {sorted(fields)}")
    kwargs = {}
    for name, f in fields.items():
        fpath = _join(path, name)
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], fpath, f.metadata)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(fpath, "is required")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _convert(tp: Any, value: Any, path: str, meta: typing.Mapping[str, Any]) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:  # Optional[X]: X's own error names the allowed range
            return _convert(options[0], value, path, meta)
        for a in options:
            try:
                return _convert(a, value, path, meta)
            except ConfigError:
                pass
        raise ConfigError(path, f"value {value!r} matches none of {[getattr(a, '__name__', str(a)) for a in options]}")
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(path, f"value {value!r} not one of {list(allowed)}")
        return value
    if dataclasses.is_dataclass(tp):
        return build(tp, value, path)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(path, f"must be a list, got {type(value).__name__} {value!r}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(path, f"must have {len(args)} entries, got {len(value)}")
            items = [_convert(a, v, f"{path}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value, strict=True))]
        else:
            elem = args[0] if args else Any
            items = [_convert(elem, v, f"{path}[{i}]", meta) for i, v in enumerate(value)]
        n = meta.get("length")
        if n is not None and len(items) != n:
            raise ConfigError(path, f"must have {n} entries, got {len(items)}")
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(path, f"must be a mapping, got {type(value).__name__}")
        return dict(value)
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, f"must be an integer, got {value!r}")
        _check_range(value, path, meta)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(path, f"must be finite, got {value!r}")
        _check_range(value, path, meta)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"must be a string, got {value!r}")
        choices = meta.get("choices")
        if choices is not None and value not in choices:
            raise ConfigError(path, f"value {value!r} not one of {list(choices)}")
        return value
    raise ConfigError(path, f"unsupported config type {tp!r}")


def _check_range(value: float, path: str, meta: typing.Mapping[str, Any]) -> None:
    rng = meta.get("range")
    if rng is None:
        return
    lo, hi = rng
    units = meta.get("units", "")
    unit_txt = f" [{units}]" if units else ""
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        lo_t = "-inf" if lo is None else lo
        hi_t = "inf" if hi is None else hi
        raise ConfigError(path, f"value {value}{unit_txt} outside allowed range [{lo_t}, {hi_t}]")


def to_dict(obj: Any) -> Any:
    """A dataclass tree back to plain YAML-able data (for MCAP metadata and logs)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def pos(units: str = "", **extra: Any) -> dict[str, Any]:
    """Metadata for a strictly positive quantity (lower bound tiny, not zero)."""
    return {"units": units, "range": (1e-300, None), **extra}


def nonneg(units: str = "", **extra: Any) -> dict[str, Any]:
    return {"units": units, "range": (0.0, None), **extra}


def within(lo: float | None, hi: float | None, units: str = "", **extra: Any) -> dict[str, Any]:
    return {"units": units, "range": (lo, hi), **extra}
