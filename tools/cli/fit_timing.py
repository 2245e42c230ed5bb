"""``rvm2 fit-timing``: measure the arm's timing and write it as a robot-model override.

``rvm2 fit-timing LOG --model RV-M2 --out-file our-rvm2.toml`` fits the model's joint speeds per
SP level, accelerations and gripper time to the barrier times of a recorded session and
writes a TOML file that :func:`movemaster.model.load_model` loads (``--model our-rvm2.toml``
everywhere, ``rvm2sim://?model=our-rvm2.toml`` for the twin), with the fit's residuals in
comments. The fit, the probe and the file: :mod:`tools.realarm.timing`.

``rvm2 fit-timing --probe PORT --model RV-M2 --out-file our-rvm2.toml`` first records such a
session: it homes the arm and runs :func:`probe_plan` -- single-joint MJ moves out and back
from the nest, short (triangular profiles: the accelerations) and long (cruising: the
speeds) at SP 9 and at SP 4, the waist at every SP level, short moves at low acceleration
(``SP 9,L``) and the gripper -- each followed by ``ER`` (``--log`` keeps the session). On a
real arm it asks for ``--yes``: the arm moves up to ``--max-deg`` per joint.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kb.atomicfile import write_atomic
from movemaster.model import RobotModel
from movemaster.outfiles import check_output
from tools.cli import options
from tools.cli.common import UsageError, former_names
from tools.realarm.timing import PROBE_MAX_DEG, base_spec, override_text, probe_plan, report, run_probe


# -- the command ------------------------------------------------------------------------------
def register(sub: argparse._SubParsersAction) -> None:
    """Add ``fit-timing`` to ``rvm2``."""
    from tools.cli.arm import _add_line_options

    p = sub.add_parser(
        "fit-timing",
        description="Fit joint speeds per SP level, accelerations and gripper time to the ER-barrier times of the "
                    "motions in LOG (or of a probe session recorded now with --probe PORT) and write them as a "
                    "robot-model override TOML with the fit's residuals in comments.",
        epilog="example: rvm2 fit-timing --probe /dev/ttyUSB0 --yes --model RV-M2 --out-file our-rvm2.toml")
    p.add_argument("session", metavar="LOG", nargs="?", help="session log to fit (rvm2 spy, --log, --probe)")
    p.add_argument("--out-file", dest="out", metavar="TOML", help="the override file to write (required)")
    former_names(p, "--out", dest="out", metavar="TOML")
    p.add_argument("--probe", metavar="PORT", help="record a probe session on PORT first (homes and moves the arm)")
    p.add_argument("--yes", action="store_true", help="PORT is a real arm: let the probe move it without asking")
    former_names(p, "--yes-move-the-arm", dest="yes", action="store_true")
    p.add_argument("--max-deg", type=options.number(float, gt=0, le=PROBE_MAX_DEG, unit="degrees"), default=PROBE_MAX_DEG, help=f"largest probe move, deg (default {PROBE_MAX_DEG:g})")
    p.add_argument("--repeat", type=options.number(int, ge=1, le=options.MAX_PROBE_REPEAT), default=1, metavar="N", help="run the probe N times (more samples; default 1)")
    p.add_argument("--no-wire", action="store_true",
                   help="the line has no wire time (a virtual port without wire emulation)")
    p.add_argument("--name", help="the fitted model's name (default: the base's name with '(fitted timing)')")
    _add_line_options(p)
    p.set_defaults(func=cmd_fit_timing)


def cmd_fit_timing(args: argparse.Namespace) -> int:
    from movemaster.model import get_model
    from tools.realarm.exchanges import Session
    from tools.realarm.replay import is_virtual
    from tools.realarm.timing import fit_session

    if (args.session is None) == (args.probe is None):
        raise UsageError("give either a session LOG or --probe PORT")
    if args.out is None:
        raise UsageError("give the file to write: --out-file TOML")
    check_output(args.out, "--out-file")  # before the probe moves the arm, not after
    model = get_model(args.model)
    log_path = args.session
    if args.probe is not None:
        if not is_virtual(args.probe) and not args.yes:
            raise ValueError(f"{args.probe} is not the virtual controller: the probe homes the arm and moves every "
                             f"joint up to {args.max_deg:g} deg; keep clear and add --yes")
        log_path = args.log or str(Path(args.out).with_suffix("")) + "-probe.jsonl"
        check_output(log_path, "--log")
        _record_probe(args, model, log_path)
        print(f"probe session recorded in {log_path}", file=sys.stderr)
    session = Session.load(log_path)
    fit = fit_session(session, model, wire=not args.no_wire, name=args.name)
    text = override_text(fit, base_spec=base_spec(args.model), source=str(log_path), clock=session.clock)
    write_atomic(args.out, text)
    get_model(args.out)  # the file must load as a robot model
    print(report(fit))
    print(f"wrote {args.out}")
    return 0


def _record_probe(args: argparse.Namespace, model: RobotModel, log_path: str) -> None:
    from tools.arms import open_arm
    from tools.cli.arm import _transport_options

    opts = _transport_options(args)
    opts["log"] = log_path
    arm = open_arm(args.probe, model, barrier_mode="er", **opts)
    with arm:
        run_probe(arm, probe_plan(model, max_deg=args.max_deg, repeat=args.repeat))
