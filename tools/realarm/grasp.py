"""Grasping with a real arm and two real cameras: the same controller as on the twin.

``rvm2 grasp PORT --camera A --camera B [--kb FILE]`` connects to the drive unit on PORT
(anything ``serial.serial_for_url`` opens), homes it after the user confirms, and grasps
objects the user places, learning into the knowledge base file after every update.
Nothing here knows the twin: success is judged from the images (the object rises with
the gripper).
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path

from kb.controller import GraspOutcome
from kb.session import GRASP_SPEED_LEVEL, GraspSession, check_speed
from kb.strategies import NO_MEMORY, memory_names, strategy_name
from movemaster.arm import Arm
from movemaster.clock import RealClock
from vision.observation import Observer

log = logging.getLogger(__name__)


def run_grasps(
    arm: Arm,
    observer: Observer,
    kb_path: str | Path | None,
    n: int,
    *,
    speed: int = GRASP_SPEED_LEVEL,
    strategy: str = "paper",
    before_each: Callable[[int], bool] | None = None,
    report: Callable[[int, GraspOutcome], None] | None = None,
    before_first: Callable[[GraspSession], None] | None = None,
) -> list[GraspOutcome]:
    """Home, then ``n`` grasps (each after ``before_each(i)`` returns True), then back to
    the ready pose, learning with ``strategy`` into ``kb_path``. Without ``kb_path``:
    trial and error only. ``before_first(session)`` runs once, the arm at the ready pose
    and the first object placed, before the first grasp (``--vision learn`` learns there)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"the number of grasps must be a positive whole number, got {n!r}")
    with GraspSession(arm, observer, speed=speed, strategy=strategy if kb_path is not None else NO_MEMORY,
                      kb_path=kb_path, clock=RealClock()) as session:
        session.start()
        outs = []
        for i in range(1, n + 1):
            session.to_ready()  # the object is placed where the cameras look from the ready pose
            if before_each is not None and not before_each(i):
                break
            if i == 1 and before_first is not None:
                before_first(session)
            out = session.grasp()
            outs.append(out)
            if report:
                report(i, out)
        session.to_ready()
    return outs


def main_grasp(args) -> int:
    """``rvm2 grasp``: see the module docstring."""
    from movemaster.model import get_model
    from tools.arms import open_arm
    from tools.vision_learning import learn_with
    from vision.appearance import parse_hint
    from vision.config import VisionConfig, load_config
    from vision.opening import open_source
    from vision.pipeline import VisionObserver

    if len(args.camera) != 2:
        raise ValueError("give two cameras: --camera A --camera B")
    if args.trials < 1:
        raise ValueError(f"--trials must be at least 1, got {args.trials}")
    args.strategy = strategy_name(args.strategy)  # a former name: the new one, noted
    if args.strategy not in memory_names():
        raise ValueError(f"--strategy {args.strategy!r} is not a memory; choose from {', '.join(memory_names())}")
    model = get_model(args.model)
    arm = open_arm(args.port, model, **({"log": args.log} if getattr(args, "log", None) else {}))
    check_speed(arm, args.speed)  # refused here, before the user is asked to stand clear
    learn = args.vision == "learn"
    if args.object_hint is not None and not learn:
        raise ValueError("--object-hint helps learning the object: it needs --vision learn")
    hint = [parse_hint(h) for h in args.object_hint] if args.object_hint is not None else None
    try:
        vcfg = VisionConfig() if args.vision in ("builtin", "learn") else load_config(args.vision)
    except ValueError as exc:
        raise ValueError(f"--vision {args.vision}: {exc}") from exc
    sources = [open_source(spec, camera=i) for i, spec in enumerate(args.camera)]
    observer = VisionObserver.from_sources(sources[0], sources[1], vcfg)

    def learn_first(session: GraspSession) -> None:
        learned, cost = learn_with(session.arm, observer, clock=session.clock, hint=hint, ready=session.ready)
        print(learned.report.summary())
        print(cost.summary())
    if not args.yes:
        print(f"The arm on {args.port} will home (NT) and then move on its own. Keep clear. Press Enter to go, Ctrl-D to stop.")
        if sys.stdin.readline() == "":
            return 1

    def before(i: int) -> bool:
        if args.yes:
            return True
        print(f"grasp {i}: place the object where both cameras see it and press Enter (Ctrl-D to stop)")
        return sys.stdin.readline() != ""

    def report(i: int, out: GraspOutcome) -> None:
        first = "-" if out.first_error_px is None else f"{out.first_error_px:.1f}"
        final = "-" if out.final_error_px is None else f"{out.final_error_px:.2f}"
        verdict = "grasped" if out.success else f"failed: {out.reason}"
        print(
            f"grasp {i}: {verdict}; {out.approach_motions} approach motions ({out.test_motions} test), "
            f"knowledge base {'used' if out.used_kb else 'not used'}, error first {first} px, final {final} px, {out.sim_seconds:.1f} s"
        )

    with arm, observer:
        outs = run_grasps(arm, observer, args.kb, args.trials, speed=args.speed, strategy=args.strategy,
                          before_each=before, report=report, before_first=learn_first if learn else None)
    print(f"{sum(o.success for o in outs)} of {len(outs)} grasps succeeded")
    return 0
