"""Issues 11 and 24's acceptance on this machine: campaigns through noisy lines, and kills.

    python -m tools.bench.acceptance_faults [--trials 100] [--kills 10] [--checks 2000] [--out results/faults]

1. The fault matrix (:data:`FAULT_MATRIX`): for each rate, a geometric campaign of
   ``paper`` through ``rvm2sim://`` with that share of the reply bytes dropped and
   garbled: success, SyncErrors (false ones: the emulator's WH, the forward kinematics of
   its own joint count, agreed with the host's count), and re-sent motions counted on the
   emulator's side (every motion line the drive unit ran, from its log) against the
   motions the driver was asked for (one per ``MovemasterArm`` motion exchange).
2. ``--checks`` WH checks of the joint count (``check_sync``) through ``rvm2sim://`` at
   5 % of the reply bytes dropped, the arm moved a little every 100 checks: SyncErrors
   (every one false: the emulator's pose is the host's) and read-outs that gave up.
3. A campaign killed with SIGKILL at random moments, ``--kills`` times, each time run
   again with the same ``--out``: after every kill the journal holds consecutive trials
   (none lost, none twice; a line cut by the kill is dropped), and the next run resumes
   right after the last of them; the last run finishes every trial. ``--kills 0`` skips it.

Figures, printed; the exit status says whether the targets were met.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import subprocess
import sys
import time
from pathlib import Path

from movemaster.arm import Pose
from movemaster.commands import COMMANDS
from movemaster.driver import MovemasterArm
from movemaster.errors import MovemasterError, SyncError
from movemaster.model import RV_M2
from tools import ROOT
from tools.campaign.run import CampaignConfig, run_campaign
from tools.rundir import RunDir

#: The fault matrix: line faults and the success each must reach [issue 11: 0.5 %;
#: issue 24: 2 % dropped and 2 % garbled, 5 % dropped].
FAULT_MATRIX: tuple[tuple[str, float], ...] = (
    ("drop=0.005,garble=0.005", 0.95),
    ("drop=0.02,garble=0.02", 0.95),
    ("drop=0.05", 0.90),
)
#: The line of the WH checks (part 2) [issue 24: 26 false SyncErrors in 2,000 checks there].
SYNC_CHECK_FAULTS = "drop=0.05"
#: The arm moves by a small MJ every this many checks, so the checks see other poses.
CHECKS_PER_POSE = 100


class _MotionLines(logging.Handler):
    """Counts the motion lines the drive unit runs (its "runs" debug record)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.msg.startswith("%s: runs") and len(record.args) >= 2:
            raw = record.args[1]
            text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
            spec = COMMANDS.get(text.strip()[:2])
            if spec is not None and spec.motion:
                self.lines.append(text.strip())


class _Counted:
    """Counts what the driver was asked to move and the SyncErrors it raised, each
    judged against the emulator's own pose (patched onto :class:`MovemasterArm` while a
    measurement runs)."""

    def __init__(self) -> None:
        self.motions = 0
        self.sync_errors = 0
        self.false_sync_errors = 0

    def __enter__(self) -> _Counted:
        self._motion, self._check = MovemasterArm._motion, MovemasterArm._check_sync
        counted, motion, check = self, self._motion, self._check

        def counting(arm, line, *a, **kw):  # type: ignore[no-untyped-def]
            counted.motions += 1
            return motion(arm, line, *a, **kw)

        def judged(arm, joints, **kw):  # type: ignore[no-untyped-def]
            try:
                return check(arm, joints, **kw)
            except SyncError:
                counted.sync_errors += 1
                truth = _emulator_pose(arm)
                if truth is not None and arm._matches(Pose(*truth), joints):
                    counted.false_sync_errors += 1
                raise

        MovemasterArm._motion = counting  # type: ignore[method-assign]
        MovemasterArm._check_sync = judged  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        MovemasterArm._motion = self._motion  # type: ignore[method-assign]
        MovemasterArm._check_sync = self._check  # type: ignore[method-assign]


def _emulator_pose(arm: MovemasterArm) -> tuple[float, ...] | None:
    """What the emulator's WH would say now (the forward kinematics of its joint count),
    from the controller behind the arm's ``rvm2sim://`` port; None if there is none."""
    controller = getattr(getattr(arm.transport, "_ser", None), "controller", None)  # the bench reaches in
    return None if controller is None else tuple(controller.pose)


class _UnitLog:
    """The drive unit's log counted while a measurement runs (not printed)."""

    def __enter__(self) -> _MotionLines:
        self.handler = _MotionLines()
        self.unit_log = logging.getLogger("sim_twin.unit")
        self.unit_log.addHandler(self.handler)
        self.level = self.unit_log.level
        self.unit_log.setLevel(logging.DEBUG)
        self.unit_log.propagate = False
        return self.handler

    def __exit__(self, *exc: object) -> None:
        self.unit_log.removeHandler(self.handler)
        self.unit_log.setLevel(self.level)
        self.unit_log.propagate = True


def noisy_campaign(trials: int, out: Path, faults: str) -> dict:
    """Part 1, one rate of the matrix; returns the figures."""
    with _UnitLog() as lines, _Counted() as counted:
        cfg = CampaignConfig(trials=trials, strategies=("paper",), seed=11, workers=1, faults=faults)
        t0 = time.monotonic()
        res = run_campaign(cfg, out=out, fresh=True, show_progress=False)
        wall = time.monotonic() - t0
    recs = res["records"]
    return {"faults": faults, "trials": len(recs), "success": sum(r.success for r in recs) / len(recs),
            "motions_asked": counted.motions, "motions_run": len(lines.lines),
            "resent": len(lines.lines) - counted.motions, "sync_errors": counted.sync_errors,
            "false_sync_errors": counted.false_sync_errors, "wall_s": wall,
            "failures": [r.reason[:120] for r in recs if not r.success]}


def sync_checks(n: int, faults: str = SYNC_CHECK_FAULTS, seed: int = 24) -> dict:
    """Part 2; returns the figures."""
    from sim_twin import sessions
    from sim_twin.backend import KinematicBackend
    from sim_twin.line import FaultPlan

    plan = FaultPlan.parse(f"{faults},seed={seed}")
    name = "acceptance-sync-checks"
    sessions.register(name, backend=KinematicBackend(RV_M2), faults=plan, replace=True)
    gave_up: list[str] = []
    t0 = time.monotonic()
    try:
        with _UnitLog() as lines, _Counted() as counted:
            arm = MovemasterArm(f"rvm2sim://?session={name}", reply_timeout=0.2)
            with arm:
                arm.home()
                for i in range(n):
                    if i and i % CHECKS_PER_POSE == 0:
                        sign = 1.0 if (i // CHECKS_PER_POSE) % 2 else -1.0
                        arm.move_vertical(3.0 * sign, -2.0 * sign, 1.0 * sign)
                    try:
                        arm._check_sync(arm.joints)  # what check_sync does, through the counting wrapper
                    except SyncError:
                        pass
                    except MovemasterError as exc:
                        gave_up.append(exc.args[0].splitlines()[0][:120])
    finally:
        sessions.unregister(name)
    return {"faults": faults, "checks": n, "sync_errors": counted.sync_errors,
            "false_sync_errors": counted.false_sync_errors, "gave_up": gave_up,
            "motions_asked": counted.motions, "motions_run": len(lines.lines),
            "resent": len(lines.lines) - counted.motions, "wall_s": time.monotonic() - t0}


def _journal(out: Path) -> dict[str, list[int]]:
    path = RunDir(out).journal
    if not path.exists():
        return {}
    text = path.read_text()
    lines = text.splitlines()
    if text and not text.endswith("\n"):
        lines = lines[:-1]  # cut by the kill
    got: dict[str, list[int]] = {}
    for line in lines[1:]:
        e = json.loads(line)
        got.setdefault(e["record"]["strategy"], []).append(e["record"]["index"])
    return got


def kills(n: int, trials: int, out: Path, seed: int = 5) -> dict:
    """Part 2; returns the figures."""
    rng = random.Random(seed)
    argv = [sys.executable, "-m", "tools.cli", "campaign", "--trials", str(trials), "--strategies",
            "paper,trial-and-error", "--seed", "3", "--no-plots", "--out", str(out)]
    subprocess.run([*argv, "--trials", "1", "--fresh"], cwd=ROOT, capture_output=True, check=True)
    problems: list[str] = []
    counts: list[int] = []
    for k in range(n):
        before = _journal(out)
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(2.0, 5.0))  # a couple of seconds go to starting Python and PyBullet
        proc.kill()
        proc.wait()
        after = _journal(out)
        for s, idx in after.items():
            if idx != list(range(1, len(idx) + 1)):
                problems.append(f"kill {k + 1}: {s} trials {idx[:3]}...{idx[-3:]} are not consecutive")
            if len(idx) < len(before.get(s, [])):
                problems.append(f"kill {k + 1}: {s} lost trials")
        counts.append(sum(map(len, after.values())))
    final = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    done = _journal(out)
    complete = all(done.get(s) == list(range(1, trials + 1)) for s in ("paper", "trial-and-error"))
    return {"kills": n, "trials_after_each_kill": counts, "problems": problems, "final_exit": final.returncode,
            "complete": complete}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100, help="grasps per rate of the fault matrix")
    ap.add_argument("--checks", type=int, default=2000, help="WH checks at 5 %% drop (0: skip)")
    ap.add_argument("--kills", type=int, default=10, help="SIGKILLs of a campaign (0: skip)")
    ap.add_argument("--kill-trials", type=int, default=300, help="trials of the campaign that is killed")
    ap.add_argument("--out", default="results/faults")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)  # the driver's warnings about each garbled reply are expected here
    out = Path(args.out)
    ok = True
    print(f"fault matrix: {args.trials} geometric grasps of paper through rvm2sim:// per rate")
    print(f"  {'faults':<26}{'success':>9}{'target':>8}{'SyncErrors':>12}{'false':>7}{'asked':>8}{'run':>8}"
          f"{'re-sent':>9}{'wall s':>8}")
    rows = []
    for faults, target in FAULT_MATRIX:
        a = noisy_campaign(args.trials, out / ("noisy-" + faults.replace("=", "").replace(",", "-")), faults)
        rows.append(a)
        met = a["success"] >= target and a["resent"] == 0 and a["false_sync_errors"] == 0
        ok &= met
        print(f"  {faults:<26}{a['success']:>9.1%}{target:>8.0%}{a['sync_errors']:>12}{a['false_sync_errors']:>7}"
              f"{a['motions_asked']:>8}{a['motions_run']:>8}{a['resent']:>9}{a['wall_s']:>8.0f}"
              f"{'' if met else '  NOT met'}", flush=True)
    for a in rows:
        for reason in a["failures"]:
            print(f"  failed ({a['faults']}): {reason}")
    if args.checks:
        c = sync_checks(args.checks)
        met = c["false_sync_errors"] == 0 and c["resent"] == 0
        ok &= met
        print(f"{c['checks']} WH checks of the joint count at {c['faults']} (the arm moved every {CHECKS_PER_POSE}):")
        print(f"  SyncErrors {c['sync_errors']}, false {c['false_sync_errors']} (target 0); read-outs that gave up "
              f"{len(c['gave_up'])}; motions asked {c['motions_asked']}, run {c['motions_run']}, "
              f"re-sent {c['resent']}; "
              f"{c['wall_s']:.0f} s")
        for reason in c["gave_up"][:5]:
            print(f"  gave up: {reason}")
    if args.kills:
        b = kills(args.kills, args.kill_trials, out / "killed")
        print(f"SIGKILL at random moments, {b['kills']} times, each run again with the same --out:")
        print(f"  trials in the journal after each kill: {b['trials_after_each_kill']}")
        print(f"  problems: {b['problems'] or 'none'}; the last run exited {b['final_exit']} "
              f"with every trial done: {b['complete']}")
        mid = sum(1 for c in b["trials_after_each_kill"] if c < 2 * args.kill_trials)
        print(f"  {mid} of the {b['kills']} kills came before the campaign's end")
        ok &= not b["problems"] and b["complete"] and mid == b["kills"]
    print("targets met" if ok else "targets NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
