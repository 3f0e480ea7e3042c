# @package _global_
calibrate:
  # Observations in the calibration set (the seed: ~100), stratified over training episodes.
  samples: 100
  # Range method: entropy (the seed's), minmax or percentile.
  method: entropy
  # Histogram bins for entropy / percentile (a real count: ORT's quantize_static passes none).
  num_bins: 2048
  # Quantized bins the entropy search compares against (128 for 8-bit).
  num_quantized_bins: 128
  # Percentile kept by the percentile method, in percent.
  percentile: 99.999
  # Symmetric ranges around zero instead of [min, max].
  symmetric: false
  # Op types whose tensors get a range (build_engine.int8.op_types must be among them).
  op_types: [Conv, Gemm, MatMul]
  # Samples fed to ORT's calibrator per pass (bounds memory: shared/MEASURED.md's 24 GB peak).
  batch_size: 4
