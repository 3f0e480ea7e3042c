"""The one place that decides whether an optional package is there.

Heavy or platform-specific packages (torch, lerobot, tensorrt, gi, mlflow) are imported lazily
through :func:`require`, whose error names the extra that brings them.
"""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

from edgeflow.core.errors import MissingDependencyError

# Which extra of edgeflow (or which system package) provides each optional import.
_PROVIDERS: dict[str, str] = {
    "torch": "pip install 'edgeflow[host]'",
    "lerobot": "pip install 'edgeflow[host]'",
    "mlflow": "pip install 'edgeflow[host]'",
    "hydra": "pip install 'edgeflow[host]'",
    "dvc": "pip install 'edgeflow[host]'",
    "onnx": "pip install 'edgeflow[device]'",
    "onnxruntime": "pip install 'edgeflow[device]'",
    "onnxconverter_common": "pip install 'edgeflow[host]'",
    "openvino": "pip install 'edgeflow[device]' (or 'edgeflow[openvino]')",
    "nncf": "pip install 'edgeflow[openvino]'",
    "cv2": "pip install 'edgeflow[device]'",
    "gym_aloha": "pip install 'edgeflow[sim]'",
    "mujoco": "pip install 'edgeflow[sim]'",
    "gi": "pip install 'edgeflow[sensing]' (and apt-get install gir1.2-gstreamer-1.0)",
    "tensorrt": "install TensorRT (JetPack 6 ships it for Python 3.10)",
    "matplotlib": "pip install 'edgeflow[host]'",
}


def is_available(module: str) -> bool:
    """Whether ``module`` can be imported, without importing it."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def require(module: str, purpose: str = "") -> ModuleType:
    """Import ``module`` or fail with a one-line error naming how to install it.

    Args:
        module: dotted module name, e.g. ``"onnxruntime"``.
        purpose: what it is needed for, for the message (``"INT8 calibration"``).
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        top = module.split(".")[0]
        how = _PROVIDERS.get(top, f"pip install {top}")
        need = f" for {purpose}" if purpose else ""
        raise MissingDependencyError(
            f"'{module}' is needed{need} but is not installed ({exc}); fix: {how}"
        ) from exc
