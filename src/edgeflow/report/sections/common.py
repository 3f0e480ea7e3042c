"""What several report sections share: the precision order and ``mean ± spread`` cells."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from edgeflow.report.model import EMPTY, Cell, cell
from edgeflow.report.sources import StageOutput, as_float

PRECISIONS = ("fp32", "fp16", "bf16", "int8")


def precision_of(name: str) -> str | None:
    """The precision a name ends in (``int8``, ``engine_int8``, ``ort-int8``), None if none."""
    return next(
        (p for p in PRECISIONS if name == p or name.endswith(f"-{p}") or name.endswith(f"_{p}")), None
    )


def order(names: list[str]) -> list[str]:
    """Precisions first in fp32 → fp16 → bf16 → int8 order, then the rest alphabetically."""

    def key(n: str) -> tuple[int, str]:
        p = precision_of(n)
        return (PRECISIONS.index(p) if p is not None else len(PRECISIONS)), n

    return sorted(names, key=key)


def pm(value: Any, fmt: str = "{:.3g}") -> str | None:
    """``mean ± half-width`` (or ± std) of a metric that is a dict of repeated-run statistics."""
    mean = as_float(value)
    if mean is None:
        return None
    s = fmt.format(mean)
    if isinstance(value, Mapping):
        spread = as_float(value.get("half_width"))
        label = "95 % CI"
        lo, hi = as_float(value.get("lo")), as_float(value.get("hi"))
        if spread is None and lo is not None and hi is not None:
            return f"{s} [{fmt.format(lo)}, {fmt.format(hi)}]"
        if spread is None:
            spread, label = as_float(value.get("std")), "sd"
        if spread is not None and spread > 0:
            s += f" ± {fmt.format(spread)} ({label})"
    return s


def spread_cell(value: Any, src: StageOutput | None, fmt: str = "{:.3g}") -> Cell:
    s = pm(value, fmt)
    return cell(s, "{}", src) if s is not None else Cell(EMPTY)


def yes_no(v: Any) -> str | None:
    return None if v is None else ("yes" if bool(v) else "no")
