"""Sweeps: one campaign per cell of a matrix of strategies, scenes, events and seeds.

A sweep file (TOML, read with :mod:`movemaster.tomlconf`; its cells: :mod:`tools.sweep.spec`)
names the matrix::

    trials = 200
    cameras = "geometric"            # or "rendered"
    strategies = ["paper", "trial-and-error", "oracle"]
    scenes = ["default", "realistic.toml"]   # files beside the sweep file, or in sim_twin/scenes
    events = [[], ["camera1.yaw+5@100"]]     # each entry: the events of one cell ([] none)
    seeds = [1, 2, 3]

Every cell (one strategy, one scene, one list of events, one seed) runs as its own
campaign (:func:`tools.campaign.run.run_campaign`) in ``DIR/<cell>``, with its own journal:

* each cell's ``campaign.json`` is written (atomically) as the cell finishes; a cell
  whose ``campaign.json`` holds its configuration and every trial is done and skipped
  when the sweep runs again;
* a cell killed mid-way resumes from its journal (``campaign.jsonl``), so a killed sweep
  loses at most the trials in progress;
* a cell that fails is recorded with its error (``DIR/<cell>/error.json`` and the
  summary) and does not stop the others; the next run tries it again.

Cells run in parallel local processes (:class:`tools.processes.ProcessRunner`, one per
core by default; each dies with the sweep), or on a Dask cluster (``engine="dask"``, the
optional ``cluster`` extra; ``DIR`` must then be on a filesystem the workers share, as on
most clusters, for journals and resumption; the results also come back to this process). The summary
(:mod:`tools.sweep.report`): ``summary.csv`` (one row per cell), ``summary.md`` (the mean
and a 95 % interval over seeds of each figure) and the comparison plots.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from kb.atomicfile import write_atomic
from kb.records import json_default, record_from_dict
from tools.campaign.run import CampaignConfig, run_campaign
from tools.campaign.journal import RESUMABLE_KEYS
from tools.processes import Job, JobOutcome, Post, ProcessRunner
from tools.rundir import SweepDir, check_writable
from tools.sweep.report import write_summary
from tools.sweep.spec import Cell, cells_of, load_sweep

log = logging.getLogger(__name__)

#: What ``pip install`` brings the Dask engine with.
CLUSTER_EXTRA = "cluster"
#: The local Dask cluster listens on this machine only.
LOOPBACK = "127.0.0.1"
#: Where the dashboard is served when asked for (``--dashboard``): Dask's usual port, loopback only.
DASHBOARD_ADDRESS = f"{LOOPBACK}:8787"
#: Dask's scheduler and workers always start an HTTP server (``dashboard_address=None``
#: still served the dashboard and /info on port 8787, unauthenticated): without a
#: dashboard asked for, they serve no routes at all, on a free loopback port.
NO_HTTP_ROUTES = {"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}


# -- one cell ------------------------------------------------------------------------------------
def _same_config(stored: dict, cfg: CampaignConfig) -> bool:
    want = json.loads(json.dumps(dataclasses.asdict(cfg), default=json_default))
    keys = (set(stored) | set(want)) - (RESUMABLE_KEYS - {"trials"})
    return all(stored.get(k) == want.get(k) for k in keys)


def cell_done(cell: Cell, out: Path) -> bool:
    """True if ``out/<cell>/campaign.json`` holds this cell's configuration and all its trials."""
    try:
        records, doc = SweepDir(out).cell(cell.name).read_result()
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return _same_config(doc.get("config", {}), cell.config) and len(records) == cell.config.trials and not doc.get("errors")


class JournalCounter:
    """Finished trials in each cell's journal (for the progress bar), reading only what
    was appended since the last look."""

    def __init__(self, out: Path) -> None:
        self.out = SweepDir(out)
        self.seen: dict[str, tuple[int, int]] = {}  # cell -> (bytes read, lines)

    def trials(self, cell: str) -> int:
        path = self.out.cell(cell).journal
        read, lines = self.seen.get(cell, (0, 0))
        try:
            size = path.stat().st_size
            if size < read:  # a fresh journal
                read, lines = 0, 0
            if size > read:
                with open(path, "rb") as fh:
                    fh.seek(read)
                    chunk = fh.read(size - read)
                lines += chunk.count(b"\n")
                read += len(chunk)
                self.seen[cell] = (read, lines)
        except OSError:
            return 0
        return max(0, lines - 1)  # the header


def write_cell(out: Path, cell_name_: str, doc: dict) -> Path:
    """The cell's ``campaign.json`` and ``campaign.csv`` from its result document (atomic)."""
    folder = SweepDir(out).cell(cell_name_)
    records = [record_from_dict(t) for t in doc["trials"]]
    folder.write_result(records, {k: v for k, v in doc.items() if k != "trials"})
    folder.error.unlink(missing_ok=True)
    return folder.result


def run_cell(cell: Cell, out: str, fresh: bool = False) -> dict:
    """Run one cell's campaign in ``out/<cell>`` (resuming its journal unless ``fresh``)
    and write its ``campaign.json``; never raises: ``{"cell", "ok", "doc" | "error"}``.
    This is what a worker runs, locally or on a Dask cluster."""
    folder = SweepDir(out).cell(cell.name)
    t0 = time.perf_counter()
    try:
        if fresh:
            folder.result.unlink(missing_ok=True)
        result = run_campaign(cell.config, out=folder.path, fresh=fresh, show_progress=False)
        records = result.pop("records")
        doc = json.loads(json.dumps({**result, "trials": [r.to_dict() for r in records]}, default=json_default))
        if result["errors"]:
            return {"cell": cell.name, "ok": False, "error": "; ".join(f"{s}: {e}" for s, e in result["errors"].items()),
                    "traceback": "", "wall_s": time.perf_counter() - t0}
        write_cell(Path(out), cell.name, doc)
        return {"cell": cell.name, "ok": True, "doc": doc, "wall_s": time.perf_counter() - t0}
    except Exception as exc:  # noqa: BLE001 - a failed cell is a result; the others go on
        return {"cell": cell.name, "ok": False, "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(), "wall_s": time.perf_counter() - t0}


def record_failure(out: Path, result: dict) -> None:
    """The failed cell's ``error.json``."""
    fields = {k: result.get(k) for k in ("cell", "error", "traceback", "wall_s")}
    SweepDir(out).cell(result["cell"]).write_error(json.dumps(fields, indent=1))


# -- engines -------------------------------------------------------------------------------------
OnResult = Callable[[dict], None]


def _cell_job(post: Post, cell: Cell, out: str, fresh: bool) -> dict:
    """A local worker process's job: one cell (its result says how it went)."""
    return run_cell(cell, out, fresh)


class LocalEngine:
    """Cells in local processes (:class:`ProcessRunner`), ``workers`` at a time: one
    process per cell (a crash costs that cell only), each killed with the sweep."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)

    def run(self, cells: list[Cell], out: Path, fresh: bool, on_result: OnResult, tick: Callable[[], None]) -> None:
        def ended(outcome: JobOutcome) -> None:
            on_result(outcome.value if outcome.ok else
                      {"cell": outcome.key, "ok": False, "error": outcome.error, "traceback": outcome.traceback, "wall_s": None})

        jobs = [Job(cell.name, _cell_job, (cell, str(out), fresh)) for cell in cells]
        ProcessRunner(self.workers, name="sweep").run(jobs, ended, tick=tick)


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise RuntimeError(f"the dask engine needs Dask's distributed, the optional '{CLUSTER_EXTRA}' extra: "
                           f"pip install -e '.[{CLUSTER_EXTRA}]' (or pip install 'rvm2-kb[{CLUSTER_EXTRA}]')") from exc
    return distributed


class DaskEngine:
    """Cells as tasks of a Dask cluster: the scheduler at ``scheduler``, or a local cluster
    of ``workers`` single-threaded worker processes on the loopback interface, with no
    HTTP routes served unless ``dashboard`` (then the dashboard on
    :data:`DASHBOARD_ADDRESS`). Needs the ``cluster`` extra."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None, dashboard: bool = False) -> None:
        self.distributed = _import_distributed()
        self.scheduler = scheduler
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.dashboard = dashboard

    def _client(self) -> tuple[Any, Any]:
        d = self.distributed
        if self.scheduler:
            return d.Client(self.scheduler), None
        cluster = self.local_cluster()
        return d.Client(cluster), cluster

    def local_cluster(self) -> Any:
        """The local cluster: loopback only; the dashboard only if asked for."""
        import dask

        d = self.distributed
        common = {"n_workers": self.workers, "threads_per_worker": 1, "processes": True, "host": LOOPBACK}
        if self.dashboard:
            return d.LocalCluster(**common, dashboard_address=DASHBOARD_ADDRESS)
        with dask.config.set(NO_HTTP_ROUTES):  # read as the scheduler and the workers start
            return d.LocalCluster(**common, dashboard_address=None, scheduler_kwargs={"dashboard_address": f"{LOOPBACK}:0"})

    def run(self, cells: list[Cell], out: Path, fresh: bool, on_result: OnResult, tick: Callable[[], None]) -> None:
        d = self.distributed
        client, cluster = self._client()
        futures: dict[Any, Cell] = {}
        try:
            for cell in cells:
                futures[client.submit(run_cell, cell, str(out), fresh, key=f"cell-{cell.name}-{os.getpid()}-{time.time_ns()}",
                                      pure=False)] = cell
            completed = d.as_completed(list(futures))
            left = len(futures)
            while left:
                batch = completed.next_batch(block=False)
                for fut in batch:
                    left -= 1
                    cell = futures[fut]
                    try:
                        on_result(fut.result())
                    except Exception as exc:  # noqa: BLE001 - a lost worker fails its cell only
                        on_result({"cell": cell.name, "ok": False, "error": f"{type(exc).__name__}: {exc}",
                                   "traceback": "", "wall_s": None})
                if not batch:
                    time.sleep(0.2)
                tick()
        finally:
            for fut in futures:
                fut.cancel()
            client.close()
            if cluster is not None:
                cluster.close()


# -- the sweep -----------------------------------------------------------------------------------
class SweepProgress:
    """One line on a terminal: cells done of all, grasps done of all, the rate."""

    def __init__(self, cells: int, grasps: int, stream: Any = sys.stderr) -> None:
        self.cells, self.grasps, self.stream = cells, grasps, stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.t0 = time.perf_counter()
        self.start_grasps: int | None = None

    def show(self, cells_done: int, failed: int, grasps_done: int, force: bool = False) -> None:
        if self.start_grasps is None:
            self.start_grasps = grasps_done
        if not self.tty and not force:
            return
        frac = grasps_done / self.grasps if self.grasps else 1.0
        rate = (grasps_done - self.start_grasps) / max(time.perf_counter() - self.t0, 1e-9)
        bar = "#" * int(30 * frac)
        text = (f"[{bar:<30}] cells {cells_done}/{self.cells}" + (f" ({failed} failed)" if failed else "")
                + f"  grasps {grasps_done}/{self.grasps}  {rate:5.1f} grasps/s")
        self.stream.write(("\r" + text) if self.tty else text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def make_engine(engine: str, workers: int | None = None, scheduler: str | None = None,
                dashboard: bool = False) -> LocalEngine | DaskEngine:
    if engine == "local":
        if scheduler:
            raise ValueError("--scheduler is for --engine dask")
        if dashboard:
            raise ValueError("--dashboard is for --engine dask")
        return LocalEngine(workers)
    if engine == "dask":
        if dashboard and scheduler:
            raise ValueError("--dashboard serves a local cluster's dashboard; a scheduler given with --scheduler serves its own")
        return DaskEngine(scheduler, workers, dashboard)
    raise ValueError(f"engine {engine!r} is not 'local' or 'dask'")


def run_sweep(path: str | Path, out: str | Path, *, engine: str = "local", workers: int | None = None,
              scheduler: str | None = None, fresh: bool = False, plots: bool = True, show_progress: bool = True,
              stream: Any = sys.stderr, dashboard: bool = False) -> dict:
    """Run every cell of the sweep file ``path`` that is not done in ``out``; then the
    summary (:func:`tools.sweep.report.write_summary`). Returns ``{"cells", "ran", "skipped",
    "failed": {cell: error}, "summary", "paths"}``."""
    path = Path(path)
    spec = load_sweep(path)
    cells = cells_of(spec, path.parent)
    out = Path(out)
    check_writable(out, "--out")
    runner = make_engine(engine, workers, scheduler, dashboard)
    write_atomic(SweepDir(out).sweep_file, path.read_text(encoding="utf-8"))
    done = set() if fresh else {c.name for c in cells if cell_done(c, out)}
    todo = [c for c in cells if c.name not in done]
    log.info("sweep %s: %d cells, %d done, %d to run (%s engine)", path, len(cells), len(done), len(todo), runner.name)
    failed: dict[str, str] = {}
    finished: set[str] = set(done)
    bar = SweepProgress(len(cells), len(cells) * spec.trials, stream) if show_progress else None
    journals = JournalCounter(out)
    last = [0.0]

    def grasps() -> int:
        return sum(spec.trials if c.name in finished else journals.trials(c.name) for c in cells)

    def tick() -> None:
        if bar is not None and time.perf_counter() - last[0] > 0.5:
            last[0] = time.perf_counter()
            bar.show(len(finished), len(failed), grasps())

    def on_result(res: dict) -> None:
        name = res["cell"]
        if res["ok"]:
            if not SweepDir(out).cell(name).result.exists():  # a cluster worker without our filesystem
                write_cell(out, name, res["doc"])
            finished.add(name)
            failed.pop(name, None)
        else:
            failed[name] = res["error"]
            record_failure(out, res)
            log.error("cell %s failed: %s", name, res["error"])
        if bar is not None:
            bar.show(len(finished), len(failed), grasps(), force=not bar.tty)

    try:
        if todo:
            runner.run(todo, out, fresh, on_result, tick)
    finally:
        if bar is not None:
            bar.show(len(finished), len(failed), grasps(), force=bar.tty)
            bar.close()
    summary, paths = write_summary(cells, out, plots=plots, errors=failed)
    return {"cells": [c.name for c in cells], "ran": [c.name for c in todo], "skipped": sorted(done),
            "failed": failed, "summary": summary, "paths": paths}


__all__ = ["DaskEngine", "JournalCounter", "LocalEngine", "cell_done", "make_engine", "run_cell", "run_sweep"]
