# @package _global_
export_onnx:
  # Policy to export: "" = the one artifacts/select/selected.json names; else act | diffusion.
  policy: ""
  # ONNX opset (>= 17 keeps LayerNormalization one op).
  opset: 17
  # torch.onnx exporter: legacy (node names keep module scopes for the layer report) or dynamo.
  exporter: legacy
  # Held-out observations compared between ORT fp32 and PyTorch.
  parity_frames: 16
  # Largest allowed |ORT - PyTorch| per action dimension, as a fraction of its dataset range.
  max_parity_dev_of_range: 1.0e-4
  # Also export Diffusion Policy's denoising step when artifacts/train/diffusion has a checkpoint.
  diffusion_denoiser: true
