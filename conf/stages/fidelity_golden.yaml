# @package _global_
fidelity_golden:
  # Held-out frames the FP32 reference (the checkpoint export-onnx exported) and every engine run on
  # (the seed: 30).
  frames: 30
