"""A Rerun layout (blueprint) for an exported MCAP file: both cameras, the joints
(commanded and the twin's), the serial lines and the grasp's phase on one time line.

``python -m tools.export.rerun_layout FILE.mcap`` writes ``FILE.rbl`` beside it; then
``rerun FILE.mcap FILE.rbl``. Needs ``rerun-sdk`` (not part of any extra: Rerun opens the
MCAP file without it, with a layout of its own choosing). Rerun names the recording's
application after the file's stem, and a blueprint applies to the application it names.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: Playback speed the layout starts with: a campaign's first grasp comes some 15 simulated
#: seconds after its start (the appearance learning before it), a grasp lasts about ten.
PLAYBACK_SPEED = 1.0


def write_layout(mcap: str | Path, out: str | Path | None = None, *, prefix: str = "",
                 playback_speed: float = PLAYBACK_SPEED) -> Path:
    """The blueprint for ``mcap`` (topics under ``prefix``: ``/paper`` for one strategy of several)."""
    try:
        import rerun as rr
        import rerun.blueprint as rrb
    except ImportError as exc:
        raise ImportError(f"a Rerun layout needs rerun-sdk (pip install rerun-sdk): {exc}") from exc
    src = Path(mcap)
    target = Path(out) if out is not None else src.with_suffix(".rbl")
    p = prefix
    blueprint = rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(origin=f"{p}/camera1/image", name="camera 1"),
                rrb.Spatial2DView(origin=f"{p}/camera2/image", name="camera 2"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin=f"{p}/joint_states/position", name="commanded joints (rad)"),
                rrb.TimeSeriesView(origin=f"{p}/truth/joint_states/position", name="twin's joints (rad, fingers m)"),
                rrb.TextDocumentView(origin=f"{p}/serial/tx", name="serial: sent"),
                rrb.TextDocumentView(origin=f"{p}/serial/rx", name="serial: received"),
                rrb.TextDocumentView(origin=f"{p}/grasp/phase", name="phase"),
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="message_log_time", playback_speed=playback_speed),
        collapse_panels=True,
    )
    rr.init(src.stem)
    blueprint.save(src.stem, str(target))
    return target


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.export.rerun_layout", description=__doc__.splitlines()[0])
    ap.add_argument("mcap", help="the exported MCAP file")
    ap.add_argument("--out", help="the blueprint file (default: FILE.rbl beside the MCAP)")
    ap.add_argument("--prefix", default="", help="the topics' prefix: /STRATEGY for one of several (default: none)")
    ap.add_argument("--speed", type=float, default=PLAYBACK_SPEED, help="playback speed the layout starts with")
    args = ap.parse_args(argv)
    print(write_layout(args.mcap, args.out, prefix=args.prefix, playback_speed=args.speed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
