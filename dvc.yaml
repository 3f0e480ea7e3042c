stages:
  collect:
    # Demonstrations (scripted expert in the sim, or SO-101 teleop) -> a LeRobotDataset.
    cmd: python stages/collect.py
    deps:
      - stages/collect.py
      - src/edgeflow/core
      - src/edgeflow/sim
      - src/edgeflow/data
    params:
      - base
      - paths
      - task
      - collect
    outs:
      - artifacts/collect
  dataset:
    # Validation, seeded train/held-out split by episode, per-dimension stats, dataset card.
    cmd: python stages/dataset.py
    deps:
      - stages/dataset.py
      - src/edgeflow/core
      - src/edgeflow/sim
      - src/edgeflow/data
      - artifacts/collect
    params:
      - base
      - paths
      - task
      - dataset
    outs:
      - artifacts/dataset
  export-onnx:
    # The selected policy's inference graph (no VAE encoder), opset 17, parity vs PyTorch on held-out frames.
    cmd: python stages/export_onnx.py
    deps:
      - stages/export_onnx.py
      - src/edgeflow/core
      - src/edgeflow/export
      - src/edgeflow/engines
      - artifacts/select/selected.json
      - artifacts/train/act/pretrained_model
      - artifacts/train/diffusion/pretrained_model
      - artifacts/collect/dataset
      - artifacts/dataset/split.json
      - artifacts/dataset/stats.json
    params:
      - base
      - paths
      - export_onnx
    outs:
      - artifacts/export-onnx
  calibrate:
    # ~100 stratified training observations, preprocessed as the engine does, and the INT8 ranges.
    cmd: python stages/calibrate.py
    deps:
      - stages/calibrate.py
      - src/edgeflow/core
      - src/edgeflow/export
      - src/edgeflow/engines
      - artifacts/export-onnx
      - artifacts/collect/dataset
      - artifacts/dataset/split.json
    params:
      - base
      - paths
      - calibrate
    outs:
      - artifacts/calibrate
  build-engine:
    # Device-bound: one engine folder per precision (model + engine.json + layers.json); int8 reads calibrate.
    matrix:
      precision: [fp32, fp16, int8]
    cmd: python stages/build_engine.py ${item.precision}
    deps:
      - stages/build_engine.py
      - src/edgeflow/core
      - src/edgeflow/engines
      - artifacts/export-onnx
      - artifacts/calibrate
    params:
      - base
      - paths
      - build_engine
    outs:
      - artifacts/build-engine/${item.precision}
  camera-bench:
    # Device-bound (no upstream data): capture cost of each backend on the seed's 3 x 640x480 @ 10 fps.
    matrix:
      backend: [legacy, gstreamer]
    cmd: python stages/camera_bench.py ${item.backend}
    deps:
      - stages/camera_bench.py
      - src/edgeflow/core
      - src/edgeflow/sensing
    params:
      - base
      - paths
      - camera
      - camera_bench
    outs:
      - artifacts/camera-bench/${item.backend}
  fidelity-golden:
    cmd: python stages/fidelity_golden.py
    deps:
      - stages/fidelity_golden.py
      - src/edgeflow/core
      - src/edgeflow/bench
      - src/edgeflow/export
      - artifacts/train/${fidelity_golden.policy}/pretrained_model
      - artifacts/collect/dataset
      - artifacts/dataset/split.json
      - artifacts/dataset/stats.json
    params:
      - base
      - paths
      - fidelity_golden
    outs:
      - artifacts/fidelity-golden
  fidelity:
    matrix:
      precision: [fp32, fp16, int8]
    cmd: python stages/fidelity.py ${item.precision}
    deps:
      - stages/fidelity.py
      - src/edgeflow/core
      - src/edgeflow/bench
      - src/edgeflow/engines
      - artifacts/fidelity-golden
      - artifacts/build-engine/${item.precision}
    params:
      - base
      - paths
      - fidelity
    outs:
      - artifacts/fidelity/${item.precision}
  benchmark:
    matrix:
      precision: [fp32, fp16, int8]
    cmd: python stages/benchmark.py ${item.precision}
    deps:
      - stages/benchmark.py
      - src/edgeflow/core
      - src/edgeflow/bench
      - src/edgeflow/engines
      - src/edgeflow/export
      - artifacts/fidelity-golden
      - artifacts/build-engine/${item.precision}
    params:
      - base
      - paths
      - benchmark
    outs:
      - artifacts/benchmark/${item.precision}
  feasibility:
    cmd: python stages/feasibility.py
    deps:
      - stages/feasibility.py
      - src/edgeflow/core
      - src/edgeflow/bench
      - artifacts/benchmark/fp32
      - artifacts/benchmark/fp16
      - artifacts/benchmark/int8
    params:
      - base
      - paths
      - feasibility
    outs:
      - artifacts/feasibility
metrics:
  - artifacts/collect/metrics.json
  - artifacts/dataset/metrics.json
  - artifacts/export-onnx/metrics.json
  - artifacts/calibrate/metrics.json
  - artifacts/build-engine/fp32/metrics.json
  - artifacts/build-engine/fp16/metrics.json
  - artifacts/build-engine/int8/metrics.json
