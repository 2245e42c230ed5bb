"""``rvm2 virtual-port``: the virtual controller on a pseudo-terminal, for any program.

Prints the device path as the first line of standard output, then serves until
SIGINT or SIGTERM and exits with status 0. ``--link PATH`` adds a stable name (a symlink,
removed on exit); ``-v`` logs each client's open, settings and close, ``-vv`` every command
when it arrives and when it runs.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from types import FrameType

from tools.cli import options

#: Wall seconds between checks of the stop flag in the main loop.
_POLL_S = 0.2


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``virtual-port`` to ``rvm2``."""
    p = sub.add_parser(
        "virtual-port",
        description="Serve the virtual controller on a pseudo-terminal. The first line of standard "
        "output is the device path; runs until interrupted (SIGINT/SIGTERM).",
    )
    p.add_argument("--model", default=None, help="robot model name (RV-M2, RV-M1) or TOML file")
    p.add_argument("--clock", choices=("sim", "real"), default="sim",
                   help="simulated time (instant, default) or real time")
    p.add_argument("--scale", type=options.number(float, gt=0, le=options.MAX_CLOCK_SCALE), default=1.0, help="real clock speed-up factor (with --clock real)")
    p.add_argument("--wire", action="store_true", help="emulate the wire's character rate (baud, framing)")
    p.add_argument("--twin", action="store_true", help="drive the registered PyBullet twin backend")
    p.add_argument("--link", metavar="PATH", default=None,
                   help="also make PATH a symlink to the device (a stable name; removed on exit)")
    p.add_argument("--keep-latch", action="store_true",
                   help="keep error mode II latched from one client to the next (default: a new client "
                        "starts without the previous client's error mode II)")
    p.add_argument("--sw1", metavar="BITS", default=None,
                   help="DIP switch SW1 of the drive unit, e.g. 1=down,4=up: bit 1 down ends replies with CR "
                        "(up: CR LF, default), bit 4 down refuses HO (up: allowed, default); docs/protocol.md")
    p.add_argument("--og", metavar="ho|zeros|nest", default=None,  # checked by settings_from_options
                   help="where OG goes: the HO reference posture (default, the manual as cited), all joints 0, "
                        "or the nest; the sources disagree (docs/protocol.md)")
    f = p.add_argument_group("fault injection")
    f.add_argument("--drop", type=options.number(float, ge=0, le=1), default=0.0, metavar="P", help="probability a reply byte is lost")
    f.add_argument("--garble", type=options.number(float, ge=0, le=1), default=0.0, metavar="P", help="probability a reply byte is garbled")
    f.add_argument("--delay", type=options.number(float, ge=0, le=options.MAX_REPLY_DELAY_S, unit="seconds"), default=0.0, metavar="S", help="seconds added before each reply")
    f.add_argument("--seed", type=options.seed, default=None, help="seed of the fault RNG")
    f.add_argument("--vanish-after", type=options.number(int, ge=0, le=options.MAX_COUNT), default=None, metavar="N",
                   help="the port disappears after N command lines")
    f.add_argument("--errmode1", action="store_true", help="error mode I latched from power-on")
    p.set_defaults(func=run_virtual_port)


def run_virtual_port(args: argparse.Namespace) -> int:
    """Serve until a signal arrives; 0 on a clean stop."""
    from sim_twin.controller import FaultPlan
    from sim_twin.pty_port import PtyPort
    from sim_twin.urlhandler.protocol_rvm2sim import SimOptions, build_controller, settings_from_options

    faults = FaultPlan(drop=args.drop, garble=args.garble, delay=args.delay, seed=args.seed,
                       vanish_after=args.vanish_after, errmode1=args.errmode1)
    try:
        settings = settings_from_options(args.sw1, args.og)
    except ValueError as exc:
        print(f"rvm2 virtual-port: --{exc}", file=sys.stderr)
        return 2
    opts = SimOptions(model=args.model, clock=args.clock, scale=args.scale, wire=args.wire,
                      twin=args.twin, faults=faults, settings=settings)
    controller = build_controller(opts, name="virtual-port")
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    pty = PtyPort(controller, close_controller=True, reset_latch_on_open=not args.keep_latch, link=args.link)
    try:
        try:
            path = pty.start()
        except OSError:
            controller.close()
            raise
        print(path, flush=True)
        clock = f"real x{args.scale:g}" if args.clock == "real" else "simulated"
        also = f" (also {args.link})" if args.link else ""
        print(f"rvm2 virtual-port: {controller.model.name} on {path}{also} ({clock} clock"
              f"{', wire time' if args.wire else ''}); Ctrl-C to stop", file=sys.stderr, flush=True)
        reported = False
        while not stop.wait(_POLL_S):
            if pty.vanished and not reported:
                print(f"rvm2 virtual-port: {path} vanished (fault injection); Ctrl-C to stop",
                      file=sys.stderr, flush=True)
                reported = True
    finally:
        pty.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
