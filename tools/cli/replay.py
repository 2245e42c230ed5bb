"""``rvm2 replay LOG --against PORT``: send a recorded session's host side again, and diff
(:mod:`tools.realarm.replay`, :mod:`tools.realarm.replay_diff`)."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from movemaster.sessionlog import SessionLog
from tools.cli import options
from tools.cli.common import EXIT_NEGATIVE, former_names
from movemaster.transport import REPLY_TIMEOUT_S
from tools.realarm.exchanges import Session
from tools.realarm.replay import PACES, is_virtual, run_replay
from tools.realarm.replay_diff import POSE_TOLERANCE, TIME_ABS, TIME_REL, compare, format_comparison


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``replay`` to ``rvm2``."""
    from tools.cli.arm import _add_line_options

    p = sub.add_parser(
        "replay",
        description="Send every host line of a session log to PORT (the virtual controller, or a real arm with "
                    "--yes) and print what differs: reply formats and values, error latches, and "
                    "every motion's time until its ER barrier answered, recorded against replayed. Exit status "
                    "0: no difference; 1: differences; 3: the port or the log failed.",
        epilog="example: rvm2 replay lab.jsonl --against 'rvm2sim://?wire=1&model=our-rvm2.toml'")
    p.add_argument("session", metavar="LOG", help="session log (rvm2 spy, rvm2 arm --log ...)")
    p.add_argument("--against", required=True, metavar="PORT", help="where to send it: rvm2sim://..., /dev/ttyUSB0 ...")
    p.add_argument("--pace", choices=PACES, default="fast",
                   help="fast: each line once the previous read-out is answered (default); recorded: as recorded")
    p.add_argument("--yes", action="store_true",
                   help="PORT is a real arm and it will make every recorded motion again: go without asking")
    former_names(p, "--yes-move-the-arm", dest="yes", action="store_true")
    p.add_argument("--tolerance", type=options.number(float, ge=0, le=options.MAX_TOLERANCE_MM, unit="mm"), default=POSE_TOLERANCE, metavar="MM",
                   help=f"pose numbers within this count as equal (mm, deg; default {POSE_TOLERANCE:g})")
    p.add_argument("--time-tolerance", type=options.number(float, ge=0, le=options.MAX_FRACTION), default=TIME_REL, metavar="FRAC",
                   help=f"barrier times within this fraction count as equal (default {TIME_REL:g})")
    p.add_argument("--time-abs", type=options.number(float, ge=0, le=options.MAX_WAIT_S, unit="seconds"), default=TIME_ABS, metavar="S",
                   help=f"... or within this many seconds (default {TIME_ABS:g})")
    p.add_argument("--only-differences", action="store_true", help="list only the motions whose times differ")
    _add_line_options(p)
    p.set_defaults(func=cmd_replay)


def cmd_replay(args: argparse.Namespace) -> int:
    from movemaster.model import get_model
    from movemaster.serialport import framing_text, open_serial
    from tools.arms import enable_virtual_ports
    from tools.cli.arm import framing_overrides

    recorded = Session.load(args.session)
    if not recorded.exchanges:
        raise ValueError(f"{args.session} holds no host lines to replay")
    if not is_virtual(args.against) and not args.yes:
        raise ValueError(f"{args.against} is not the virtual controller: replaying moves the arm through every "
                         "recorded motion; keep clear and add --yes")
    enable_virtual_ports(args.against)
    base = recorded.framing or get_model(args.model).serial
    settings = dataclasses.replace(base, **framing_overrides(args))
    ser, framing, _ = open_serial(args.against, settings)
    record = SessionLog(args.log, source="replay") if args.log else None
    try:
        replayed = run_replay(recorded, ser, pace=args.pace, reply_timeout=args.timeout or REPLY_TIMEOUT_S,
                              record=record)
    finally:
        ser.close()
        if record is not None:
            record.close()
    cmp = compare(recorded, replayed, tolerance=args.tolerance, time_rel=args.time_tolerance, time_abs=args.time_abs)
    title = (f"replay of {args.session} ({recorded.clock} clock) against {args.against} at {framing_text(framing)}, "
             f"pace {args.pace}")
    print(format_comparison(cmp, title=title, all_barriers=not args.only_differences))
    if recorded.clock != replayed.clock and "simulated" in (recorded.clock + replayed.clock):
        print("note: one side's times are simulated, the other's real: barrier times compare only on like clocks",
              file=sys.stderr)
    return 0 if cmp.same else EXIT_NEGATIVE
