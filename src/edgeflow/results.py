"""Typed stage results: the checks every ``Result.from_json`` shares (one module, so a stage that reads
no result does not depend on it: it is in the ``deps`` of the stages that import it, not in ``core``).

Each producing area owns its typed results (``edgeflow.measure.results``, ``edgeflow.control.results``,
``edgeflow.sensing.results`` …): frozen dataclasses whose ``to_json()`` is exactly what the stage
writes and whose ``from_json(data, source)`` reads it back, raising a one-line
:class:`~edgeflow.core.errors.DataError` naming the file and the key on a bad layout. Keys a result
does not type travel unchanged in its ``extra``. Device-safe (Python 3.10, standard library only).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from edgeflow.core.errors import DataError

# A JSON number (bool is refused by need()).
NUMBER = (int, float)


def kind_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(
        {"Mapping": "an object", "list": "a list", "str": "a string"}.get(k.__name__, k.__name__)
        for k in kinds
    )


def need(data: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    """``data[key]``, which must be present and of ``kind`` (a bool is no number); else a DataError."""
    if key not in data:
        raise DataError(f"{where}: no {key!r}; rerun the stage that wrote it")
    v = data[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(v, kinds) or (isinstance(v, bool) and bool not in kinds):
        raise DataError(f"{where}: {key!r} is {type(v).__name__}, not {kind_name(kind)}")
    return v


def maybe(data: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    """``data[key]`` when present and not null, else None."""
    if data.get(key) is None:
        return None
    return need(data, key, kind, where)


def extra(data: Mapping[str, Any], typed: tuple[str, ...], optional: tuple[str, ...]) -> dict[str, Any]:
    """The keys not typed, plus optional typed keys written as null (so ``to_json`` gives them back)."""
    return {k: v for k, v in data.items() if k not in typed or (k in optional and v is None)}


def put(out: dict[str, Any], **values: Any) -> dict[str, Any]:
    """``out`` with each of ``values`` that is not None added."""
    out.update({k: v for k, v in values.items() if v is not None})
    return out


def need_object(data: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise DataError(f"{where}: not a JSON object")
    return data
