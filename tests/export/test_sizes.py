"""The one table of random-weight ACT sizes: each name means one model, for every benchmark."""

from __future__ import annotations

from edgeflow.export.sizes import SIZES


def test_each_size_is_one_model_with_the_act_config_the_benchmarks_always_built():
    # Golden: what bench_engines.py (paper, and its former "small", now "tiny") and acceptance.py
    # (paper, small) built before the tables were merged; engines.json records act_config() as "config".
    assert SIZES["paper"].act_config() == dict(
        chunk_size=100,
        n_action_steps=100,
        dim_model=512,
        n_heads=8,
        dim_feedforward=3200,
        n_encoder_layers=4,
        n_decoder_layers=1,
    )
    assert list(SIZES["paper"].act_config()) == [
        "chunk_size",
        "n_action_steps",
        "dim_model",
        "n_heads",
        "dim_feedforward",
        "n_encoder_layers",
        "n_decoder_layers",
    ]
    paper, small, tiny = SIZES["paper"], SIZES["small"], SIZES["tiny"]
    assert (paper.height_px, paper.width_px, paper.cameras) == (
        480,
        640,
        ("top", "left_wrist", "right_wrist"),
    )
    assert (small.height_px, small.width_px, small.cameras) == (96, 128, paper.cameras)
    assert (small.chunk_size, small.dim_model, small.dim_feedforward, small.n_encoder_layers) == (
        100,
        256,
        1024,
        4,
    )
    assert (tiny.height_px, tiny.width_px, tiny.cameras) == (96, 128, ("top",))
    assert (tiny.chunk_size, tiny.dim_model, tiny.dim_feedforward, tiny.n_encoder_layers) == (
        20,
        256,
        1024,
        2,
    )


def test_inference_bench_and_engine_bench_read_the_same_table():
    import edgeflow.export.bench_engines as bench_engines
    import edgeflow.measure.acceptance as acceptance

    assert acceptance.SIZES is SIZES and bench_engines.SIZES is SIZES
