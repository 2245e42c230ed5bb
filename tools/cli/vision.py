"""``rvm2 cameras`` and ``rvm2 vision view|record|tune``: the vision part's commands.

* ``rvm2 cameras``: the cameras OpenCV can open, with resolutions.
* ``rvm2 vision view --camera A --camera B --out DIR``: both images with the detections
  drawn, written as PNG files (and shown, where a display exists). A camera is a camera
  index, a device path or URL, a video file, an image folder or a recorded session (one
  session gives both cameras).
* ``rvm2 vision record --camera A --camera B --out DIR --count N``: record a session.
* ``rvm2 vision config [--vision FILE]``: the effective configuration as TOML.
* ``rvm2 vision learn (--twin | PORT --camera A --camera B) --out-file FILE``: learn the
  marker's and the object's colours from small motions at the ready pose
  (``tools.vision_learning``) and write them as a vision configuration TOML.
* ``rvm2 vision tune IMAGE [--point U,V | --roi X,Y,W,H]``: suggest the colour thresholds
  (normalised chromaticity: survives light changes; the HSV range as a comment) and blob
  limits from a sample image of your own markers, and write a mask preview PNG.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from kb.atomicfile import write_atomic
from movemaster.outfiles import check_output
from tools.cli import options
from tools.cli.common import UsageError, add_camera_option, add_json_option, former_names, print_json
from tools.rundir import write_image
from tools.vision_learning import LEARNING_SPOT_MM
from vision.appearance import RULES, parse_hint
from vision.camera import find_cameras
from vision.config import HUE_MAX, SV_MAX, ChromaRange, HSVRange, TargetConfig, VisionConfig, load_config, to_toml
from vision.detect import detect
from vision.draw import draw_detections
from vision.errors import EndOfStream
from vision.lookalike import Appearance
from vision.opening import open_source
from vision.observation import MAX_IMAGE_SIDE_PX
from vision.pipeline import TARGETS, VisionObserver
from vision.record import is_session, record, session_sources
from vision.stereo import StereoGrabber
from vision.track import Tracker

#: Pixels below this saturation are background by the scene's convention (0.25).
SAT_FLOOR = 64
#: Margins added around the observed spread of a marker's pixels.
HUE_MARGIN, SAT_MARGIN, VAL_MARGIN = 6, 30, 35
#: Percentiles of the marker's pixels that bound the suggested range.
LOW_PCT, HIGH_PCT = 1.0, 99.0
#: Region growing from --point: hue distance and fraction of the seed's S and V kept.
GROW_HUE, GROW_SAT, GROW_VAL = 15, 0.5, 0.3
#: The suggested area limits are the sample's area divided and multiplied by this.
AREA_BAND = 10.0
#: The suggested chroma_spread covers the sample's pixels' sideways spread (99th
#: percentile) times this, and is at least the default's.
SPREAD_MARGIN = 1.5


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``cameras`` and ``vision`` to `rvm2`."""
    p = sub.add_parser("cameras", description="Probe camera indices 0..N-1 with OpenCV and list each camera that "
                                               "opens: its index, device path, resolution and backend. Reads only.")
    p.add_argument("--max-index", type=options.number(int, ge=1, le=options.MAX_CAMERA_INDEX), default=10, metavar="N",
                   help="probe indices 0..N-1 (default 10)")
    p.add_argument("--resolutions", action="store_true", help="also try common resolutions on each camera")
    add_json_option(p, "the cameras (index, path, resolution, backend, resolutions)")
    p.set_defaults(func=cmd_cameras)

    v = sub.add_parser("vision", description="The vision pipeline's tools: view the detections on live or recorded "
                                             "frames, record a stereo session, print the configuration, learn the "
                                             "targets' colours from arm motions, or tune them from a sample image.")
    vs = v.add_subparsers(dest="vision_command", metavar="ACTION")
    vs.required = True

    def add_sources(q: argparse.ArgumentParser) -> None:
        add_camera_option(q, "camera index, /dev/videoN, URL, video file, image folder, or recorded session "
                             "(required; give twice for two cameras)", former=("--source",))
        q.add_argument("--fps", type=options.number(float, gt=0, le=options.MAX_FPS), help="frame rate for image folders (timestamps)")
        q.add_argument("--width", type=options.number(int, ge=1, le=MAX_IMAGE_SIDE_PX, unit="pixels"), help="camera resolution to request: width")
        q.add_argument("--height", type=options.number(int, ge=1, le=MAX_IMAGE_SIDE_PX, unit="pixels"), help="camera resolution to request: height")
        q.add_argument("--timeout", type=options.wait_seconds, default=2.0, help="seconds to wait for a frame pair (default 2)")
        add_vision_file_option(q)

    q = vs.add_parser("view", help="write both images with the detections drawn",
                      description="Read frame pairs (or single frames) from the cameras, detect the gripper's marker "
                                  "and the object, and write each image with the detections drawn as a PNG in --out.")
    add_sources(q)
    q.add_argument("--out", type=Path, required=True, metavar="DIR", help="directory for the annotated PNGs")
    q.add_argument("--count", type=options.number(int, ge=1, le=options.MAX_COUNT), default=1, help="number of frame pairs (default 1)")
    q.add_argument("--show", action="store_true", help="also show the images (needs a display and a GUI OpenCV)")
    q.set_defaults(func=cmd_view)

    q = vs.add_parser("record", help="record a stereo session (images + timestamps)",
                      description="Record frame pairs from two cameras, paired by timestamp, as a session folder "
                                  "(images and timestamps) that every --camera option replays.")
    add_sources(q)
    q.add_argument("--out", type=Path, required=True, metavar="DIR", help="session directory")
    q.add_argument("--count", type=options.number(int, ge=1, le=options.MAX_COUNT), help="pairs to record")
    q.add_argument("--duration", type=options.number(float, gt=0, le=options.MAX_RECORD_S, unit="seconds"), help="seconds to record")
    q.add_argument("--format", choices=("png", "jpg"), default="png", help="image file format")
    q.add_argument("--fresh", action="store_true", help="replace a session already in --out instead of refusing")
    former_names(q, "--overwrite", dest="fresh", action="store_true")
    q.set_defaults(func=cmd_record)

    q = vs.add_parser("config", help="print the effective vision configuration as TOML",
                      description="Print the vision configuration in effect (the defaults, with --vision FILE merged "
                                  "over them) as TOML.")
    add_vision_file_option(q, "vision configuration TOML to merge over the defaults")
    q.set_defaults(func=cmd_config)

    q = vs.add_parser("learn", help="learn the marker's and the object's colours from small arm motions at the ready pose",
                      description="Home the arm, make a dozen small motions from the ready pose with a stereo look after "
                                  "each, learn what the gripper's marker and the object look like, and write it as a "
                                  "vision configuration TOML (rvm2 campaign --vision FILE, rvm2 grasp --vision FILE). Stand the "
                                  "object below the ready pose (on the twin it is put within "
                                  f"{LEARNING_SPOT_MM:g} mm of it): look-alikes farther away are not taken for it.")
    q.add_argument("port", nargs="?", help="serial port of a real arm (with two --camera); or --twin")
    q.add_argument("--twin", action="store_true", help="learn on the twin's rendered cameras instead")
    q.add_argument("--scene", help="with --twin: scene TOML file (default: the built-in scene)")
    q.add_argument("--seed", type=options.seed, default=1, help="with --twin: seed of the object's placement and image noise")
    q.add_argument("--model", help="robot model name or TOML file (default RV-M2)")
    add_camera_option(q, "with PORT: camera 1 then camera 2 (as rvm2 grasp opens them)")
    q.add_argument("--speed", type=options.speed_level, default=None, help="SP level of the motions (default: the campaign's on the twin, "
                                                           "the grasp's on a real arm)")
    q.add_argument("--object-hint", action="append", default=[], metavar="CAM:U,V",
                   help="a pixel on the object in camera 1 or 2 at the ready pose (one per camera at most)")
    q.add_argument("--rule", choices=RULES, default="nearest",
                   help="several object candidates and no hint: take the nearest the marker (default) or refuse")
    q.add_argument("--out-file", dest="out", type=Path, metavar="TOML", help="the vision configuration TOML to write (required)")
    former_names(q, "--out", dest="out", type=Path, metavar="TOML")
    q.add_argument("--yes", action="store_true", help="with PORT: do not ask before homing")
    q.set_defaults(func=cmd_learn)

    q = vs.add_parser("tune", help="suggest HSV ranges from a sample image of your markers",
                      description="Suggest a target's colour thresholds (normalised chromaticity, with the HSV range "
                                  "as a comment) and blob limits from a sample image of your own marker or object, "
                                  "print them as a vision configuration section, and write a mask preview PNG.")
    q.add_argument("image", type=Path, metavar="IMAGE", help="a sample image with the marker (or object) in view")
    where = q.add_mutually_exclusive_group()
    where.add_argument("--point", metavar="U,V", help="a pixel on the marker: grow the marker region from it")
    where.add_argument("--roi", metavar="X,Y,W,H", help="a rectangle around the marker (its saturated pixels are used)")
    q.add_argument("--target", default="gripper", help="config section for the suggestion (gripper, object; default gripper)")
    q.add_argument("--out-file", dest="out", type=Path, metavar="PNG",
                   help="mask preview PNG (default: IMAGE-mask.png in the current directory)")
    former_names(q, "--out", dest="out", type=Path, metavar="PNG")
    add_vision_file_option(q, "start from this vision configuration TOML")
    q.set_defaults(func=cmd_tune)


def add_vision_file_option(q: argparse.ArgumentParser, help: str = "vision configuration TOML (default: the built-in "
                                                                    "colours)") -> None:
    """``--vision FILE``, a vision configuration (``--config``, its former name, still works)."""
    q.add_argument("--vision", type=Path, metavar="FILE", help=help)
    former_names(q, "--config", dest="vision", type=Path)


# ------------------------------------------------------------------ learn
def cmd_learn(args: argparse.Namespace) -> int:
    """``rvm2 vision learn``: learn on the twin or a real arm, write the TOML, print the report."""
    from tools.vision_learning import learn_on_twin, learn_with

    hints = [parse_hint(h) for h in args.object_hint]
    hint = hints or None
    if args.twin == (args.port is not None):
        raise UsageError("give either --twin or a PORT (with two --camera)")
    if args.out is None:
        raise UsageError("give the file to write: --out-file TOML")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    check_output(args.out, "--out-file")  # before the arm moves and learning runs, not after
    if args.twin:
        if args.camera:
            raise ValueError("--camera is for a real arm's PORT; --twin renders its own cameras")
        from tools.campaign.run import DEFAULT_SPEED

        learned, cost = learn_on_twin(args.scene, args.seed, model=args.model, hint=hint, rule=args.rule,
                                      speed=DEFAULT_SPEED if args.speed is None else args.speed)
    else:
        from kb.controller import ready_joints
        from kb.session import GRASP_SPEED_LEVEL, check_speed
        from movemaster.clock import RealClock
        from movemaster.model import get_model
        from tools.arms import open_arm

        if len(args.camera) != 2:
            raise ValueError("give two cameras: --camera A --camera B")
        arm = open_arm(args.port, get_model(args.model))
        speed = check_speed(arm, GRASP_SPEED_LEVEL if args.speed is None else args.speed)
        sources = [open_source(spec, camera=i) for i, spec in enumerate(args.camera)]
        if not args.yes:
            print(f"The arm on {args.port} will home (NT) and then move on its own. Keep clear. Press Enter to go, Ctrl-D to stop.")
            if sys.stdin.readline() == "":
                return 1
        with arm, VisionObserver.from_sources(sources[0], sources[1]) as observer:
            arm.home()
            arm.set_speed(speed)
            arm.move_to_joints(ready_joints(arm.model))
            learned, cost = learn_with(arm, observer, clock=RealClock(), hint=hint, rule=args.rule)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.out, learned.toml())
    print(learned.report.summary())
    print(cost.summary() + ("" if cost.within_budget else " (over the budget)"))
    print(f"wrote {args.out}")
    return 0


# ------------------------------------------------------------------ cameras
def cmd_cameras(args: argparse.Namespace) -> int:
    cams = find_cameras(args.max_index, probe_resolutions=args.resolutions)
    if args.json:
        print_json([{"index": c.index, "path": c.path, "resolution": list(c.resolution), "backend": c.backend,
                     "resolutions": [list(r) for r in c.resolutions]} for c in cams])
        return 0
    if not cams:
        print(f"no cameras found (probed indices 0..{args.max_index - 1})")
        return 0
    for c in cams:
        extra = ("; accepts " + ", ".join(f"{w}x{h}" for w, h in c.resolutions)) if c.resolutions else ""
        print(f"{c.index}: {c.path or '(index)'} {c.resolution[0]}x{c.resolution[1]} [{c.backend}]{extra}")
    return 0


# ------------------------------------------------------------------ sources
def _config(args: argparse.Namespace) -> VisionConfig:
    return load_config(args.vision) if getattr(args, "vision", None) else VisionConfig()


def _sources(args: argparse.Namespace) -> list:
    specs = args.camera
    if not specs or len(specs) > 2:
        raise UsageError("give one or two --camera")
    if len(specs) == 1 and is_session(specs[0]):
        return list(session_sources(specs[0]))
    return [open_source(s, camera=k, fps=args.fps, width=args.width, height=args.height) for k, s in enumerate(specs)]


# ------------------------------------------------------------------ view
def cmd_view(args: argparse.Namespace) -> int:
    cfg = _config(args)
    sources = _sources(args)
    args.out.mkdir(parents=True, exist_ok=True)
    shown = args.show
    if len(sources) == 1:
        return _view_single(args, cfg, sources[0])
    with VisionObserver.from_sources(sources[0], sources[1], cfg, timeout=args.timeout) as obs:
        for n in range(args.count):
            try:
                o = obs.observe()
            except EndOfStream:
                print("end of stream")
                break
            images = obs.annotated(o)
            for cam, img in enumerate(images):
                path = args.out / f"view-{n:04d}-cam{cam + 1}.png"
                write_image(img, path)
            print(f"pair {n}: t=({o.timestamps[0]:.3f}, {o.timestamps[1]:.3f})")
            for name in TARGETS:
                for cam, det in enumerate(o.info["detections"][name]):
                    print(f"  cam{cam + 1} {det.summary()}")
            if shown:
                shown = _show(images)
    print(f"wrote {args.out}")
    return 0


def _view_single(args: argparse.Namespace, cfg: VisionConfig, src) -> int:
    trackers = [Tracker(getattr(cfg, name), cfg.tracker) for name in TARGETS]
    shown = args.show
    with src:
        for n in range(args.count):
            try:
                frame = src.read(args.timeout)
            except EndOfStream:
                print("end of stream")
                break
            dets = [t.update(frame.image) for t in trackers]
            img = draw_detections(frame.image, dets, label=f"{src.name} #{frame.index}")
            write_image(img, args.out / f"view-{n:04d}.png")
            print(f"frame {n}: t={frame.timestamp:.3f} " + "; ".join(d.summary() for d in dets))
            if shown:
                shown = _show([img])
    print(f"wrote {args.out}")
    return 0


def _show(images) -> bool:
    """Show images if this OpenCV has a GUI; False (after saying so) if it has none."""
    try:
        for k, img in enumerate(images):
            cv2.imshow(f"camera {k + 1}", img)
        cv2.waitKey(1)
        return True
    except cv2.error:
        print("no display available (headless OpenCV): images are written only", file=sys.stderr)
        return False


# ------------------------------------------------------------------ record
def cmd_record(args: argparse.Namespace) -> int:
    sources = _sources(args)
    if len(sources) != 2:
        raise ValueError("recording needs two sources")
    if args.count is None and args.duration is None:
        raise ValueError("give --count or --duration")
    grabber = StereoGrabber(sources[0], sources[1], config=_config(args).stereo)
    try:
        n = record(grabber, args.out, count=args.count, duration=args.duration, timeout=args.timeout,
                   image_format=args.format, overwrite=args.fresh)
    finally:
        grabber.stop()
    print(f"recorded {n} pairs to {args.out}")
    return 0


# ------------------------------------------------------------------ config
def cmd_config(args: argparse.Namespace) -> int:
    print(to_toml(_config(args).to_dict()), end="")
    return 0


# ------------------------------------------------------------------ tune
def _ints(text: str, n: int, what: str) -> list[int]:
    try:
        vals = [int(round(float(x))) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise ValueError(f"{what} needs {n} comma-separated numbers, got {text!r}")
    return vals


def _hue_dist(h: np.ndarray, h0: float) -> np.ndarray:
    d = np.abs(h.astype(np.int32) - int(h0)) % 180
    return np.minimum(d, 180 - d)


def select_pixels(hsv: np.ndarray, point: tuple[int, int] | None = None, roi: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """The marker's pixels as a mask: grown from ``point``, the saturated pixels of
    ``roi``, or (neither) the largest saturated blob of the image."""
    H, W = hsv.shape[:2]
    sat = (hsv[..., 1] >= SAT_FLOOR)
    if point is not None:
        u, v = point
        if not (0 <= u < W and 0 <= v < H):
            raise ValueError(f"--point {u},{v} lies outside the {W}x{H} image")
        h0, s0, v0 = (int(x) for x in hsv[v, u])
        if s0 < SAT_FLOOR:
            raise ValueError(f"pixel {u},{v} is unsaturated (HSV {h0},{s0},{v0}): not a colour marker")
        similar = (_hue_dist(hsv[..., 0], h0) <= GROW_HUE) & (hsv[..., 1] >= max(SAT_FLOOR, GROW_SAT * s0)) & (hsv[..., 2] >= GROW_VAL * v0)
        n, labels = cv2.connectedComponents(similar.astype(np.uint8), connectivity=8)
        return labels == labels[v, u]
    if roi is not None:
        x, y, w, h = roi
        m = np.zeros((H, W), bool)
        m[max(y, 0) : y + h, max(x, 0) : x + w] = True
        return m & sat
    strong = (sat & (hsv[..., 2] >= 40)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(strong, connectivity=8)
    if n <= 1:
        raise ValueError("no saturated region in the image: give --point or --roi")
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == best


def suggest_range(hsv: np.ndarray, mask: np.ndarray) -> HSVRange:
    """An HSV range covering the masked pixels' spread plus margins (hue may wrap)."""
    px = hsv[mask]
    if len(px) < 5:
        raise ValueError(f"only {len(px)} marker pixels selected: choose a larger region")
    ang = px[:, 0].astype(np.float64) * (2 * math.pi / 180.0)
    mean = (math.degrees(math.atan2(np.sin(ang).mean(), np.cos(ang).mean())) / 2.0) % 180.0
    rel = ((px[:, 0].astype(np.float64) - mean + 90.0) % 180.0) - 90.0  # hue relative to the mean
    lo_h = (mean + np.percentile(rel, LOW_PCT) - HUE_MARGIN) % 180.0
    hi_h = (mean + np.percentile(rel, HIGH_PCT) + HUE_MARGIN) % 180.0
    s_lo = int(max(SAT_FLOOR, np.percentile(px[:, 1], LOW_PCT) - SAT_MARGIN))
    v_lo = int(max(20, np.percentile(px[:, 2], LOW_PCT) - VAL_MARGIN))
    return HSVRange(hue=(int(math.floor(lo_h)) % (HUE_MAX + 1), int(math.ceil(hi_h)) % (HUE_MAX + 1)), saturation=(s_lo, SV_MAX), value=(v_lo, SV_MAX))


def suggest_chroma(bgr: np.ndarray, mask: np.ndarray, base: ChromaRange) -> ChromaRange:
    """A chromaticity range around the masked pixels: their median chromaticity, and a
    sideways spread that covers them (``chroma_min`` and the floor stay ``base``'s: they
    depend on the scene's greys and the camera's noise, not on the sample's light)."""
    px = bgr[mask].astype(np.float64)
    if len(px) < 5:
        raise ValueError(f"only {len(px)} marker pixels selected: choose a larger region")
    total = px.sum(axis=1)
    px, total = px[total > 0], total[total > 0]
    chroma = np.median(px / total[:, None], axis=0)  # b, g, r
    rng = ChromaRange(chroma=(round(float(chroma[2]), 4), round(float(chroma[1]), 4)), chroma_min=base.chroma_min,
                      chroma_spread=base.chroma_spread, brightness_floor=base.brightness_floor)
    along, side = rng._axes()
    s = px @ along / total
    q = np.abs(px @ side / total)
    spread = float(np.percentile(q / np.maximum(s, 1e-6), 99)) * SPREAD_MARGIN
    return ChromaRange(chroma=rng.chroma, chroma_min=base.chroma_min, chroma_spread=round(max(spread, base.chroma_spread), 3),
                       brightness_floor=base.brightness_floor)


def cmd_tune(args: argparse.Namespace) -> int:
    img = cv2.imread(str(args.image), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read image {args.image}")
    cfg = _config(args)
    if args.target not in TARGETS:
        raise ValueError(f"--target must be one of {TARGETS}")
    base: TargetConfig = getattr(cfg, args.target)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    point = tuple(_ints(args.point, 2, "--point")) if args.point else None
    roi = tuple(_ints(args.roi, 4, "--roi")) if args.roi else None
    sel = select_pixels(hsv, point, roi)  # type: ignore[arg-type]
    rng = suggest_range(hsv, sel)
    chroma = suggest_chroma(img, sel, base.chroma)
    px = hsv[sel]
    print(f"{int(sel.sum())} marker pixels; HSV median {tuple(int(x) for x in np.median(px, axis=0))} "
          f"(OpenCV scale: hue 0..179, saturation and value 0..255)")

    import dataclasses

    target = dataclasses.replace(base, colour=rng, chroma=chroma, colour_model="chroma", expected_area=None)
    # As at a first grasp: the tuned colour rejects look-alikes of another hue.
    prior = Appearance(target, cfg.tracker).prior(first_look=True, last=None)
    det = detect(img, target, sphere=cfg.sphere, prior=prior)
    mask = chroma.mask(img)
    section: dict[str, object] = {"colour_model": "chroma", "chroma": list(chroma.chroma), "chroma_min": chroma.chroma_min,
                                  "chroma_spread": chroma.chroma_spread, "brightness_floor": chroma.brightness_floor}
    print(f"suggested chromaticity: (r, g) = ({chroma.chroma[0]:.4f}, {chroma.chroma[1]:.4f}), at least {chroma.chroma_min:g} of "
          f"the way from grey, sideways spread {chroma.chroma_spread:g} (a light change or a shadow does not move it)")
    print(f"(the HSV model's range, if you need it: hue {rng.hue[0]}..{rng.hue[1]}{' (wraps through 0)' if rng.wraps else ''}, "
          f"saturation {rng.saturation[0]}..{rng.saturation[1]}, value {rng.value[0]}..{rng.value[1]}; its value floor is an "
          f"absolute brightness that a darker light can fall below)")
    print(f"the thresholds select {int(np.count_nonzero(mask))} pixels of the image; detection: {det.summary()}")
    print(f"a blob whose interior's colour, seen from grey, lies more than {target.colour_tolerance:g} of this one's distance "
          f"off its direction or short of it is a look-alike, not the {args.target} (colour_tolerance)")
    best = det.best
    if best is not None:
        extra = ""
        if det.sigma is not None and base.shape == "sphere":
            extra = f", outline fit sigma {det.sigma:.2f} px, hidden {det.hidden:.0%}"
        print(f"blob: area {best.area} px, aspect {best.aspect:.2f}, extent {best.extent:.2f}{extra}")
        # The area changes with depth: leave a wide band around this sample's size.
        section["min_area"] = max(4, int(best.area / AREA_BAND))
        section["max_area"] = max(int(best.area * AREA_BAND), section["min_area"] + 1)  # type: ignore[operator]
        if base.shape != "sphere" and best.solidity < base.min_solidity + 0.02:
            section["min_solidity"] = round(max(best.solidity - 0.05, 0.5), 2)
    if det.kind == "ambiguous":
        print("warning: a second blob of this colour and similar size: the first grasp will refuse such a view (later ones "
              "tell a look-alike that stands still from the target); remove it or sample the target alone")
    print("\n# vision configuration (TOML)")
    print(to_toml({args.target: section}), end="")
    print(f"# HSV alternative: colour_model = \"hsv\", hue = {list(rng.hue)}, saturation = {list(rng.saturation)}, value = {list(rng.value)}")

    out = args.out or Path(f"{args.image.stem}-mask.png")
    preview = draw_detections(img, [det])
    overlay = img.copy()
    overlay[mask > 0] = (255, 0, 255)
    contours, _ = cv2.findContours(sel.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(preview, contours, -1, (255, 255, 0), 1)
    mask_bgr = cv2.cvtColor(mask, cv2.COLOR_GRAY2BGR)
    panel = np.hstack([preview, cv2.addWeighted(img, 0.4, overlay, 0.6, 0), mask_bgr])
    write_image(panel, out)
    print(f"\nwrote mask preview {out} (image with selection and detection | overlay | mask)")
    return 0
