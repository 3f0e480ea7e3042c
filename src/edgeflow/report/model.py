"""The report as data: tables of cells (text + the MLflow run it came from), plots, sections.

Builders fill these from the stage outputs; :mod:`edgeflow.report.render` turns them into Markdown
and HTML. Keeping the two apart lets tests assert on the numbers, not on markup.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from edgeflow.report.sources import StageOutput, as_float

EMPTY = "—"


@dataclass(frozen=True)
class Cell:
    """One table cell: its text and, for a measured number, the MLflow run that produced it."""

    text: str
    # MLflow UI link of the run the value came from (None: not a measured value, or no run).
    url: str | None = None
    # Which stage output the value came from (``benchmark@int8``), for the tooltip.
    source: str | None = None

    def __str__(self) -> str:
        return self.text


def cell(value: Any, fmt: str | Callable[[Any], str] = "{}", src: StageOutput | None = None) -> Cell:
    """A cell for ``value`` (``—`` when None), linked to ``src``'s MLflow run."""
    if value is None:
        return Cell(EMPTY)
    text = fmt(value) if callable(fmt) else fmt.format(value)
    return Cell(text, url=src.url if src else None, source=src.name if src else None)


def num(value: Any, fmt: str = "{:.3g}", src: StageOutput | None = None) -> Cell:
    """A numeric cell: ``value`` read with :func:`as_float`, ``—`` when not a finite number."""
    f = as_float(value)
    return cell(f, fmt, src) if f is not None else Cell(EMPTY)


def text(value: Any) -> Cell:
    return Cell(EMPTY if value is None or value == "" else str(value))


@dataclass
class Table:
    """One report table."""

    # Stable id (anchor in HTML, key for tests).
    key: str
    title: str
    columns: list[str]
    rows: list[list[Cell]] = field(default_factory=list)
    # Sentences under the table: protocol, rules, caveats.
    notes: list[str] = field(default_factory=list)
    # Stage outputs whose absence left this table empty or partial.
    missing: list[str] = field(default_factory=list)

    def add(self, *cells: Cell | str) -> None:
        row = [c if isinstance(c, Cell) else Cell(str(c)) for c in cells]
        if len(row) != len(self.columns):
            raise ValueError(f"table {self.key}: row has {len(row)} cells, {len(self.columns)} columns")
        self.rows.append(row)

    def column(self, name: str) -> list[str]:
        i = self.columns.index(name)
        return [r[i].text for r in self.rows]

    def row(self, first: str) -> list[str]:
        """The texts of the row whose first cell is ``first``."""
        for r in self.rows:
            if r[0].text == first:
                return [c.text for c in r]
        raise KeyError(f"table {self.key}: no row {first!r}")

    @property
    def filled(self) -> bool:
        """Whether any cell holds a measured value (one that came from a stage output)."""
        return any(c.source is not None and c.text != EMPTY for r in self.rows for c in r)


@dataclass
class Plot:
    """One embedded figure."""

    key: str
    title: str
    # PNG bytes (None: not enough data to draw it; ``missing`` says why).
    png: bytes | None
    caption: str = ""
    missing: list[str] = field(default_factory=list)


@dataclass
class Section:
    """A heading with its tables, plots and free paragraphs, in order."""

    key: str
    title: str
    intro: str = ""
    tables: list[Table] = field(default_factory=list)
    plots: list[Plot] = field(default_factory=list)
    paragraphs: list[str] = field(default_factory=list)


@dataclass
class Report:
    title: str
    # Lines under the title: when, from what, which profile.
    context: list[str]
    sections: list[Section]
    # Stage outputs a full pipeline would have and this run lacks.
    missing: list[str]
    # What a reader must see before any number: (kind, text), kind "alarm" (red) or "info".
    banners: list[tuple[str, str]] = field(default_factory=list)

    def table(self, key: str) -> Table:
        for s in self.sections:
            for t in s.tables:
                if t.key == key:
                    return t
        raise KeyError(f"no table {key!r}")

    def plot(self, key: str) -> Plot:
        for s in self.sections:
            for p in s.plots:
                if p.key == key:
                    return p
        raise KeyError(f"no plot {key!r}")

    def tables(self) -> list[Table]:
        return [t for s in self.sections for t in s.tables]

    def plots(self) -> list[Plot]:
        return [p for s in self.sections for p in s.plots]
