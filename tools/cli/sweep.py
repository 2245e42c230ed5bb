"""``rvm2 sweep``: every cell of a strategies x scenes x events x seeds matrix as its own campaign."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from collections.abc import Iterator
from types import FrameType

from tools.cli import options
from tools.cli.common import EXIT_FAILURE, add_json_option, print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``rvm2 sweep``."""
    p = sub.add_parser(
        "sweep",
        description="Run every cell (strategy, scene, events, seed) of a sweep file as its own campaign in "
        "DIR/<cell>, in parallel processes or on a Dask cluster; cells already done are skipped, a cell "
        "killed mid-way resumes from its journal, a failed cell is recorded and the others go on. Ends "
        "with DIR/summary.csv, DIR/summary.md (mean and 95 % interval over seeds) and the comparison plots.",
    )
    p.add_argument("file", help="the sweep file (TOML; see sweeps/strategies.toml)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder of the cells and the summary")
    p.add_argument("--workers", type=options.workers, default=None, help="cells at a time (default: one per core)")
    p.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local processes (default) or a Dask cluster (pip install -e '.[cluster]')")
    p.add_argument("--scheduler", metavar="ADDRESS", help="with --engine dask: the scheduler (default: a local cluster)")
    p.add_argument("--dashboard", action="store_true",
                   help="with --engine dask and a local cluster: serve Dask's dashboard on 127.0.0.1:8787 "
                        "(this machine only; without it no dashboard is served)")
    p.add_argument("--fresh", action="store_true", help="run every cell anew instead of skipping and resuming")
    p.add_argument("--no-plots", action="store_true", help="write no comparison plots")
    add_json_option(p, "the sweep's outcome (cells run, skipped, failed; the files written)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tools.rundir import SweepDir
    from tools.sweep.run import run_sweep

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    with _sigterm_interrupts():  # SIGTERM ends the sweep like Ctrl-C: the cells in progress resume
        try:
            res = run_sweep(args.file, args.out, engine=args.engine, workers=args.workers, scheduler=args.scheduler,
                            dashboard=args.dashboard, fresh=args.fresh, plots=not args.no_plots)
        except KeyboardInterrupt:
            print(f"rvm2 sweep: interrupted; finished cells are in {args.out}, cells in progress resume from their "
                  "journals: run the same command again", file=sys.stderr)
            return 130
    text = sys.stderr if args.json else sys.stdout
    if args.json:
        print_json({"cells": list(res["cells"]), "ran": list(res["ran"]), "skipped": list(res["skipped"]),
                    "failed": dict(res["failed"]), "summary": res["summary"], "paths": [str(p) for p in res["paths"]]})
    print(SweepDir(args.out).summary_md.read_text(encoding="utf-8"), file=text)
    print(f"{len(res['cells'])} cells: {len(res['ran'])} run now, {len(res['skipped'])} done before, "
          f"{len(res['failed'])} failed", file=text)
    for cell, error in res["failed"].items():
        print(f"cell {cell} failed: {error}", file=sys.stderr)
    print("wrote " + ", ".join(str(p) for p in res["paths"]), file=text)
    return EXIT_FAILURE if res["failed"] else 0


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt meanwhile (the previous handler comes back after)."""

    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
