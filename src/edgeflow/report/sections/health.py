"""Training health: whether each trained ACT sees the camera (``train.json``'s ``health``, written
from the checks at every checkpoint: :mod:`edgeflow.training.health`)."""

from __future__ import annotations

from edgeflow.report.model import EMPTY, Table, num, text
from edgeflow.report.sections.common import yes_no
from edgeflow.report.sources import PipelineOutputs, train_summary


def health_table(outs: PipelineOutputs) -> Table:
    """One row per trained policy: its backbone normalization and its last health check."""
    t = Table(
        "health",
        "Training health: does the policy see?",
        [
            "policy",
            "backbone norm",
            "checks",
            "last checked step",
            "feature map > 0",
            "feature spread",
            "first-chunk spread",
            "demonstrations' spread",
            "ratio",
            "blind",
            "first blind step",
            "most blind in a row",
        ],
    )
    trains = outs.items("train")
    t.missing += [f"train@{p}" for p in ("act",) if p not in trains]
    for name in sorted(trains):
        o = trains[name]
        info = train_summary(o)
        h = dict(info.health) if info and info.health else {}
        if not h and name != "act":
            continue
        t.add(
            name,
            text(info.backbone_norm if info else None),
            num(h.get("checks"), "{:.0f}", o),
            num(h.get("last_step"), "{:.0f}", o),
            num(h.get("positive_fraction"), "{:.1%}", o),
            num(h.get("feature_spread"), "{:.3g}", o),
            num(h.get("chunk_spread"), "{:.3g}", o),
            num(h.get("demo_spread"), "{:.3g}", o),
            num(h.get("chunk_spread_ratio"), "{:.3g}", o),
            text(yes_no(h.get("blind")) if h else None),
            num(h.get("first_blind_step"), "{:.0f}", o) if h.get("first_blind_step") is not None else EMPTY,
            num(h.get("most_consecutive_blind"), "{:.0f}", o),
        )
    t.notes.append(
        "At every checkpoint the policy runs, in eval mode, on the first frames of held-out episodes (only "
        "the object's position differs). Blind: the backbone's final feature map is (almost) never positive "
        "or the same for every frame, or the first chunk's spread across the frames (std, from 40 % of the "
        "chunk on, robot units) is under train.health_min_chunk_spread_ratio of the demonstrations'. A loss "
        "curve cannot show this: a blind ACT can reach a lower loss than one that sees. The curve per "
        "checkpoint is the train output's health.csv."
    )
    return t
