"""Windowed rendering (issue 22): a window of a rendered frame equals the crop of the whole
frame, and the vision observes the same through windows as through whole frames.

* hundreds of random windows over random arm poses near the object, in the default and
  the realistic scene (distortion, exposure, defocus, JPEG, textured table, the
  renderer's shadows, the painted table's shadow), without the random effects: within 1
  grey level on at least 99.9 % of the pixels (the issue's bar; measured: every pixel
  equal);
* with the random effects (pixel noise, exposure drift) the window and the whole image
  of one frame share their draws and agree as well;
* :class:`~vision.view.WindowedView` completes its frame for a search beyond the window;
* a vision observer over windowed twin sources reports what it reports over whole frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_twin.twin.placement import grasp_height_mm, place_object_random, vertical_ik
from sim_twin.twin.scene import DEFAULT_SCENE_PATH
from sim_twin.twin.world import World
from vision.frame import Frame
from vision.view import WindowedView, frame_view

REALISTIC = str(DEFAULT_SCENE_PATH.parent / "realistic.toml")
#: The issue's bar: within 1 grey level on at least this fraction of the pixels.
MIN_EQUAL_FRACTION = 0.999
POSES = 12
WINDOWS_PER_POSE = 10  # per camera: 2 x 12 x 10 = 240 windows per scene


def _random_pose(world: World, rng: np.random.Generator) -> None:
    """The object somewhere in its region, the gripper above it (as during a grasp)."""
    while True:
        ox, oy = place_object_random(world, rng)
        j = vertical_ik(world.model, ox + rng.uniform(-60, 60), oy + rng.uniform(-60, 60),
                        grasp_height_mm(world.scene) + rng.uniform(0.0, 150.0))
        if j is not None and world.model.within_limits(j):
            world.set_joints(j)
            return


def _random_window(rng: np.random.Generator, w: int, h: int) -> tuple[int, int, int, int]:
    side_w, side_h = int(rng.integers(16, 260)), int(rng.integers(16, 260))
    return int(rng.integers(-30, w - 8)), int(rng.integers(-30, h - 8)), side_w, side_h


def _crop(full: np.ndarray, rect: tuple[int, int, int, int]) -> np.ndarray:
    x, y, w, h = rect
    x0, y0 = max(x, 0), max(y, 0)
    return full[y0 : min(y + h, full.shape[0]), x0 : min(x + w, full.shape[1])]


def _equal_fraction(scene: str | None, poses: int) -> float:
    """The fraction of window pixels within 1 grey level of the whole frame's crop."""
    rng = np.random.default_rng(22)
    equal = total = 0
    with World(scene=scene, seed=5) as world:
        w, h = world.cameras[0].width, world.cameras[0].height
        for _ in range(poses):
            _random_pose(world, rng)
            for cam in (0, 1):
                full = world.render(cam, noise=False)
                for _ in range(WINDOWS_PER_POSE):
                    rect = _random_window(rng, w, h)
                    win = world.render(cam, noise=False, window=rect)
                    ref = _crop(full, rect)
                    assert win.shape == ref.shape
                    diff = np.abs(win.astype(np.int16) - ref.astype(np.int16)).max(axis=2)
                    equal += int((diff <= 1).sum())
                    total += diff.size
    assert total > 0
    return equal / total


@pytest.mark.slow
@pytest.mark.parametrize("scene", [None, REALISTIC], ids=["default", "realistic"])
def test_windows_equal_the_whole_frames_crop(scene: str | None) -> None:
    assert _equal_fraction(scene, POSES) >= MIN_EQUAL_FRACTION


def test_windows_of_a_pinhole_camera_with_shadows_equal_the_crop(tmp_path: Path) -> None:
    """Without distortion the shadow pass's extra region is cut off directly."""
    text = Path(REALISTIC).read_text(encoding="utf-8")
    lens = "distortion = [-0.06, 0.02, 0.0, 0.0, 0.0]"
    assert lens in text
    scene = tmp_path / "pinhole.toml"
    scene.write_text(text.replace(lens, "distortion = [0.0, 0.0, 0.0, 0.0, 0.0]"), encoding="utf-8")
    assert _equal_fraction(str(scene), 3) >= MIN_EQUAL_FRACTION


def test_a_windows_random_effects_are_its_frames() -> None:
    """With noise and exposure drift on, a window rendered with a frame's draws is the crop
    of the whole frame rendered with them; and the draws advance the generators once per
    frame, as whole frames do."""
    rng = np.random.default_rng(3)
    with World(scene=REALISTIC, seed=2) as world:
        _random_pose(world, rng)
        for _ in range(6):
            draws = world.frame_draws(0)
            assert draws.noise_row is not None and draws.gain is not None
            rect = _random_window(rng, 512, 512)
            win = world.render(0, window=rect, draws=draws)
            full = world.render(0, draws=draws)
            diff = np.abs(win.astype(np.int16) - _crop(full, rect).astype(np.int16)).max(axis=2)
            assert (diff <= 1).mean() >= MIN_EQUAL_FRACTION
    # One frame, one draw each: the sequence of frames is that of whole frames.
    with World(scene=REALISTIC, seed=2) as a, World(scene=REALISTIC, seed=2) as b:
        for _ in range(3):
            whole = a.render(1)
            draws = b.frame_draws(1)
            b.render(1, window=(100, 100, 80, 80), draws=draws)
            assert np.array_equal(whole, b.render(1, draws=draws))


def test_a_window_outside_the_image_is_refused() -> None:
    with World(seed=1) as world, pytest.raises(ValueError, match="outside"):
        world.render(0, window=(600, 10, 20, 20))


def test_windowed_view_completes_its_frame_for_a_search_beyond_the_window() -> None:
    full = np.zeros((40, 60, 3), np.uint8)
    full[5:9, 50:55] = (0, 0, 255)  # outside the window
    full[20:24, 20:24] = (0, 255, 0)  # inside
    calls = []

    def complete() -> np.ndarray:
        calls.append(1)
        return full

    frame = Frame(full[10:30, 10:40].copy(), 0.0, 1, "t", origin=(10, 10), full_size=(60, 40), complete=complete)
    assert frame.windowed and frame.size == (60, 40) and frame.window == (10, 10, 30, 20)
    view = frame_view(frame)
    assert isinstance(view, WindowedView) and view.size == (60, 40)
    assert np.array_equal(view.bgr[20:24, 20:24], full[20:24, 20:24])  # full-image coordinates
    view.hsv((12, 12, 20, 10))
    assert not calls and not view.whole
    hsv = view.hsv()
    assert calls == [1] and view.whole and hsv.shape == (40, 60, 3)
    assert np.array_equal(view.bgr, full)
    with pytest.raises(ValueError, match="cannot complete"):
        Frame(full[:10, :10], 0.0, 1, "t", full_size=(60, 40)).full_image()
    whole = Frame(full, 0.0, 1, "t")
    assert not whole.windowed and whole.full_image() is full and not isinstance(frame_view(whole), WindowedView)


@pytest.mark.slow
@pytest.mark.parametrize("scene", [None, REALISTIC], ids=["default", "realistic"])
def test_the_vision_observes_the_same_through_windows(scene: str | None) -> None:
    """Two twins alike, one observer asking for windows, one not: every observation along
    a descent onto the object (tracking, predictions) is the same, and windows were used."""
    from sim_twin.twin.observer import TwinCameraSource
    from vision.pipeline import VisionObserver

    results = []
    for windows in (False, True):
        pose_rng = np.random.default_rng(9)
        with World(scene=scene, seed=4) as world:
            sources = (TwinCameraSource(world, 0), TwinCameraSource(world, 1))
            with VisionObserver.from_sources(*sources, windows=windows) as obs:
                seen = []
                ox, oy = place_object_random(world, pose_rng)
                z0 = grasp_height_mm(world.scene)
                for k in range(8):
                    j = vertical_ik(world.model, ox + 40 - 5 * k, oy, z0 + 120 - 15 * k)
                    if j is not None:
                        world.set_joints(j)
                    o = obs.observe()
                    seen.append((o.gripper.uv, o.object.uv, o.gripper.reasons, o.object.reasons))
                results.append((seen, sum(s.frames for s in sources), world.rig.pixels_rendered))
    (full_seen, n_full, px_full), (win_seen, n_win, px_win) = results
    assert win_seen == full_seen
    assert n_win == n_full
    assert px_win < 0.6 * px_full, "the windowed observer rendered nearly whole frames"
