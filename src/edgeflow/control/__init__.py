"""Device-side control: the fixed-rate loop, its safety filter, robot targets, ``edgeflow deploy``.

- :mod:`edgeflow.control.loop`: :class:`~edgeflow.control.loop.ControlLoop` (observe → infer on a
  worker thread → act, deadline accounting, safe stops), also in lockstep on a simulated clock
  (``ControlLoop.lockstep``), which is how :mod:`edgeflow.evaluation` runs its episodes.
- :mod:`edgeflow.control.ensemble`: ACT temporal ensembling (LeRobot's arithmetic, numpy).
- :mod:`edgeflow.control.safety`: joint limits from the dataset, a joint speed limit (per second).
- :mod:`edgeflow.control.robots`: the ``sim`` and ``so101`` targets behind one interface.
- :mod:`edgeflow.control.deploy`: ``edgeflow deploy``; :mod:`edgeflow.control.eval`: the ``eval`` stage.

No torch, lerobot or mlflow at import (Python 3.10, numpy + ONNX Runtime / TensorRT).
"""

from edgeflow.control.config import ControlConfig, SafetyConfig

__all__ = ["ControlConfig", "SafetyConfig"]
