# @package _global_
build_engine:
  # Backend that builds and runs the engines: onnxruntime (here) or tensorrt (Jetson).
  backend: onnxruntime
  # ONNX Runtime intra-op threads while building (0: ORT's default).
  threads: 0
  fp16:
    # Regexes on node names kept FP32.
    block_nodes: []
    # Op types kept FP32 beyond onnxconverter-common's default block list.
    block_ops: []
  int8:
    # Op types that get INT8 (Softmax excluded: its fixed 1/255 step destroys ~900-key attention).
    op_types: [Conv, Gemm, MatMul]
    # Regexes on node names kept FP32, e.g. "/decoder/".
    exclude_scopes: []
    # Regexes on node names: if given, only matching nodes are quantized.
    include_scopes: []
    # Per-output-channel weight scales.
    per_channel: false
    # Activation type: QUInt8 (x86 CPU) or QInt8 (symmetric).
    activation_type: QUInt8
    # TensorRT INT8: explicit (Q/DQ ONNX) or implicit (entropy calibrator, deprecated since TRT 10.1).
    tensorrt_mode: explicit
  tensorrt:
    # Builder workspace limit in MiB.
    workspace_mb: 1024
    # Builder optimization level 0-5.
    optimization_level: 3
    # Timing / calibration caches, keyed on TRT version, precision, GPU arch and ONNX hash.
    cache_dir: ~/.cache/edgeflow/tensorrt
