"""What one twin camera does to a rendered frame besides pixel noise: exposure drift,
defocus and JPEG compression (``[render]`` keys), with the pure functions of
:mod:`.effects` in a camera's order (light, optics, sensor, encoding).

The exposure gain random-walks about 1 from frame to frame: its logarithm is a
first-order autoregressive process with correlation time ``exposure_frames`` and
stationary standard deviation ``exposure_drift`` (an auto-exposure that hunts slowly),
drawn from the camera's own seeded generator and started from its stationary spread.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from . import effects

if TYPE_CHECKING:
    from .scene import RenderSpec


class CameraSensor:
    """One camera's exposure walk, defocus and JPEG encoding after the renderer."""

    def __init__(self, render: RenderSpec, rng: np.random.Generator) -> None:
        self.rng = rng
        self._log_gain: float | None = None
        self.set_render(render)

    def set_render(self, render: RenderSpec) -> None:
        """New settings (a render event); the walk goes on from where it is."""
        self.drift = render.exposure_drift
        self.rho = math.exp(-1.0 / render.exposure_frames)
        self.defocus_px = render.defocus_px
        self.jpeg_quality = render.jpeg_quality

    @property
    def active(self) -> bool:
        """Whether any effect is on (the default scene's frames skip this object)."""
        return bool(self.drift > 0.0 or self.defocus_px > 0.0 or self.jpeg_quality > 0)

    @property
    def gain(self) -> float:
        """The exposure gain of the last frame (1 before the first)."""
        return math.exp(self._log_gain) if self._log_gain is not None else 1.0

    def next_gain(self) -> float:
        """Step the walk by one frame; returns the new gain."""
        sigma = math.log1p(self.drift)
        if self._log_gain is None:
            self._log_gain = sigma * float(self.rng.standard_normal())
        else:
            self._log_gain = self.rho * self._log_gain + sigma * math.sqrt(1.0 - self.rho**2) * float(self.rng.standard_normal())
        return self.gain

    def before_noise(self, bgr: np.ndarray, *, gain: float | None = None) -> np.ndarray:
        """Exposure by ``gain`` (the frame's step of the walk, :meth:`next_gain`; None:
        none, as without drift or noise) and defocus."""
        if gain is not None:
            bgr = effects.exposure(bgr, gain)
        if self.defocus_px > 0.0:
            bgr = effects.defocus(bgr, self.defocus_px)
        return bgr

    def after_noise(self, bgr: np.ndarray) -> np.ndarray:
        """JPEG encoding and decoding."""
        return effects.jpeg(bgr, self.jpeg_quality) if self.jpeg_quality > 0 else bgr
