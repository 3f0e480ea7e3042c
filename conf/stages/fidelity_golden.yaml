# @package _global_
fidelity_golden:
  # Held-out frames the FP32 reference and every engine run on (the seed: 30).
  frames: 30
  # Trained policy whose checkpoint is the reference (the one export-onnx exports).
  policy: act
