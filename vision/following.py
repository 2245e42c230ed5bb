"""Learned appearances that follow the light while the cameras watch
(:class:`AppearanceFollower`), and a call for relearning when a sudden change loses
both targets.

:class:`~vision.pipeline.VisionObserver` runs one when it detects with a learned
appearance (:meth:`~vision.pipeline.VisionObserver.use_config` with ``models``): after
each observation every target seen whole in a camera lends its blob's interior pixels
to :func:`vision.appearance_model.follow`, which moves the model's colour and
brightness a step towards them within bounds; when the followed colour has moved
``APPLY_STEP`` from the one the detector uses, the detector gets the new one. A lamp
dimming, an exposure drift or a white-balance shift is followed this way; a change too
sudden to follow loses both targets, and after ``RELEARN_AFTER`` such observations in a
row :attr:`AppearanceFollower.relearn_due` says to learn again.

Imports ``appearance_model``, ``config``, ``detect`` (the detection type) and
``saturated`` of this package.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np

from .appearance_model import LossWatch, TargetModel, detection_pixels, follow
from .config import TargetConfig
from .detect import SPLIT_NOTE, Detection
from .saturated import colour_distance

log = logging.getLogger(__name__)

#: A detection lends its pixels only when the marker's outline says at most this much of
#: it is hidden (a finger or the object in front mixes other pixels in), and not when it
#: was split from a look-alike of its colour: the split keeps the pixels nearest the
#: colour in use, which read purer than the whole marker, and following them makes the
#: next split cut deeper (on the harsh held-out lab the marker's colour ran from (0.23,
#: 0.65) to (0.19, 0.75) in twelve grasps, after which the marker itself no longer fit).
CONFIDENT_HIDDEN = 0.1
#: The detector gets the followed colour once it lies this far (colour_distance) from the
#: one in use, or its brightness floor this many grey levels: rebuilding the detector's
#: settings every frame would buy nothing.
APPLY_STEP = 0.01
APPLY_FLOOR = 0.5
#: A target seen in neither camera this many observations in a row, its colour followed
#: away from the learned one, goes back to the learned colour: following a look-alike
#: the tracker held for a while (a whole green ball of the marker's paint) can take the
#: colour where the target itself no longer fits, and then nothing would bring it back
#: (the harsh lab, paper seed 43: the marker's colour moved 0.33 in one grasp and every
#: grasp after it failed at its first look). A grasp's first look gives up after about
#: six looks, so this comes within one grasp. Only a colour followed at least
#: UNFOLLOW_DRIFT from the learned one (colour_distance) goes back: the light's own changes
#: took it at most 0.20 away over the acceptance's 36 campaigns (the harsh lab's), the
#: runaway 0.33, and going back at any drift cost paper 14 grasps on the harsh lab.
UNFOLLOW_AFTER = 6
UNFOLLOW_DRIFT = 0.25


class AppearanceFollower:
    """The learned models of the targets (``models``, by target name) over the detector
    settings they were made from (``base``), followed observation by observation."""

    def __init__(self, models: Mapping[str, TargetModel], base: Mapping[str, TargetConfig]) -> None:
        self.models = dict(models)
        self.learned = dict(models)
        self.base = dict(base)
        self._lost = {name: 0 for name in self.models}  # observations in a row seeing it in neither camera
        self.applied = dict(self.models)
        #: The detector's settings made from ``applied``: rebuilt only when it changes
        #: (every observation asks for them).
        self.targets = {name: model.target_config(self.base[name]) for name, model in self.applied.items()}
        self.watch = LossWatch()
        self.followed = 0
        self.applied_count = 0

    def target(self, name: str) -> TargetConfig:
        """The detector's settings for ``name`` from its model as last applied."""
        return self.targets[name]

    def observed(self, images: Sequence[np.ndarray], detections: Mapping[str, Sequence[Detection]]) -> dict[str, TargetConfig]:
        """Follow one observation (``images`` per camera, ``detections`` per target and
        camera); the targets whose detector settings changed, with the new ones."""
        self.watch = self.watch.seen(*[[d.valid for d in detections.get(name, ())] for name in ("gripper", "object")])
        if self.watch.due:
            log.warning("both targets lost in both cameras %d observations in a row: the light changed too much to "
                        "follow; relearn the appearance", self.watch.lost)
        changed: dict[str, TargetConfig] = {}
        for name in self.models:
            seen = any(d.valid for d in detections.get(name, ()))
            self._lost[name] = 0 if seen else self._lost[name] + 1
            applied = self.applied[name]
            if (self._lost[name] >= UNFOLLOW_AFTER and applied is not self.learned[name]
                    and colour_distance(applied.chroma, applied.learned_chroma) >= UNFOLLOW_DRIFT):
                log.warning("%s: not seen in %d observations in a row: back to the learned colour from the followed (%.4f, %.4f)",
                            name, self._lost[name], *self.models[name].chroma)
                self.models[name] = self.applied[name] = self.learned[name]
                changed[name] = self.targets[name] = self.learned[name].target_config(self.base[name])
                self._lost[name] = 0
        for name, model in self.models.items():
            target = self.target(name)
            pixels = [detection_pixels(img, d, target) for img, d in zip(images, detections.get(name, ()))
                      if d.valid and d.bbox is not None and d.hidden <= CONFIDENT_HIDDEN and SPLIT_NOTE not in d.note]
            if not pixels:
                continue
            step = follow(model, np.concatenate(pixels))
            if not step.moved:
                continue
            self.models[name] = step.model
            self.followed += 1
            if step.reason:
                log.info("%s: %s", name, step.reason)
            used = self.applied[name]
            if (colour_distance(step.model.chroma, used.chroma) >= APPLY_STEP
                    or abs(step.model.brightness_floor - used.brightness_floor) >= APPLY_FLOOR):
                self.applied[name] = step.model
                self.targets[name] = step.model.target_config(self.base[name])
                self.applied_count += 1
                changed[name] = self.targets[name]
                log.debug("%s: the detector follows to chromaticity (%.4f, %.4f), floor %.1f", name, *step.model.chroma,
                          step.model.brightness_floor)
        return changed

    @property
    def relearn_due(self) -> bool:
        """Both targets were lost in both cameras ``RELEARN_AFTER`` observations in a row."""
        return self.watch.due

    def state(self) -> dict:
        """The followed colours (and how far they moved from the learned ones) for logs and
        records."""
        return {name: {"chroma": [round(c, 4) for c in m.chroma],
                       "moved": round(colour_distance(m.chroma, m.learned_chroma), 4),
                       "floor": round(m.brightness_floor, 2)} for name, m in self.models.items()}
