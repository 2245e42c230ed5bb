"""An exported MCAP file as a Rerun recording with a layout: both cameras, the joints
(commanded and the twin's), the serial lines and the grasp's phase on one time line.

``python -m tools.export.rerun_layout FILE.mcap`` writes ``FILE.rrd`` (the MCAP's data as
Rerun's own importer reads it, with the layout as its default blueprint); then
``rerun FILE.rrd``. ``rerun FILE.mcap`` opens the MCAP directly too, with a layout of
Rerun's choosing. Needs ``rerun-sdk`` (in no extra: it is large, and only this uses it).

``--screenshot PNG --at SECONDS`` then opens that file in a headless Rerun viewer (it
needs a Vulkan driver: Mesa's software one, Debian's ``mesa-vulkan-drivers``, does), puts
the time cursor at ``SECONDS`` of ``message_log_time``, paused, and saves the window:
how the screenshot in docs/recordings.md was made.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

#: Seconds the headless viewer is given to load the recording, and to paint after a seek.
LOAD_S, PAINT_S = 5.0, 5.0
#: The screenshot's window (logical points).
WINDOW = "1600x1000"
#: The headless viewer's port (Rerun's default is 9876: a viewer the user has open keeps it).
VIEWER_PORT = 9877


def write_view(mcap: str | Path, out: str | Path | None = None, *, prefix: str = "") -> Path:
    """``mcap`` as a Rerun recording file with the layout (topics under ``prefix``:
    ``/paper`` for one strategy of several); its path."""
    try:
        import rerun as rr
        import rerun.blueprint as rrb
    except ImportError as exc:
        raise ImportError(f"a Rerun view needs rerun-sdk (pip install rerun-sdk): {exc}") from exc
    src = Path(mcap)
    target = Path(out) if out is not None else src.with_suffix(".rrd")
    p = prefix
    blueprint = rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(origin=f"{p}/camera1/image", name="camera 1"),
                rrb.Spatial2DView(origin=f"{p}/camera2/image", name="camera 2"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin=f"{p}/joint_states/position", name="commanded joints (rad)"),
                rrb.TimeSeriesView(origin=f"{p}/truth/joint_states/position", name="twin's joints (rad; fingers m)"),
                rrb.TextDocumentView(origin=f"{p}/serial/tx", name="serial: sent"),
                rrb.TextDocumentView(origin=f"{p}/serial/rx", name="serial: received"),
                rrb.TextDocumentView(origin=f"{p}/grasp/phase", name="phase"),
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="message_log_time"),
        collapse_panels=True,
    )
    rec = rr.RecordingStream(src.stem)
    rec.save(str(target), default_blueprint=blueprint)
    rr.log_file_from_path(src, recording=rec)
    rec.flush()
    rec.disconnect()
    return target


def screenshot(rrd: str | Path, png: str | Path, at_s: float) -> Path:
    """``rrd`` in a headless Rerun viewer, the time cursor at ``at_s`` (paused), saved as ``png``."""
    import rerun as rr

    viewer = rr.Viewer.spawn(headless=True, port=VIEWER_PORT, hide_welcome_screen=True, extra_args=["--window-size", WINDOW])
    try:
        viewer.open(str(Path(rrd).resolve()))
        time.sleep(LOAD_S)
        viewer.set_time("message_log_time", timestamp=at_s, play_state="paused")
        time.sleep(PAINT_S)
        viewer.save_screenshot(str(Path(png).resolve()))
    finally:
        viewer.quit()
    return Path(png)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.export.rerun_layout", description=__doc__.splitlines()[0])
    ap.add_argument("mcap", help="the exported MCAP file")
    ap.add_argument("--out", help="the Rerun file (default: FILE.rrd beside the MCAP)")
    ap.add_argument("--prefix", default="", help="the topics' prefix: /STRATEGY for one of several (default: none)")
    ap.add_argument("--screenshot", metavar="PNG", help="also save a headless viewer's window as PNG")
    ap.add_argument("--at", type=float, default=0.0, metavar="SECONDS", help="with --screenshot: the time cursor (default 0)")
    args = ap.parse_args(argv)
    rrd = write_view(args.mcap, args.out, prefix=args.prefix)
    print(rrd)
    if args.screenshot:
        print(screenshot(rrd, args.screenshot, args.at))
    return 0


if __name__ == "__main__":
    sys.exit(main())
