"""The exported inference graph against its checkpoint (export-onnx's metrics)."""

from __future__ import annotations

from edgeflow.report import paper
from edgeflow.report.model import EMPTY, Table, num
from edgeflow.report.sources import PipelineOutputs, metric_root


def export_table(outs: PipelineOutputs) -> Table:
    """The exported inference graph against its checkpoint (export-onnx's metrics: VAE encoder
    excluded, sizes, parity vs PyTorch on held-out frames)."""
    o = outs.get("export-onnx")
    t = Table("export", "Exported inference graph", ["item", "this run", "seed"])
    if o is None:
        t.missing.append("export-onnx")
        return t
    m = metric_root(o)
    t.add("parameters, whole checkpoint", num(m.get("params_total"), "{:,.0f}", o), f"{paper.PARAMETERS:,}")
    t.add(
        "parameters, VAE encoder (training only, excluded)",
        num(m.get("params_vae_encoder"), "{:,.0f}", o),
        EMPTY,
    )
    t.add("parameters, inference graph", num(m.get("params_inference"), "{:,.0f}", o), EMPTY)
    t.add("checkpoint size (MB)", num(m.get("checkpoint_mb"), "{:.1f}", o), EMPTY)
    t.add("ONNX size (MB)", num(m.get("onnx_mb"), "{:.1f}", o), EMPTY)
    t.add("ONNX nodes", num(m.get("nodes"), "{:.0f}", o), EMPTY)
    t.add(
        "parity vs PyTorch: max deviation (fraction of range)",
        num(m.get("parity_max_dev_of_range"), "{:.2e}", o),
        EMPTY,
    )
    t.add("parity vs PyTorch: min cosine similarity", num(m.get("parity_cosine_min"), "{:.6f}", o), EMPTY)
    t.notes.append(
        "ORT fp32 against the PyTorch checkpoint on real held-out observations; the normalization travels "
        "in the engine manifest."
    )
    return t
