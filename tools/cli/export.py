"""``rvm2 export``: a campaign, its recorded grasps or a session log as an MCAP file."""

from __future__ import annotations

import argparse
import time

from tools.export.schemas import DEFAULT_JPEG_QUALITY  # a constant: imports nothing heavy


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``rvm2 export``."""
    p = sub.add_parser(
        "export", help="write a campaign, recorded grasps or a serial session log as an MCAP file (Foxglove, Rerun, ROS 2)",
        description="Write PATH as one MCAP file with ROS 2 message types: both cameras' images, the detections with "
                    "their uncertainty, the joints, the serial lines, the memory's events, each trial's record and the "
                    "twin's ground truth (docs/recordings.md lists the topics). PATH: a campaign's --out folder, its "
                    "--record folder, one recorded grasp (a folder or .mcap), or a session log (.jsonl). "
                    "Needs the export extra: pip install -e '.[export]'.",
    )
    p.add_argument("path", metavar="PATH", help="what to export")
    p.add_argument("--mcap", required=True, metavar="FILE", help="the MCAP file to write (replaced atomically)")
    p.add_argument("--record", metavar="DIR", default=None,
                   help="a campaign's recorded grasps (default: the folder its --record named)")
    p.add_argument("--log", action="append", default=[], metavar="FILE",
                   help="a campaign's session log: as given to campaign --log, or one strategy's file "
                        "(default: the campaign's own --log; repeatable)")
    p.add_argument("--strategy", default=None, help="export this strategy only (default: all; several go under /<strategy>/)")
    p.add_argument("--jpeg-quality", type=_quality, default=DEFAULT_JPEG_QUALITY, metavar="Q",
                   help="JPEG quality 1-100 of the images (default %(default)s)")
    p.set_defaults(func=run)


def _quality(text: str) -> int:
    try:
        q = int(text)
    except ValueError:
        q = 0
    if not 1 <= q <= 100:
        raise argparse.ArgumentTypeError(f"a JPEG quality is 1-100, got {text!r}")
    return q


def run(args: argparse.Namespace) -> int:
    from tools.export import export

    t0 = time.perf_counter()
    got, stats = export(args.path, args.mcap, record=args.record, logs=args.log, strategy=args.strategy,
                        jpeg_quality=args.jpeg_quality)
    seconds = time.perf_counter() - t0
    print(f"wrote {stats.path}: {got.kind}, {stats.messages} messages on {len(stats.topics)} topics, "  # type: ignore[attr-defined]
          f"{got.grasps} recorded grasps, {stats.bytes / 1e6:.2f} MB in {seconds:.2f} s")  # type: ignore[attr-defined]
    for name, n in sorted(stats.topics.items()):  # type: ignore[attr-defined]
        print(f"  {name}: {n}")
    return 0
