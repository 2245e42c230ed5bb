"""Recording a stereo session to files and replaying it as two sources.

A session is a directory::

    session.json      format, version, camera names, image format, pair count, image size
    timestamps.csv    pair,t1,t2,index1,index2,file1,file2   (one line per stereo pair)
    cam1/000000.png   the first camera's images
    cam2/000000.png   the second camera's

The CSV is written and flushed pair by pair, so an interrupted recording can still be
replayed; ``session.json`` is rewritten on close. :func:`session_sources` gives two
:class:`~vision.sources.ReplaySource` objects with the recorded timestamps, optionally
paced at the original timing.

:func:`write_video` writes frames as an MP4 that browsers and notebooks play: H.264
(else AV1) through PyAV, the ``export`` extra; without PyAV, OpenCV's ``mp4v`` (MPEG-4
Part 2, which most browsers do not play), with a warning.

Imports ``errors``, ``frame``, ``sources`` and ``stereo``; :mod:`vision.opening` imports
it to open sessions named on the command line.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np

from .errors import CameraError, EndOfStream
from .frame import Frame
from .sources import ReplaySource
from .stereo import StereoGrabber, StereoPair

log = logging.getLogger(__name__)

SESSION_FORMAT = "rvm2-stereo-session"
SESSION_VERSION = 1
META_FILE = "session.json"
TIMES_FILE = "timestamps.csv"
CAMERA_DIRS = ("cam1", "cam2")
CSV_FIELDS = ("pair", "t1", "t2", "index1", "index2", "file1", "file2")
IMAGE_FORMATS = ("png", "jpg")
#: PyAV encoders tried in order, with the codec's short name: H.264 plays in every
#: browser and notebook; AV1 in current ones. ``yuv420p`` is the pixel format they all decode.
VIDEO_ENCODERS = (("libx264", "h264"), ("libsvtav1", "av1"))
VIDEO_PIXEL_FORMAT = "yuv420p"
#: x264's constant-quality setting: 23 is its own default, visually clean for these scenes.
H264_CRF = "23"
#: x264's speed preset: "veryfast" encoded a 34-frame 1024x512 grasp in 0.25 s here,
#: "medium" (x264's default) in 1.06 s; the file came out smaller too (75 kB, 136 kB).
H264_PRESET = "veryfast"
#: OpenCV's fallback when PyAV is missing: MPEG-4 Part 2 (plays in VLC, not in browsers).
FALLBACK_FOURCC = "mp4v"


class SessionRecorder:
    """Writes stereo pairs into a session directory."""

    def __init__(self, directory: str | Path, *, names: tuple[str, str] = ("camera 1", "camera 2"), image_format: str = "png",
                 overwrite: bool = False, jpeg_quality: int = 95) -> None:
        if image_format not in IMAGE_FORMATS:
            raise ValueError(f"image_format must be one of {IMAGE_FORMATS}")
        self.directory = Path(directory)
        if (self.directory / META_FILE).exists() and not overwrite:
            raise FileExistsError(f"{self.directory} already holds a recorded session (pass overwrite=True)")
        for sub in CAMERA_DIRS:
            (self.directory / sub).mkdir(parents=True, exist_ok=True)
        self.names = tuple(names)
        self.image_format = image_format
        self._params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if image_format == "jpg" else []
        self._fh = open(self.directory / TIMES_FILE, "w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(CSV_FIELDS)
        self.count = 0
        self.image_size: tuple[int, int] | None = None
        self._created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        self._write_meta()

    def add(self, pair: StereoPair | tuple[Frame, Frame]) -> int:
        """Write one pair; returns its number."""
        frames = pair.frames if isinstance(pair, StereoPair) else tuple(pair)
        files = []
        for sub, frame in zip(CAMERA_DIRS, frames):
            rel = f"{sub}/{self.count:06d}.{self.image_format}"
            if not cv2.imwrite(str(self.directory / rel), frame.image, self._params):
                raise CameraError(f"cannot write {self.directory / rel}")
            files.append(rel)
        if self.image_size is None:
            self.image_size = (frames[0].image.shape[1], frames[0].image.shape[0])
        self._csv.writerow((self.count, repr(frames[0].timestamp), repr(frames[1].timestamp), frames[0].index, frames[1].index, *files))
        self._fh.flush()
        self.count += 1
        return self.count - 1

    def _write_meta(self) -> None:
        meta = {"format": SESSION_FORMAT, "version": SESSION_VERSION, "cameras": list(self.names), "image_format": self.image_format,
                "pairs": self.count, "image_size": list(self.image_size) if self.image_size else None, "created": self._created}
        (self.directory / META_FILE).write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")

    def close(self) -> None:
        """Finish the files. Idempotent."""
        if not self._fh.closed:
            self._fh.close()
            self._write_meta()
            log.info("recorded %d pairs to %s", self.count, self.directory)

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def record(grabber: StereoGrabber, directory: str | Path, *, count: int | None = None, duration: float | None = None,
           timeout: float | None = None, image_format: str = "png", overwrite: bool = False) -> int:
    """Record pairs from ``grabber`` until ``count`` pairs, ``duration`` seconds, or the end
    of a finite source; returns the number of pairs written."""
    if count is None and duration is None:
        raise ValueError("give count or duration (or both)")
    end = time.monotonic() + duration if duration is not None else None
    with SessionRecorder(directory, names=grabber.names, image_format=image_format, overwrite=overwrite) as rec:
        grabber.start()
        while (count is None or rec.count < count) and (end is None or time.monotonic() < end):
            try:
                rec.add(grabber.grab(timeout))
            except EndOfStream:
                break
        return rec.count


def write_video(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> str:
    """Write BGR ``frames`` (all one size) as the MP4 file ``path``; the codec used
    (``h264``, ``av1`` or ``mp4v``), also named in the log line. :class:`CameraError` if
    no encoder can write it."""
    if not frames:
        raise ValueError("write_video needs at least one frame")
    target = Path(path)
    try:
        import av
    except ImportError:
        log.warning("PyAV is not installed (pip install -e '.[export]'): %s is written as mp4v, "
                    "which most browsers do not play", target)
        return _write_mp4v(target, frames, fps)
    for encoder, codec in VIDEO_ENCODERS:
        if encoder not in av.codecs_available:
            continue
        _write_pyav(av, target, frames, fps, encoder)
        log.info("wrote %s (%s, %d frames at %g fps)", target, codec, len(frames), fps)
        return codec
    log.warning("this PyAV has no H.264 or AV1 encoder: %s is written as mp4v", target)
    return _write_mp4v(target, frames, fps)


def _write_pyav(av: object, path: Path, frames: Sequence[np.ndarray], fps: float, encoder: str) -> None:
    h, w = frames[0].shape[:2]
    ew, eh = w + w % 2, h + h % 2  # 4:2:0 chroma needs even sides
    with av.open(str(path), "w", options={"movflags": "+faststart"}) as container:  # type: ignore[attr-defined]
        stream = container.add_stream(encoder, rate=Fraction(fps).limit_denominator(1000))
        stream.width, stream.height, stream.pix_fmt = ew, eh, VIDEO_PIXEL_FORMAT
        if encoder == "libx264":
            stream.options = {"crf": H264_CRF, "preset": H264_PRESET}
        for image in frames:
            if (ew, eh) != (w, h):
                image = cv2.copyMakeBorder(image, 0, eh - h, 0, ew - w, cv2.BORDER_REPLICATE)
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="bgr24")  # type: ignore[attr-defined]
            container.mux(stream.encode(frame))
        container.mux(stream.encode(None))


def _write_mp4v(path: Path, frames: Sequence[np.ndarray], fps: float) -> str:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*FALLBACK_FOURCC), fps, (w, h))
    if not writer.isOpened():
        raise CameraError(f"cannot write {path}: no MP4 encoder in this OpenCV and no PyAV")
    try:
        for f in frames:
            writer.write(f)
    finally:
        writer.release()
    log.info("wrote %s (%s, %d frames at %g fps)", path, FALLBACK_FOURCC, len(frames), fps)
    return FALLBACK_FOURCC


@dataclass(frozen=True)
class Session:
    """A recorded session as read back."""

    directory: Path
    names: tuple[str, str]
    image_format: str
    #: (t1, t2, path1, path2) per pair.
    entries: list[tuple[float, float, Path, Path]]
    image_size: tuple[int, int] | None = None

    def __len__(self) -> int:
        return len(self.entries)


def is_session(path: str | Path) -> bool:
    """True if ``path`` is a directory holding a recorded session."""
    p = Path(path)
    return (p / META_FILE).is_file() and (p / TIMES_FILE).is_file()


def load_session(directory: str | Path) -> Session:
    """Read a session's metadata and timestamps (the images stay on disk)."""
    d = Path(directory)
    if not is_session(d):
        raise CameraError(f"{d} is not a recorded session (no {META_FILE} and {TIMES_FILE})")
    meta = json.loads((d / META_FILE).read_text(encoding="utf-8"))
    if meta.get("format") != SESSION_FORMAT or int(meta.get("version", 0)) > SESSION_VERSION:
        raise CameraError(f"{d}: unsupported session format {meta.get('format')!r} version {meta.get('version')}")
    entries = []
    with open(d / TIMES_FILE, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            entries.append((float(row["t1"]), float(row["t2"]), d / row["file1"], d / row["file2"]))
    names = tuple(meta.get("cameras") or ("camera 1", "camera 2"))
    size = tuple(meta["image_size"]) if meta.get("image_size") else None
    return Session(d, names, meta.get("image_format", "png"), entries, size)  # type: ignore[arg-type]


def session_sources(directory: str | Path, *, realtime: bool = False, speed: float = 1.0) -> tuple[ReplaySource, ReplaySource]:
    """The two cameras of a recorded session as replay sources (recorded timestamps)."""
    s = load_session(directory)
    return tuple(  # type: ignore[return-value]
        ReplaySource([(e[c], e[2 + c]) for e in s.entries], name=s.names[c], realtime=realtime, speed=speed) for c in range(2)
    )
