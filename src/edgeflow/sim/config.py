"""Render quality of the simulator's cameras (MuJoCo offscreen rendering).

Kept in its own module (no MuJoCo import) so configs that embed it load on any machine.
"""

from __future__ import annotations

from dataclasses import dataclass

from edgeflow.core.config import require_positive


@dataclass(frozen=True)
class RenderConfig:
    """How the simulator renders the task's cameras.

    gym-aloha's XML asks for a 4096² shadow map and 4× multisampling, which dominate the render
    cost on a CPU (shared/MEASURED.md: 82–93 ms for one 480×640 view stock, ~12 ms without).
    Whatever is chosen is recorded with the dataset, since it changes the pixels a policy sees.
    """

    # Cast shadows from the scene's shadow-casting light (MuJoCo mjRND_SHADOW).
    shadows: bool = False
    # 4x multisample anti-aliasing of the offscreen buffer (off: 0 samples).
    multisample: bool = False
    # Side of the square shadow map in pixels (used only with shadows on; the XML's stock is 4096).
    shadow_size_px: int = 1024

    def __post_init__(self) -> None:
        require_positive(shadow_size_px=self.shadow_size_px)
        if self.shadow_size_px & (self.shadow_size_px - 1):
            raise ValueError(f"shadow_size_px must be a power of two, got {self.shadow_size_px}")

    @property
    def offscreen_samples(self) -> int:
        """MuJoCo's ``vis.quality.offsamples`` for this config."""
        return 4 if self.multisample else 0
