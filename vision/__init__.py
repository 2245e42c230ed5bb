"""Stereo vision for the RV-M2: frame sources, the two frame grabbers, colour-blob
detection and tracking of the gripper marker and the object, and the observer that
turns two frame streams into :class:`Observation` objects for the controller.

Modules: ``errors`` (the exception tree), ``config`` (colour ranges, blob checks,
tracker and stereo settings; TOML), ``observation`` (:class:`Observation` and the
:class:`Observer` interface), ``contract`` (:func:`check_observer`), ``sphere`` (the
marker measured from the visible part of its outline, with a 1-sigma), ``detect`` (one
target in one image), ``track`` (window tracking with full-frame fallback), ``frame``
(:class:`Frame`, :class:`FrameSource`), ``sources`` (video files, image folders,
replays, synthetic), ``camera`` (live OpenCV cameras), ``stereo`` (the two frame
grabbers, pairing by timestamp), ``record`` (sessions to files and back), ``opening``
(a source from a command-line spec), ``pipeline`` (:class:`VisionObserver`),
``synthetic`` (test images with known ground truth), ``saturated`` (blobs of any hue),
``stations`` (learning looks, and their blobs followed through the arm's motions),
``appearance_model`` (a target's learned look, followed through the light) and
``appearance`` (both targets' looks learned from stereo looks around the arm's motions).

Import arrows (``a <- b``: b imports a); there are no cycles:

* ``errors`` <- ``observation`` <- ``contract``, ``pipeline``;
* ``observation`` <- ``config`` <- ``sphere`` <- ``detect`` <- ``track`` <- ``pipeline``;
  ``config`` <- ``synthetic``, ``stereo``;
* ``errors``, ``frame`` <- ``sources``, ``camera``, ``stereo``;
* ``sources``, ``stereo`` <- ``record`` <- ``opening`` (with ``sources``, ``camera``);
* ``stereo`` <- ``pipeline``;
* ``candidates`` <- ``saturated`` <- ``stations``, ``appearance_model`` (with ``detect``)
  <- ``appearance``.

Of the rest of the project only ``movemaster.tomlconf`` (the settings loader, in
``config``) is imported; nothing here imports ``kb`` or ``sim_twin``.
"""

from .appearance import (AmbiguousObjectError, Hint, LearnedAppearance, LearningError, LearnReport, Look, MarkerNotFoundError,
                         ObjectCandidate, ObjectNotFoundError, learn_appearance, parse_hint)
from .appearance_model import LossWatch, TargetModel, detection_pixels, follow
from .camera import CameraInfo, OpenCVCamera, find_cameras
from .config import ChromaRange, HSVRange, SphereFitConfig, StereoConfig, TargetConfig, TrackerConfig, VisionConfig, load_config
from .contract import check_observer
from .detect import Detection, ImageView, detect
from .draw import draw_detections
from .errors import CameraError, CameraTimeout, EndOfStream, NotVisibleError, VisionError
from .frame import Frame, FrameSource
from .observation import Observation, Observer, TargetPoint
from .opening import open_source
from .pipeline import VisionObserver
from .record import SessionRecorder, is_session, load_session, record, session_sources
from .sources import ImageFolderSource, ReplaySource, SyntheticSource, VideoFileSource
from .stereo import StereoGrabber, StereoPair
from .track import Tracker

__all__ = [
    "AmbiguousObjectError", "CameraError", "CameraInfo", "CameraTimeout", "ChromaRange", "Detection", "EndOfStream", "Frame",
    "FrameSource", "HSVRange", "Hint", "ImageFolderSource", "ImageView", "LearnReport", "LearnedAppearance", "LearningError",
    "Look", "LossWatch", "MarkerNotFoundError", "NotVisibleError", "ObjectCandidate", "ObjectNotFoundError", "Observation", "Observer",
    "OpenCVCamera", "ReplaySource", "SessionRecorder", "SphereFitConfig", "StereoConfig", "StereoGrabber", "StereoPair",
    "SyntheticSource", "TargetConfig", "TargetModel", "TargetPoint", "Tracker", "TrackerConfig", "VideoFileSource",
    "VisionConfig", "VisionError", "VisionObserver", "check_observer", "detect", "detection_pixels", "draw_detections",
    "find_cameras", "follow", "is_session", "learn_appearance", "load_config", "load_session", "open_source", "parse_hint",
    "record", "session_sources",
]
