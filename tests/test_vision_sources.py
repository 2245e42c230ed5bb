"""Frame sources: video file, image folder, replay, synthetic, OpenCV camera, discovery."""

from __future__ import annotations

import math
import os
import time

import cv2
import numpy as np
import pytest

from vision import synthetic as S
from vision.config import VisionConfig
from vision.detect import detect
from vision.camera import OpenCVCamera, find_cameras
from vision.errors import CameraError, CameraTimeout, EndOfStream
from vision.opening import open_source
from vision.sources import ImageFolderSource, ReplaySource, SyntheticSource, VideoFileSource

CFG = VisionConfig()
FPS = 25.0


def _scene(k: int) -> tuple[np.ndarray, dict]:
    return S.scene(gripper=(150.0 + 10.3 * k, 200.0 + 3.7 * k, 8.0), obj=(330.0, 300.0, 14.0, 24.0), noise=2.0, seed=k)


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> tuple[str, list[dict]]:
    """A 12-frame MJPG .avi written with cv2.VideoWriter (and the truth of each frame).

    OpenCV's own MJPEG writer honours the quality setting; through FFmpeg, MJPG ignores
    it and compresses so hard (~15 kB per 512x512 frame) that the marker outline frays.
    """
    path = str(tmp_path_factory.mktemp("video") / "run.avi")
    writer = cv2.VideoWriter(path, cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*"MJPG"), FPS, (512, 512))
    assert writer.isOpened(), "MJPG/avi writer not available"
    assert writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
    truths = []
    for k in range(12):
        img, truth = _scene(k)
        writer.write(img)
        truths.append(truth)
    writer.release()
    return path, truths


def test_video_file_frames_timestamps_and_end(video) -> None:
    path, truths = video
    with VideoFileSource(path) as src:
        assert src.on_demand
        frames = [src.read() for _ in range(12)]
        with pytest.raises(EndOfStream) as info:
            src.read()
    assert isinstance(info.value, CameraTimeout) and info.value.source == "run.avi"
    assert [f.index for f in frames] == list(range(12))
    assert [f.timestamp for f in frames] == pytest.approx([k / FPS for k in range(12)])
    # JPEG halves the chroma resolution: the colour mask comes in 2x2 blocks. The marker's
    # outline fit measures it all the same (it once needed a lower min_fill).
    gripper = CFG.gripper
    for f, truth in zip(frames, truths):
        assert f.image.shape == (512, 512, 3) and f.source == "run.avi"
        d = detect(f.image, gripper)
        assert d.valid and math.dist(d.uv, truth["gripper"].centroid) < 0.5, d.reason  # lossy MJPG


def test_video_file_loop_keeps_timestamps_increasing(video) -> None:
    path, _ = video
    src = VideoFileSource(path, loop=True, fps=10.0)
    stamps = [src.read().timestamp for _ in range(30)]
    src.close()
    assert stamps == pytest.approx([k / 10.0 for k in range(30)])


def test_missing_video_file_is_a_camera_error(tmp_path) -> None:
    with pytest.raises(CameraError, match="does not exist"):
        VideoFileSource(tmp_path / "nope.avi").open()


def test_image_folder_natural_order_and_fps(tmp_path) -> None:
    for k in (10, 2, 1):
        cv2.imwrite(str(tmp_path / f"frame{k}.png"), _scene(k)[0])
    (tmp_path / "notes.txt").write_text("not an image")
    src = ImageFolderSource(tmp_path, fps=20.0)
    frames = [src.read() for _ in range(3)]
    with pytest.raises(EndOfStream):
        src.read()
    assert [e[1].name for e in src.entries] == ["frame1.png", "frame2.png", "frame10.png"]
    assert [f.timestamp for f in frames] == pytest.approx([0.0, 0.05, 0.10])
    assert np.array_equal(frames[2].image, cv2.imread(str(tmp_path / "frame10.png")))
    assert [f.timestamp for f in (ImageFolderSource(tmp_path).read(),)] == [0.0]


def test_image_folder_errors(tmp_path) -> None:
    with pytest.raises(CameraError, match="does not exist"):
        ImageFolderSource(tmp_path / "missing")
    with pytest.raises(CameraError, match="no images"):
        ImageFolderSource(tmp_path)


def test_replay_at_original_timing_waits_and_times_out(tmp_path) -> None:
    paths = []
    for k in range(3):
        p = tmp_path / f"{k}.png"
        cv2.imwrite(str(p), _scene(k)[0])
        paths.append(p)
    src = ReplaySource([(5.0, paths[0]), (5.08, paths[1]), (5.6, paths[2])], name="rec", realtime=True)
    t0 = time.monotonic()
    assert src.read().timestamp == 5.0
    assert src.read().timestamp == 5.08
    assert time.monotonic() - t0 >= 0.07  # held back until due
    with pytest.raises(CameraTimeout, match="rec") as info:
        src.read(timeout=0.05)  # the third is due ~0.5 s later
    assert info.value.source == "rec" and not isinstance(info.value, EndOfStream)
    assert src.read(timeout=2.0).timestamp == 5.6  # and is still delivered, not skipped
    fast = ReplaySource([(0.0, paths[0]), (10.0, paths[1])])
    assert [fast.read().timestamp for _ in range(2)] == [0.0, 10.0]  # no pacing by default


def test_replay_rejects_backward_timestamps(tmp_path) -> None:
    with pytest.raises(ValueError, match="backwards"):
        ReplaySource([(1.0, tmp_path / "a.png"), (0.5, tmp_path / "b.png")])


def test_a_source_that_stops_delivering_raises_camera_timeout_naming_it() -> None:
    src = SyntheticSource(lambda i: _scene(0)[0], stall_after=3, name="left")
    for _ in range(3):
        src.read()
    t0 = time.monotonic()
    with pytest.raises(CameraTimeout, match="left") as info:
        src.read(timeout=0.1)
    assert info.value.source == "left" and time.monotonic() - t0 < 2.0


def test_synthetic_source_never_repeats_a_frame() -> None:
    src = SyntheticSource(lambda i: np.full((8, 8, 3), i, np.uint8), fps=50.0, realtime=True)
    frames = [src.read(timeout=1.0) for _ in range(5)]
    assert [f.index for f in frames] == list(range(5))
    assert [int(f.image[0, 0, 0]) for f in frames] == list(range(5))
    slow = SyntheticSource(lambda i: np.zeros((8, 8, 3), np.uint8), fps=1.0, realtime=True)
    slow.read()
    with pytest.raises(CameraTimeout):
        slow.read(timeout=0.05)  # the next frame is a second away: no old one instead


def test_opencv_camera_that_cannot_open_raises_a_clear_camera_error() -> None:
    cam = OpenCVCamera(57)
    with pytest.raises(CameraError, match="cannot open camera 57") as info:
        cam.open()
    assert "rvm2 cameras" in str(info.value)
    with pytest.raises(CameraError, match="URL"):
        OpenCVCamera("rtsp://127.0.0.1:9/none").open()


def test_opencv_camera_reads_fresh_frames_and_times_out_when_the_stream_ends(video) -> None:
    """VideoCapture also opens files: the reader thread, freshness and timeout all run."""
    path, _ = video
    cam = OpenCVCamera(path, name="filecam")
    assert not cam.on_demand
    with cam:
        first = cam.read(timeout=2.0)
        second = cam.read(timeout=2.0)
        assert second.index > first.index and second.timestamp >= first.timestamp
        assert cam.resolution == (512, 512)
        deadline = time.monotonic() + 5.0
        with pytest.raises(CameraTimeout, match="filecam"):
            while time.monotonic() < deadline:  # the file runs out: then no fresh frame comes
                cam.read(timeout=0.2)


def test_find_cameras_returns_a_clean_list() -> None:
    cams = find_cameras()
    assert isinstance(cams, list)
    if not any(os.path.exists(f"/dev/video{i}") for i in range(10)):
        assert cams == []


def test_open_source_understands_specs(tmp_path, video) -> None:
    path, _ = video
    assert isinstance(open_source("3"), OpenCVCamera) and open_source("3").device == 3
    assert isinstance(open_source("/dev/video7"), OpenCVCamera)
    assert isinstance(open_source(path), VideoFileSource)
    cv2.imwrite(str(tmp_path / "a.png"), _scene(0)[0])
    assert isinstance(open_source(str(tmp_path)), ImageFolderSource)
    assert isinstance(open_source(str(tmp_path / "a.png")), ReplaySource)
    with pytest.raises(CameraError, match="no such source"):
        open_source(str(tmp_path / "nothing-here"))


# ---------------------------------------------------------------- the command line
def test_cli_view_record_tune_cameras_config(tmp_path, capsys) -> None:
    from tools.cli import main

    for cam, shift in (("A", 0.0), ("B", -40.0)):
        (tmp_path / cam).mkdir()
        for k in range(3):
            img, _ = S.scene(gripper=(150.0 + shift + 8 * k, 200.0, 8.0), obj=(330.0 + shift, 300.0, 14.0, 24.0), noise=2.0, seed=k)
            cv2.imwrite(str(tmp_path / cam / f"{k}.png"), img)
    assert main(["vision", "view", "--camera", str(tmp_path / "A"), "--camera", str(tmp_path / "B"), "--out", str(tmp_path / "v"), "--count", "2"]) == 0
    out = capsys.readouterr().out
    assert "cam1 gripper: ok" in out and "cam2 object: ok" in out
    assert sorted(p.name for p in (tmp_path / "v").iterdir()) == ["view-0000-cam1.png", "view-0000-cam2.png", "view-0001-cam1.png", "view-0001-cam2.png"]

    assert main(["vision", "record", "--source", str(tmp_path / "A"), "--source", str(tmp_path / "B"), "--out", str(tmp_path / "s"), "--count", "3"]) == 0
    assert main(["vision", "view", "--source", str(tmp_path / "s"), "--out", str(tmp_path / "v2")]) == 0  # one session: both cameras
    assert (tmp_path / "v2" / "view-0000-cam2.png").is_file()

    preview = tmp_path / "tune.png"
    assert main(["vision", "tune", str(tmp_path / "A" / "0.png"), "--point", "150,200", "--out", str(preview)]) == 0
    out = capsys.readouterr().out
    hue = [int(x) for x in out.split("hue = [")[1].split("]")[0].split(",")]
    assert hue[0] <= 64 <= hue[1] and preview.is_file()  # the marker's hue (~64) inside
    assert cv2.imread(str(preview)).shape == (512, 3 * 512, 3)
    assert main(["vision", "tune", str(tmp_path / "A" / "0.png"), "--target", "object", "--out", str(tmp_path / "t2.png")]) == 0
    assert "[object]" in capsys.readouterr().out

    assert main(["cameras"]) == 0
    assert main(["vision", "config"]) == 0
    assert "[gripper]" in capsys.readouterr().out
    assert main(["vision", "view", "--source", "57", "--source", "58", "--out", str(tmp_path / "x")]) == 3
    assert "cannot open camera 57" in capsys.readouterr().err
