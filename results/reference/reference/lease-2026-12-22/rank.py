"""Rank candidates by their last health check: not blind first, then the chunk-spread ratio."""

import csv
import sys
from pathlib import Path

rows = []
for c in sys.argv[2:]:
    f = Path(sys.argv[1], c, "health.csv")
    if not f.is_file():
        print(c, "no-health", file=sys.stderr)
        continue
    with open(f) as fh:
        h = list(csv.DictReader(fh))
    if h:
        last = h[-1]
        rows.append((int(last["blind"]), -float(last["chunk_spread_ratio"]), c, last))
for blind, _neg, c, last in sorted(rows):
    print(
        c,
        "step",
        last["step"],
        "blind",
        blind,
        "ratio",
        last["chunk_spread_ratio"],
        "pos",
        last["positive_fraction"],
        "spread",
        last["feature_spread"],
    )
