"""Benchmark of the driver's per-command cost: ``python -m tools.bench.driver``.

Rows (targets from issue 2):

* WH round trip through ``MovemasterArm.where()`` over ``rvm2sim://`` without wire-time
  emulation: median under 100 us;
* the same over the pseudo-terminal virtual port (emulator thread in this process, and
  ``rvm2 virtual-port`` in another process): median under 500 us;
* with 9600-baud wire emulation (``rvm2sim://?clock=real&wire=1``): the measured round
  trip against the computed wire time of the command and its reply, within 5 %.

Also shown for reference: the bare transport query, and a whole MJ exchange (MJ, ER
barrier, WH cross-check) on the simulated clock.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from movemaster.driver import MovemasterArm
from movemaster.model import RV_M2
from tools import ROOT

#: Targets of issue 2.
TARGET_URL_US = 100.0
TARGET_PTY_US = 500.0
TARGET_WIRE_REL = 0.05


@dataclass
class Row:
    name: str
    median_us: float
    p90_us: float
    n: int
    target: str = ""
    ok: bool | None = None


def _time(call: Callable[[], object], n: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        call()
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        call()
        out.append((time.perf_counter_ns() - t0) / 1000.0)
    return out


def _row(name: str, samples: list[float], target_us: float | None = None) -> Row:
    samples = sorted(samples)
    med = statistics.median(samples)
    p90 = samples[int(0.9 * (len(samples) - 1))]
    if target_us is None:
        return Row(name, med, p90, len(samples))
    return Row(name, med, p90, len(samples), f"< {target_us:g} us", med < target_us)


def _homed(port: str) -> MovemasterArm:
    arm = MovemasterArm(port)
    arm.connect()
    arm.home()
    return arm


def bench_url(n: int) -> list[Row]:
    arm = _homed("rvm2sim://")
    try:
        rows = [_row("WH via where(), rvm2sim:// (no wire)", _time(arm.where, n, n // 10), TARGET_URL_US)]
        rows.append(_row("  bare LineTransport.query('WH')", _time(lambda: arm.transport.query("WH"), n, n // 10)))
        rows.append(_row("  ER via error_status()", _time(arm.error_status, n, n // 10)))
        sign = [1.0]

        def mj() -> None:
            arm.move_joints((sign[0], 0.0, 0.0, 0.0, 0.0))
            sign[0] = -sign[0]

        rows.append(_row("  MJ exchange (MJ, ER, WH), sim clock", _time(mj, max(10, n // 5), 5)))
        return rows
    finally:
        arm.close()


@contextmanager
def _pty_in_process() -> Iterator[str]:
    from movemaster.clock import SimulatedClock
    from sim_twin import VirtualController
    from sim_twin.pty_port import PtyPort

    with PtyPort(VirtualController(clock=SimulatedClock()), close_controller=True) as port:
        yield port.path


@contextmanager
def _pty_other_process() -> Iterator[str]:
    cmd = [sys.executable, "-m", "tools.cli", "virtual-port"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            cwd=ROOT)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        if not path:
            raise RuntimeError(f"`rvm2 virtual-port` printed no device path (exit {proc.poll()})")
        yield path
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def bench_pty(n: int) -> list[Row]:
    rows = []
    for label, ctx in (("emulator thread", _pty_in_process), ("`rvm2 virtual-port` process", _pty_other_process)):
        try:
            with ctx() as path:
                arm = _homed(path)
                try:
                    name = f"WH via where(), pty, {label}"
                    rows.append(_row(name, _time(arm.where, n, n // 10), TARGET_PTY_US))
                finally:
                    arm.close()
        except Exception as exc:  # noqa: BLE001 - report and go on with the other rows
            rows.append(Row(f"WH via where(), pty, {label}: not run ({exc})", float("nan"), float("nan"), 0))
    return rows


def bench_wire(n: int) -> list[Row]:
    arm = _homed("rvm2sim://?clock=real&wire=1")
    try:
        reply = arm.transport.query("WH")
        chars = len("WH") + len(arm.transport.settings.line_end) + len(reply) + 2  # + CR LF
        computed_us = RV_M2.serial.wire_seconds(chars) * 1e6
        samples = _time(arm.where, n, 2)
        med = statistics.median(samples)
        rel = (med - computed_us) / computed_us
        row = _row(f"WH via where(), 9600 7E2 wire ({chars} chars, computed {computed_us / 1000:.2f} ms)", samples)
        row.target = f"within {TARGET_WIRE_REL:.0%}: {rel:+.1%}"
        row.ok = abs(rel) <= TARGET_WIRE_REL
        return [row]
    finally:
        arm.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench.driver", description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=2000, help="round trips per fast row (default 2000)")
    parser.add_argument("--wire-n", type=int, default=40, help="round trips with wire emulation (default 40)")
    parser.add_argument("--strict", action="store_true", help="exit 1 if a target is missed")
    args = parser.parse_args(argv)
    try:
        import sim_twin  # noqa: F401  (registers rvm2sim://)
    except ImportError as exc:
        print(f"the virtual controller is missing ({exc}); nothing to measure", file=sys.stderr)
        return 1

    rows = bench_url(args.n) + bench_pty(max(100, args.n // 4)) + bench_wire(args.wire_n)
    width = max(len(r.name) for r in rows)
    print(f"{'':{width}}  {'median':>10}  {'p90':>10}  {'n':>5}  target")
    for r in rows:
        verdict = "" if r.ok is None else ("  ok" if r.ok else "  MISSED")
        print(f"{r.name:{width}}  {r.median_us:8.1f}us  {r.p90_us:8.1f}us  {r.n:5d}  {r.target}{verdict}")
    missed = [r for r in rows if r.ok is False]
    return 1 if (args.strict and missed) else 0


if __name__ == "__main__":
    sys.exit(main())
