"""Per-camera white balance of the twin: ``[[cameras]] white_balance`` gains on the red,
green and blue signal, the ``cameraN.white_balance_r/g/b`` events and the held-out
colour-cast scene."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sim_twin.twin import Twin, effects, load_scene
from sim_twin.twin.events import Event
from sim_twin.twin.placement import hover_height_mm, vertical_ik
from sim_twin.twin.scene import DEFAULT_SCENE_PATH, Scene

from test_twin_scene import _assert_refused

SCENES = DEFAULT_SCENE_PATH.parent
COLOUR_CAST = SCENES / "heldout-colour-cast.toml"
#: BGR channel indices (the twin's frames are OpenCV BGR).
BLUE, GREEN, RED = 0, 1, 2
#: A 10 % red cast.
RED_GAIN = 1.1
#: Channels this far below 255 stay unclipped after the gain (grey levels).
UNCLIPPED_MAX = 255 / RED_GAIN - 1
#: A pixel may differ from red * gain by its rounding to a whole grey level (ties may go
#: either way: OpenCV multiplies in single precision).
ROUNDING = 0.5 + 1e-4


def _with_white_balance(gains: tuple[float, float, float], scene: Scene | None = None) -> Scene:
    """The default scene (or ``scene``) with both cameras at these gains."""
    scene = scene if scene is not None else load_scene()
    cams = tuple(dataclasses.replace(c, white_balance=gains) for c in scene.cameras)
    return dataclasses.replace(scene, cameras=cams)


def _hover(twin: Twin) -> None:
    x, y, _ = twin.object_position_mm()
    twin.set_joints(vertical_ik(twin.model, x, y, hover_height_mm(twin.scene)))


def _frames(scene: Scene, seed: int = 3) -> list[np.ndarray]:
    """Both cameras' frames (noise off) with the arm hovering over the object."""
    with Twin(scene=scene, seed=seed) as t:
        _hover(t)
        return [t.render(i, noise=False) for i in range(2)]


def test_effect_scales_the_red_channel_of_a_bgr_image_only() -> None:
    img = np.random.default_rng(0).integers(0, 256, (6, 7, 3), dtype=np.uint8)
    out = effects.white_balance(img, (RED_GAIN, 1.0, 1.0))
    assert np.array_equal(out[..., BLUE], img[..., BLUE]) and np.array_equal(out[..., GREEN], img[..., GREEN])
    expected = np.clip(np.rint(img[..., RED] * RED_GAIN), 0, 255)
    assert np.array_equal(out[..., RED], expected)
    assert out[..., RED].max() == 255 and img.dtype == out.dtype  # clipped as a sensor saturates
    with pytest.raises(ValueError, match="gains_rgb"):
        effects.white_balance(img, (1.0, -0.1, 1.0))


def test_red_gain_raises_the_rendered_red_channel_by_its_factor_and_leaves_green_and_blue() -> None:
    plain = _frames(load_scene())
    cast = _frames(_with_white_balance((RED_GAIN, 1.0, 1.0)))
    for a, b in zip(plain, cast):
        assert np.array_equal(a[..., GREEN], b[..., GREEN]) and np.array_equal(a[..., BLUE], b[..., BLUE])
        r0, r1 = a[..., RED].astype(float), b[..., RED].astype(float)
        where = (r0 > 0) & (r0 <= UNCLIPPED_MAX)
        assert where.mean() > 0.9  # the table and most of the scene
        assert r1[where].sum() / r0[where].sum() == pytest.approx(RED_GAIN, abs=0.002)
        assert np.all(np.abs(r1[where] - r0[where] * RED_GAIN) <= ROUNDING)


def test_unit_gains_give_bit_identical_frames_and_skip_the_step() -> None:
    plain = _frames(load_scene())
    unit = _frames(_with_white_balance((1.0, 1.0, 1.0)))
    assert all(np.array_equal(a, b) for a, b in zip(plain, unit))
    with Twin(seed=3) as t:
        assert not any(c.white_balanced for c in t.rig.cameras)


def test_white_balance_event_changes_the_gain_at_its_trial() -> None:
    ev = Event.parse("camera1.white_balance_r*1.1@100")
    assert (ev.target, ev.field, ev.op, ev.value, ev.trial) == ("camera1", "white_balance_r", "*", 1.1, 100)
    scene = dataclasses.replace(load_scene(), events=(ev, Event.parse("camera2.white_balance_b+0.05@100")))
    with Twin(scene=scene, seed=3) as t:
        _hover(t)
        before = t.render(0, noise=False)
        assert t.apply_events_for_trial(99) == []
        assert t.scene.cameras[0].white_balance == (1.0, 1.0, 1.0)
        assert len(t.apply_events_for_trial(100)) == 2
        assert t.scene.cameras[0].white_balance == pytest.approx((1.1, 1.0, 1.0))
        assert t.scene.cameras[1].white_balance == pytest.approx((1.0, 1.0, 1.05))
        after = t.render(0, noise=False)
    assert np.array_equal(after, effects.white_balance(before, (1.1, 1.0, 1.0)))


def test_white_balance_event_leaving_the_range_is_refused() -> None:
    with Twin(seed=3) as t:
        with pytest.raises(ValueError, match="white_balance"):
            t.apply_event("camera1.white_balance_g*3")
    with pytest.raises(ValueError, match="camera field"):
        Event.parse("camera1.white_balance_x*1.1@3")


@pytest.mark.parametrize(
    "value, words",
    [
        ("[1.1, 1.0]", ["[cameras #1] white_balance", "3 values"]),
        ("[1.1, 1.0, 2.5]", ["[cameras #1] white_balance[2]", "<= 2", "2.5"]),
        ("[0.2, 1.0, 1.0]", ["[cameras #1] white_balance[0]", ">= 0.5", "0.2"]),
        ('["red", 1.0, 1.0]', ["[cameras #1] white_balance[0]", "a number"]),
    ],
)
def test_bad_white_balance_is_refused_naming_the_key(tmp_path: Path, value: str, words: list[str]) -> None:
    text = (SCENES / "default.toml").read_text(encoding="utf-8")
    old = "pixel_noise = 2.0\n"
    assert old in text
    path = tmp_path / "scene.toml"
    path.write_text(text.replace(old, f"{old}white_balance = {value}\n", 1), encoding="utf-8")
    _assert_refused(str(path), words, load_scene, path)


def test_colour_cast_scene_is_heldout_colours_with_the_two_casts() -> None:
    cast, colours = load_scene(COLOUR_CAST), load_scene(SCENES / "heldout-colours.toml")
    assert [c.white_balance for c in cast.cameras] == [(1.10, 1.0, 0.95), (0.95, 1.0, 1.08)]
    unbalanced = tuple(dataclasses.replace(c, white_balance=(1.0, 1.0, 1.0)) for c in cast.cameras)
    assert dataclasses.replace(cast, cameras=unbalanced, origin=colours.origin) == colours
