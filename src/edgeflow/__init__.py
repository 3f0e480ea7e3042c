"""edgeflow: from imitation-learning demonstrations to a quantized policy on an 8 GB edge device."""

__version__ = "0.1.0"
