"""Benchmark of the vision pipeline (run: ``python -m tools.bench.vision``).

Prints, with the issue's targets:

* full-frame detection of both markers per 512x512 image (target < 2 ms),
* tracked-window detection of both markers per image (target < 0.5 ms), both also as
  the CPU time of one thread (what a busy machine does not inflate),
* stereo pairs per second from two file sources (target >= 100), synchronous and
  threaded, from MJPG videos and from PNG image folders, and with detection included.

Images are synthetic scenes (shaded sphere, cylinder, noise) so the run needs no data.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from vision import synthetic as S
from vision.config import VisionConfig
from vision.detect import ImageView, detect
from vision.pipeline import VisionObserver
from vision.sources import ImageFolderSource, VideoFileSource
from vision.stereo import StereoGrabber
from vision.track import Tracker

TARGET_FULL_MS = 2.0
TARGET_WINDOW_MS = 0.5
TARGET_PAIRS_PER_S = 100.0


def _scenes(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        g = (120.0 + 2.5 * k + rng.random(), 200.0 + 1.5 * k + rng.random(), 7.0 + 0.01 * k)
        o = (330.0 + rng.random(), 300.0 + rng.random(), 14.0, 24.0)
        out.append(S.scene(gripper=g, obj=o, noise=2.0, seed=seed + k)[0])
    return out


def _per_call_ms(fn, items, repeat: int, before=None, clock=time.perf_counter) -> float:
    """Median over ``repeat`` passes of the mean time per item (ms) on ``clock``."""
    times = []
    for _ in range(repeat):
        if before is not None:
            before()
        t0 = clock()
        for it in items:
            fn(it)
        times.append((clock() - t0) / len(items) * 1e3)
    return statistics.median(times)


def bench_detection(images: list[np.ndarray], cfg: VisionConfig, repeat: int, clock=time.perf_counter) -> tuple[float, float]:
    def full(img: np.ndarray) -> None:
        view = ImageView(img)
        detect(view, cfg.gripper)
        detect(view, cfg.object)

    full_ms = _per_call_ms(full, images, repeat, clock=clock)
    trackers = [Tracker(cfg.gripper, cfg.tracker), Tracker(cfg.object, cfg.tracker)]

    def prime() -> None:  # each pass starts tracked: the full-frame first search is not timed
        for t in trackers:
            t.reset()
            t.update(images[0])

    def tracked(img: np.ndarray) -> None:
        view = ImageView(img)
        for t in trackers:
            d = t.update(view)
            if d.search != "window" or not d.valid:
                raise RuntimeError(f"benchmark scene lost its track: {d.summary()}")

    window_ms = _per_call_ms(tracked, images, repeat, before=prime, clock=clock)
    return full_ms, window_ms


def _write_files(tmp: Path, images: list[np.ndarray]) -> tuple[list[Path], list[Path]]:
    videos, folders = [], []
    for cam in ("left", "right"):
        path = tmp / f"{cam}.avi"
        w = cv2.VideoWriter(str(path), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (512, 512))
        w.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
        folder = tmp / cam
        folder.mkdir()
        for k, img in enumerate(images):
            w.write(img)
            cv2.imwrite(str(folder / f"{k:05d}.png"), img)
        w.release()
        videos.append(path)
        folders.append(folder)
    return videos, folders


def _pairs_per_s(make, *, threaded: bool, observe: bool = False) -> tuple[float, int]:
    a, b = make()
    grabber = StereoGrabber(a, b, threaded=threaded, lossless=threaded)
    n = 0
    t0 = time.perf_counter()
    if observe:
        with VisionObserver(grabber, fresh=False) as obs:
            try:
                while True:
                    obs.observe()
                    n += 1
            except Exception as exc:  # noqa: BLE001 - EndOfStream ends the run
                if type(exc).__name__ != "EndOfStream":
                    raise
    else:
        with grabber:
            for _ in grabber:
                n += 1
    return n / (time.perf_counter() - t0), n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=40, help="synthetic images for the detection timings")
    ap.add_argument("--repeat", type=int, default=7, help="passes (the median is reported)")
    ap.add_argument("--frames", type=int, default=150, help="frames per file source")
    ap.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's choice)")
    args = ap.parse_args(argv)
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    cfg = VisionConfig()
    images = _scenes(args.images)
    full_ms, window_ms = bench_detection(images, cfg, args.repeat)

    def verdict(ok: bool) -> str:
        return "ok" if ok else "MISSED"

    # Wall-clock figures include waiting for a core when the machine is busy; the CPU
    # time this process spent (single-threaded OpenCV) does not.
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    cpu_full, cpu_window = bench_detection(images, cfg, args.repeat, clock=time.process_time)
    cv2.setNumThreads(threads)
    print(f"OpenCV {cv2.__version__}, {threads} threads; 512x512 synthetic scenes, both markers")
    print(f"full-frame detection, both markers:      {full_ms:7.3f} ms/image   (target < {TARGET_FULL_MS} ms: {verdict(full_ms < TARGET_FULL_MS)}; "
          f"CPU time, one thread: {cpu_full:.3f} ms)")
    print(f"tracked-window detection, both markers:  {window_ms:7.3f} ms/image   (target < {TARGET_WINDOW_MS} ms: {verdict(window_ms < TARGET_WINDOW_MS)}; "
          f"CPU time, one thread: {cpu_window:.3f} ms)")
    if os.getloadavg()[0] > (os.cpu_count() or 1):
        print(f"note: load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: wall-clock figures are inflated; see the CPU times")

    with tempfile.TemporaryDirectory() as tmpdir:
        frames = _scenes(args.frames, seed=1000)
        videos, folders = _write_files(Path(tmpdir), frames)
        runs = [
            ("MJPG videos, synchronous", lambda: (VideoFileSource(videos[0]), VideoFileSource(videos[1])), False, False),
            ("MJPG videos, threaded", lambda: (VideoFileSource(videos[0]), VideoFileSource(videos[1])), True, False),
            ("PNG folders, synchronous", lambda: (ImageFolderSource(folders[0], fps=30), ImageFolderSource(folders[1], fps=30)), False, False),
            ("PNG folders, threaded", lambda: (ImageFolderSource(folders[0], fps=30), ImageFolderSource(folders[1], fps=30)), True, False),
            ("MJPG videos + detection, synchronous", lambda: (VideoFileSource(videos[0]), VideoFileSource(videos[1])), False, True),
            ("MJPG videos + detection, threaded", lambda: (VideoFileSource(videos[0]), VideoFileSource(videos[1])), True, True),
        ]
        for label, make, threaded, observe in runs:
            rate, n = _pairs_per_s(make, threaded=threaded, observe=observe)
            tag = f"(target >= {TARGET_PAIRS_PER_S:.0f}: {verdict(rate >= TARGET_PAIRS_PER_S)})"
            print(f"stereo pairs/s, {label + ':':40s}{rate:7.0f}   over {n} pairs {tag}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
