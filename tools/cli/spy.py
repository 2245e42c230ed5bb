"""``rvm2 spy REAL_PORT``: a pseudo-terminal in front of the arm's port, every line logged.

Prints the device path as the first line of standard output (a host program opens it as
it would open the arm's port), then passes every byte both ways until SIGINT or SIGTERM
(status 0) or until the real port vanishes (status 3, a failure). The session log (``--log``, by
default ``rvm2-spy-<date>-<time>.jsonl``) is written line by line: ``rvm2 replay`` and
``rvm2 fit-timing`` read it. ``REAL_PORT`` may be ``rvm2sim://...``: the virtual controller
then stands in for the arm.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from types import FrameType

from tools.cli.arm import _add_line_options, line_settings
from tools.cli.common import EXIT_FAILURE

#: Wall seconds between checks of the stop flag in the main loop.
_POLL_S = 0.2


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``spy`` to ``rvm2``."""
    p = sub.add_parser(
        "spy",
        description="Serve a pseudo-terminal for a host program and pass every byte on to REAL_PORT and back, "
                    "unchanged, logging both directions line by line. The first line of standard output is the "
                    "device path. The host may close and reopen the device; its framing is reported.",
        epilog="example: rvm2 spy /dev/ttyUSB0 --link /tmp/rvm2 --log lab.jsonl   (then point the host "
               "program at /tmp/rvm2)")
    p.add_argument("port", metavar="REAL_PORT", help="the arm's port: /dev/ttyUSB0, COM3, rvm2sim://?..., socket://...")
    p.add_argument("--link", metavar="PATH", default=None,
                   help="also make PATH a symlink to the device (a stable name; removed on exit)")
    p.add_argument("--show", action="store_true", help="print every line on standard error as it passes")
    _add_line_options(p)
    p.set_defaults(func=run_spy)


def run_spy(args: argparse.Namespace) -> int:
    """Serve until a signal arrives (0) or the real port vanishes (3)."""
    from movemaster.serialport import framing_text, open_serial
    from movemaster.sessionlog import SessionLog
    from tools.arms import enable_virtual_ports
    from tools.realarm.spy import Spy

    enable_virtual_ports(args.port)
    settings = line_settings(args)
    log_path = args.log or time.strftime("rvm2-spy-%Y%m%d-%H%M%S.jsonl")
    far, framing, fell_back = open_serial(args.port, settings)
    session = SessionLog(log_path, source="spy")
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    def report(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    spy = Spy(far, session, framing=framing, name=args.port, link=args.link, report=report,
              show=report if args.show else None)
    try:
        try:
            path = spy.start()
        except OSError:
            far.close()
            raise
        print(path, flush=True)
        also = f" (also {args.link})" if args.link else ""
        note = " (a pty: 8N1)" if fell_back else ""
        report(f"rvm2 spy: {args.port} at {framing_text(framing)}{note} served on {path}{also}; "
               f"logging to {log_path}; Ctrl-C to stop")
        while not stop.wait(_POLL_S):
            if spy.vanished:
                return EXIT_FAILURE
    finally:
        spy.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
        report(f"rvm2 spy: {spy.recorder.lines['tx']} lines sent, {spy.recorder.lines['rx']} received, "
               f"{spy.clients_seen} host program(s); log {log_path}")
    return 0
