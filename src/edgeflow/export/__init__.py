"""Export: the selected policy to ONNX (host side: torch, lerobot), and the INT8 calibration set."""
