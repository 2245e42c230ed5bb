"""Stereo vision for the RV-M2: frame sources, the two frame grabbers, colour-blob
detection and tracking of the gripper marker and the object, and the observer that
turns two frame streams into :class:`Observation` objects for the controller.

Modules: ``config`` (colour ranges, blob checks, tracker and stereo settings; TOML),
``detect`` (one target in one image), ``track`` (window tracking with full-frame
fallback), ``sources`` (cameras, video files, image folders, replays, synthetic),
``stereo`` (the two frame grabbers, pairing by timestamp), ``record`` (sessions to
files and back), ``pipeline`` (:class:`VisionObserver`), ``synthetic`` (test images with
known ground truth). Import arrows: ``detect`` <- ``track`` <- ``pipeline``;
``sources`` <- ``stereo`` <- ``record``, ``pipeline``. Nothing here imports ``kb`` or
``sim_twin``.
"""

from .config import HSVRange, StereoConfig, TargetConfig, TrackerConfig, VisionConfig, load_config
from .detect import Detection, ImageView, detect, draw_detections
from .errors import CameraError, CameraTimeout, NotVisibleError, VisionError
from .observation import Observation, Observer, TargetPoint
from .pipeline import VisionObserver
from .record import SessionRecorder, is_session, load_session, record, session_sources
from .source import Frame, FrameSource
from .sources import (
    CameraInfo,
    EndOfStream,
    ImageFolderSource,
    OpenCVCamera,
    ReplaySource,
    SyntheticSource,
    VideoFileSource,
    find_cameras,
    open_source,
)
from .stereo import StereoGrabber, StereoPair
from .track import Tracker

__all__ = [
    "CameraError", "CameraInfo", "CameraTimeout", "Detection", "EndOfStream", "Frame", "FrameSource", "HSVRange",
    "ImageFolderSource", "ImageView", "NotVisibleError", "Observation", "Observer", "OpenCVCamera", "ReplaySource",
    "SessionRecorder", "StereoConfig", "StereoGrabber", "StereoPair", "SyntheticSource", "TargetConfig", "TargetPoint",
    "Tracker", "TrackerConfig", "VideoFileSource", "VisionConfig", "VisionError", "VisionObserver", "detect",
    "draw_detections", "find_cameras", "is_session", "load_config", "load_session", "open_source", "record",
    "session_sources",
]
