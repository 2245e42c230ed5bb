"""``rvm2``: the project's one command-line program.

Each part of the project adds its subcommands from its own module (a ``register``
function taking the subparsers object), so the parts stay independent. The table
:data:`COMMANDS` names each subcommand, its module and its help line: the top-level
parser is built from it alone, so ``rvm2 --help`` imports no command module (PyBullet,
OpenCV and numpy load only for the command that needs them), and ``rvm2 NAME`` imports
NAME's module only (:class:`tools.cli.common.LazyCommands`).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from tools.cli.common import (EXIT_CODES_TEXT, EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_USAGE, VERBOSITY, LazyCommands,
                              Parser, UsageError, add_loudness, version_action)

#: Subcommands in the order ``rvm2 --help`` lists them: name, the module whose
#: ``register(sub)`` adds it, and its help line.
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("ports", "tools.cli.arm", "list serial ports with their USB ids"),
    ("term", "tools.cli.arm", "raw line terminal to a port"),
    ("arm", "tools.cli.arm", "everyday operations: home, where, jog, gripper, speed, errors"),
    ("virtual-port", "tools.cli.sim", "serve the virtual RV-M2 controller on a pseudo-terminal"),
    ("spy", "tools.cli.spy", "log what a host program and the arm say: a pseudo-terminal in front of the port"),
    ("replay", "tools.cli.replay", "send a recorded session's host side to a port and diff the replies and timing"),
    ("fit-timing", "tools.cli.fit_timing", "fit the model's speeds, accelerations and gripper time to a recorded session"),
    ("snapshot", "tools.cli.twin", "render both twin cameras and save the images with markers drawn"),
    ("twin", "tools.cli.twin", "the twin's robot description for viewers (twin urdf)"),
    ("cameras", "tools.cli.vision", "list the cameras OpenCV can open"),
    ("vision", "tools.cli.vision", "view detections, record sessions, learn or tune the targets' colours"),
    ("campaign", "tools.cli.campaign", "run N grasps on the twin with one or more strategies side by side"),
    ("grasp", "tools.cli.campaign", "grasp with a real arm and two cameras, learning into a knowledge base"),
    ("sweep", "tools.cli.sweep", "run a sweep file's matrix of campaigns (resumable) and summarise it"),
    ("kb", "tools.cli.kb", "check a knowledge-base file and print its statistics"),
    ("export", "tools.cli.export", "write a campaign, recorded grasps or a session log as an MCAP file (Foxglove, Rerun)"),
)

DESCRIPTION = ("rvm2: the Movemaster RV-M2 stack's one command. It drives a real arm over RS-232 or the "
               "PyBullet twin through the same serial protocol, runs grasp campaigns and sweeps on the twin, "
               "and inspects sessions, cameras and knowledge bases.")
EPILOG = "rvm2 COMMAND --help describes each command. -v/-q may stand anywhere on the line.\n" + EXIT_CODES_TEXT


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"rvm2 {version('rvm2-kb')}"
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "rvm2 (not installed: version unknown)"


def build_parser() -> argparse.ArgumentParser:
    """The whole ``rvm2`` parser; a subcommand's own options are built when it is parsed
    (or when its parser is asked for: ``choices.items()``)."""
    parser = Parser(prog="rvm2", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action=version_action(_version), help="print the version and exit")
    add_loudness(parser, top=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", action=LazyCommands)
    sub.required = True
    for name, module, text in COMMANDS:
        sub.declare(name, module, text)
    return parser


def _log_level(verbosity: int) -> int:
    """-q: errors only; none: warnings; -v: info; -vv (or more): debug."""
    return (logging.ERROR, logging.WARNING, logging.INFO, logging.DEBUG)[max(-1, min(verbosity, 2)) + 1]


def _library_error(exc: Exception) -> bool:
    """An error a command reports in one line: the library's own (their modules are loaded
    if they could have been raised), a refused file or port, a missing optional extra."""
    kinds: list[type[BaseException]] = [OSError, ValueError, TimeoutError, RuntimeError, ImportError]
    for module, name in (("movemaster.errors", "MovemasterError"), ("vision.errors", "VisionError")):
        if module in sys.modules:
            kinds.append(getattr(sys.modules[module], name))
    return isinstance(exc, tuple(kinds))


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``rvm2`` with ``argv``; the exit status (:mod:`tools.cli.common`'s ``EXIT_*``)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=_log_level(getattr(args, VERBOSITY, 0)),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except UsageError as exc:
        print(f"rvm2 {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:
        if not _library_error(exc):
            raise
        # Library errors are shown as one line; -vv logs the traceback.
        logging.getLogger("rvm2").debug("command failed", exc_info=True)
        print(f"rvm2 {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
