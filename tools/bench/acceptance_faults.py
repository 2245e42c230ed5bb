"""Issue 11's acceptance on this machine: a campaign through a noisy line, and kills.

    python -m tools.bench.acceptance_faults [--trials 100] [--kills 10] [--out results/faults]

1. A geometric campaign of ``paper`` through ``rvm2sim://`` with 0.5 % of the reply
   bytes dropped and 0.5 % garbled: success, and re-sent motions counted on the
   emulator's side (every motion line the drive unit ran, from its log) against the
   motions the driver was asked for (one per ``MovemasterArm`` motion exchange).
2. A campaign killed with SIGKILL at random moments, ``--kills`` times, each time run
   again with the same ``--out``: after every kill the journal holds consecutive trials
   (none lost, none twice; a line cut by the kill is dropped), and the next run resumes
   right after the last of them; the last run finishes every trial.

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

from movemaster.commands import COMMANDS
from movemaster.driver import MovemasterArm
from tools import ROOT
from tools.campaign.run import CampaignConfig, run_campaign
from tools.rundir import RunDir

#: The issue's targets.
SUCCESS_TARGET = 0.95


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


def noisy_campaign(trials: int, out: Path) -> dict:
    """Part 1; returns the figures."""
    handler = _MotionLines()
    unit_log = logging.getLogger("sim_twin.unit")
    unit_log.addHandler(handler)
    unit_log.setLevel(logging.DEBUG)
    unit_log.propagate = False  # counted here, not printed
    asked = {"n": 0}
    real = MovemasterArm._motion

    def counting(self, line, *a, **kw):  # type: ignore[no-untyped-def]
        asked["n"] += 1
        return real(self, line, *a, **kw)

    MovemasterArm._motion = counting  # type: ignore[method-assign]
    try:
        cfg = CampaignConfig(trials=trials, strategies=("paper",), seed=11, workers=1, faults="drop=0.005,garble=0.005")
        res = run_campaign(cfg, out=out, fresh=True, show_progress=False)
    finally:
        MovemasterArm._motion = real  # type: ignore[method-assign]
        unit_log.removeHandler(handler)
        unit_log.propagate = True
    recs = res["records"]
    return {"trials": len(recs), "success": sum(r.success for r in recs) / len(recs),
            "motions_asked": asked["n"], "motions_run": len(handler.lines),
            "resent": len(handler.lines) - asked["n"],
            "failures": [r.reason[:120] for r in recs if not r.success]}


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
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--kill-trials", type=int, default=300, help="trials of the campaign that is killed")
    ap.add_argument("--out", default="results/faults")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)  # the driver's warnings about each garbled reply are expected here
    out = Path(args.out)
    a = noisy_campaign(args.trials, out / "noisy")
    print(f"noisy line (drop=0.005, garble=0.005), {a['trials']} geometric grasps of paper through rvm2sim://:")
    print(f"  success {a['success']:.1%} (target >= {SUCCESS_TARGET:.0%})")
    print(f"  motions the driver was asked for {a['motions_asked']}, motion lines the drive unit ran {a['motions_run']}: "
          f"{a['resent']} re-sent (target 0)")
    for reason in a["failures"]:
        print(f"  failed: {reason}")
    b = kills(args.kills, args.kill_trials, out / "killed")
    print(f"SIGKILL at random moments, {b['kills']} times, each run again with the same --out:")
    print(f"  trials in the journal after each kill: {b['trials_after_each_kill']}")
    print(f"  problems: {b['problems'] or 'none'}; the last run exited {b['final_exit']} "
          f"with every trial done: {b['complete']}")
    mid = sum(1 for c in b["trials_after_each_kill"] if c < 2 * args.kill_trials)
    print(f"  {mid} of the {b['kills']} kills came before the campaign's end")
    ok = a["success"] >= SUCCESS_TARGET and a["resent"] == 0 and not b["problems"] and b["complete"] and mid == b["kills"]
    print("targets met" if ok else "targets NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
