# @package _global_
benchmark:
  # PyTorch eager FP32 measured in the same run as the baseline ("none" on a device without torch).
  baseline: pytorch
  # Device of the PyTorch baseline (cuda: an explicit non-default stream).
  torch_device: cpu
  # Untimed calls before each repeat (the seed: 20).
  warmup_iters: 20
  # Minimum measured seconds per repeat (the seed: 15).
  min_duration_s: 15.0
  # Minimum measured calls per repeat.
  min_iters: 10
  # Repeats per candidate, interleaved across candidates, for the 95 % interval.
  repeats: 3
  # Intra-op threads of every runtime (0: each runtime's default, all cores).
  threads: 0
  # Time the fp32 engine beside fp16/int8 in the same run: compilation effect vs precision effect.
  with_fp32_engine: true
  peak:
    # Square matmul sizes tried; the best rate is this machine's peak for the precision.
    sizes: [512, 1024, 2048]
    # Seconds of measurement per size and method.
    min_duration_s: 1.0
