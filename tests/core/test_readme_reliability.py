"""The Reliability table (docs/reliability.md, linked from README's Reliability section) is the
project's promise: at least 40 rows, each naming a test that exists in the suite (so a renamed or
deleted test breaks this one, not the promise)."""

from __future__ import annotations

import re

from tests.conftest import REPO


def reliability_rows() -> list[tuple[str, str]]:
    text = (REPO / "docs" / "reliability.md").read_text(encoding="utf-8")
    section = text.split("# Reliability\n", 1)[1]
    rows = []
    for line in section.splitlines():
        m = re.match(r"^\|.*\| `([^`]+)::([A-Za-z0-9_]+)` \|$", line)
        if m:
            rows.append((m.group(1), m.group(2)))
    return rows


def test_every_reliability_row_names_a_test_that_exists():
    rows = reliability_rows()
    assert len(rows) >= 40, len(rows)
    for path, name in rows:
        source = (REPO / "tests" / path).read_text(encoding="utf-8")
        assert re.search(rf"^(async )?def {re.escape(name)}\(", source, re.M), f"{path}::{name} is not a test"
