stages:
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
