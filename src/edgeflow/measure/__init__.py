"""Fidelity, timing, FLOPs, peak matrix-multiply rate and control-loop feasibility of engines.

Device-safe: nothing here imports torch, lerobot or mlflow at module load (the host halves —
golden outputs from the PyTorch reference, the eager baseline, the acceptance benchmark's model
build — import them lazily inside functions), and everything runs on Python 3.10.
"""
