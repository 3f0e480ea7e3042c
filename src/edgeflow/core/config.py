"""Typed, strict configuration: ``params.yaml`` sections → frozen dataclasses.

``conf/`` (Hydra) is the source of truth; ``params.yaml`` is its composition (DVC's Hydra
integration writes it on ``dvc exp run``; ``edgeflow config compose`` writes it by hand). Stage code
never composes Hydra itself: it reads the sections it declares from ``params.yaml`` into a dataclass,
so a ``-S`` override is always honoured (DVC issue #10186) and the device side needs no Hydra.

Every error is one line naming the key and what would be valid.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from edgeflow.core.errors import ConfigError

T = TypeVar("T")

PARAMS_FILE = "params.yaml"


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in get_args(tp))
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, key: str) -> Any:
    """Convert ``value`` to type ``tp`` strictly, raising ConfigError naming ``key``."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{key}: {value!r} is not {_type_name(tp)}")
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            valid = ", ".join(str(c) for c in choices)
            raise ConfigError(f"{key}: {value!r} is not a valid choice; valid: {valid}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping for {tp.__name__}, got {type(value).__name__}")
        return from_dict(tp, value, prefix=key)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {type(value).__name__} {value!r}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{key}: expected {len(args)} items, got {len(value)}")
            return tuple(
                _convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
            )
        item = args[0] if args else Any
        items = [_convert(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping, got {type(value).__name__}")
        kt, vt = get_args(tp) or (Any, Any)
        return {_convert(k, kt, key): _convert(v, vt, f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if tp is Path:
        if not isinstance(value, (str, os.PathLike)):
            raise ConfigError(f"{key}: expected a path, got {value!r}")
        return Path(value)
    raise TypeError(f"unsupported config type {tp!r} at {key}")  # a programming error, not a user's


def from_dict(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; unknown or missing keys are one-line ConfigErrors.

    Args:
        cls: a dataclass type; its fields' annotations drive conversion.
        data: the mapping read from YAML.
        prefix: dotted path of ``data`` in params.yaml, for messages.
    """
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    where = f"{prefix}." if prefix else ""
    unknown = sorted(set(data) - set(fields))
    # A class may name keys an older params.yaml holds (``RENAMED_KEYS``: old key → what to write).
    renamed = [k for k in unknown if k in getattr(cls, "RENAMED_KEYS", {})]
    if renamed:
        raise ConfigError(f"{where}{renamed[0]}: no longer read; {cls.RENAMED_KEYS[renamed[0]]}")
    if unknown:
        valid = ", ".join(sorted(fields))
        raise ConfigError(f"{where}{unknown[0]}: unknown key; valid keys: {valid}")
    kwargs = {}
    for name, field in fields.items():
        key = f"{where}{name}"
        if name not in data:
            if field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key}: missing required key")
            continue
        value = data[name]
        if value == "???":
            raise ConfigError(f"{key}: must be given (it is '???' in conf/); set it with -S {key}=…")
        kwargs[name] = _convert(value, hints[name], key)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as exc:  # __post_init__ validation
        raise ConfigError(f"{prefix or cls.__name__}: {exc}") from exc


def to_dict(obj: Any) -> Any:
    """A dataclass (possibly nested) as plain YAML/JSON-able data."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj


def read_params(path: str | os.PathLike[str] = PARAMS_FILE) -> dict[str, Any]:
    """Read ``params.yaml``; a missing or malformed file is a one-line ConfigError."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(
            f"{path}: not found; run 'edgeflow config compose' (or 'make params') in the repo root"
        )
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark else ""
        raise ConfigError(
            f"{path}:{line} is not valid YAML; recompose it with 'edgeflow config compose'"
        ) from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at the top level")
    return data


def stage_sections(cls: type) -> list[str]:
    """The top-level params sections a stage config class reads (its field names)."""
    return [f.name for f in dataclasses.fields(cls)]


def load_stage_config(cls: type[T], params: str | os.PathLike[str] | dict[str, Any] = PARAMS_FILE) -> T:
    """Load the sections that stage config ``cls`` declares (one field per section) from params.

    Only the declared sections are read, so ``dvc.yaml``'s ``params:`` for the stage can list exactly
    ``stage_sections(cls)`` and a change elsewhere never reruns it.
    """
    data = params if isinstance(params, dict) else read_params(params)
    subset = {}
    for name in stage_sections(cls):
        if name not in data:
            raise ConfigError(
                f"{name}: section missing from params.yaml; recompose it with 'edgeflow config compose'"
            )
        subset[name] = data[name]
    return from_dict(cls, subset)


def validate_choice(name: str, value: Any, choices: typing.Iterable[Any]) -> None:
    """Raise ValueError naming ``name`` if ``value`` is not one of ``choices`` (for __post_init__)."""
    choices = list(choices)
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not valid; valid: {', '.join(map(str, choices))}")


def require_positive(**values: float) -> None:
    """Raise ValueError for the first value that is not > 0 (for __post_init__)."""
    for name, value in values.items():
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value}")


def require_finite(**values: float | None) -> None:
    """Raise ValueError for the first value that is NaN or ±inf (None passes), for __post_init__:
    a YAML ``.inf`` must never switch a limit or a timeout off."""
    import math

    for name, value in values.items():
        if value is not None and not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, got {value}")


def require_range(name: str, value: float, low: float, high: float) -> None:
    """Raise ValueError unless ``low <= value <= high`` (finite), naming the valid range."""
    import math

    if not (math.isfinite(value) and low <= value <= high):
        raise ValueError(f"{name} must be in [{low:g}, {high:g}], got {value}")
