"""Camera backends by name. Each module registers its class at import; importing them is light
(cv2 and gi are imported when a camera is created, through edgeflow.core.optional.require)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from edgeflow.core.registry import Registry

if TYPE_CHECKING:
    from edgeflow.sensing.camera import ThreadedCamera
    from edgeflow.sensing.config import CameraConfig

CAMERAS: Registry[type[ThreadedCamera]] = Registry("camera backend")


def _load_builtin() -> None:
    import edgeflow.sensing.gstreamer  # noqa: F401  (registers "gstreamer")
    import edgeflow.sensing.legacy  # noqa: F401  (registers "legacy")


def make_camera(config: CameraConfig, name: str = "", device: str | None = None) -> ThreadedCamera:
    """The camera of ``config.backend`` (unknown names fail with the known ones).

    Args:
        config: the camera section.
        name: a label for logs and errors (the camera's key, e.g. ``top``).
        device: overrides ``config.device`` (one device or URL per camera).
    """
    return CAMERAS.get(config.backend)(config, name=name, device=device)


_load_builtin()
