"""``rvm2``: the project's one command-line program.

Each part of the project adds its subcommands from its own module (a ``register``
function taking the subparsers object), so the parts stay independent.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from movemaster.errors import MovemasterError
from vision.errors import VisionError

#: Modules that contribute subcommands, in the order they appear in ``--help``.
COMMAND_MODULES: tuple[str, ...] = (
    "tools.cli.arm",  # ports, term, arm
    "tools.cli.sim",  # virtual-port
    "tools.cli.spy",  # spy
    "tools.cli.replay",  # replay
    "tools.cli.fit_timing",  # fit-timing
    "tools.cli.twin",  # snapshot
    "tools.cli.vision",  # cameras, vision view/tune
    "tools.cli.campaign",  # campaign, grasp
    "tools.cli.sweep",  # sweep
    "tools.cli.kb",  # kb
    "tools.cli.export",  # export
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rvm2", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (MovemasterError, VisionError, OSError, ValueError, TimeoutError, RuntimeError) as exc:
        # Library errors are shown as one line; -vv logs the traceback.
        logging.getLogger("rvm2").debug("command failed", exc_info=True)
        print(f"rvm2 {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
