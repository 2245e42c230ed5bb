"""rvm2 sweep: the sweep file, cells as campaigns in parallel processes, skipping and
resuming, failed cells, the summary, and the Dask engine on a local cluster."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kb.records import read_json
from movemaster.tomlconf import ConfigError
from tools.sweep import run as sweep
from tools.cli import main as rvm2
from tools.sweep.run import make_engine, run_sweep
from tools.sweep.spec import MAX_NAME, cell_name, cells_of, load_sweep

ROOT = Path(__file__).resolve().parent.parent
MINI = """
trials = 3
strategies = ["paper", "oracle"]
events = [[], ["camera1.yaw+5@2"]]
seeds = [1, 2]
"""


def _sweep_file(tmp_path: Path, text: str = MINI, name: str = "mini.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _records(out: Path, cell: str) -> list[dict]:
    recs, _ = read_json(out / cell / "campaign.json")
    return [{**r.to_dict(), "wall_seconds": None} for r in recs]


def test_the_sweep_file_names_the_matrix_and_bad_ones_are_refused(tmp_path: Path) -> None:
    spec = load_sweep(_sweep_file(tmp_path))
    cells = cells_of(spec, tmp_path)
    assert len(cells) == 2 * 2 * 2
    assert len({c.name for c in cells}) == 8 and all("/" not in c.name and "@" not in c.name for c in cells)
    assert {c.config.strategies for c in cells} == {("paper",), ("oracle",)}
    assert {c.events for c in cells} == {(), ("camera1.yaw+5@2",)}
    assert load_sweep(ROOT / "sweeps" / "strategies.toml").strategies == ("paper", "trial-and-error", "oracle")
    assert len(cells_of(load_sweep(ROOT / "sweeps" / "strategies.toml"), ROOT / "sweeps")) == 18
    for text, words in (
        ("trails = 3\n", ["trails"]),
        ("trials = 0\n", ["trials"]),
        ('cameras = "thermal"\n', ["cameras"]),
        ('strategies = ["paper", "magic"]\n', ["magic"]),
        ('events = [["camera1.yaw+5"]]\n', ["names no trial"]),
        ('scenes = ["nowhere.toml"]\n', ["nowhere.toml"]),
        ("seeds = [1, 1]\n", ["seeds"]),
    ):
        path = _sweep_file(tmp_path, text, "bad.toml")
        with pytest.raises(ConfigError) as err:
            cells_of(load_sweep(path), tmp_path)
        assert all(w in str(err.value) for w in words), str(err.value)
    assert len(cell_name("paper", "default", [f"camera1.yaw+{i}@{i + 2}" for i in range(20)], 1)) <= MAX_NAME


def test_a_local_sweep_runs_every_cell_skips_them_after_and_summarises(tmp_path: Path) -> None:
    path, out = _sweep_file(tmp_path), tmp_path / "out"
    progress = io.StringIO()
    res = run_sweep(path, out, workers=2, stream=progress)
    assert len(res["ran"]) == 8 and not res["failed"] and not res["skipped"]
    lines = progress.getvalue().splitlines()  # not a terminal: a line per finished cell
    assert len(lines) == 8 and "cells 8/8" in lines[-1] and "grasps 24/24" in lines[-1]
    for cell in res["cells"]:
        assert len(_records(out, cell)) == 3
    rows = list(csv.DictReader((out / "summary.csv").open(encoding="utf-8")))
    assert len(rows) == 8 and {r["status"] for r in rows} == {"done"}
    paper = [r for r in rows if r["strategy"] == "paper"]
    assert all(float(r["late_vs_oracle"]) == pytest.approx(float(r["motions_late"])) for r in paper)  # the oracle: 1 motion
    assert all(int(r["memory_items"]) > 0 for r in paper)
    table = (out / "summary.md").read_text(encoding="utf-8")
    assert "| paper | default | camera1.yaw+5@2 | 2/2 |" in table and "±" in table
    assert (out / "learning_curves.png").read_bytes()[:4] == b"\x89PNG" and (out / "recovery.png").exists()
    again = run_sweep(path, out, workers=2, show_progress=False, plots=False)
    assert again["ran"] == [] and len(again["skipped"]) == 8


def test_a_failed_cell_is_recorded_and_the_others_go_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path, out = _sweep_file(tmp_path, MINI.replace("seeds = [1, 2]", "seeds = [1]")), tmp_path / "out"
    real = sweep.run_campaign

    def flaky(cfg, **kwargs):  # type: ignore[no-untyped-def]
        if cfg.strategies == ("oracle",) and cfg.events:
            raise RuntimeError("the oracle's twin broke")
        return real(cfg, **kwargs)

    monkeypatch.setattr(sweep, "run_campaign", flaky)  # the forked workers have it too
    res = run_sweep(path, out, workers=2, show_progress=False, plots=False)
    bad = cell_name("oracle", "default", ["camera1.yaw+5@2"], 1)
    assert list(res["failed"]) == [bad] and "the oracle's twin broke" in res["failed"][bad]
    assert "RuntimeError" in json.loads((out / bad / "error.json").read_text())["error"]
    assert len(res["ran"]) == 4 and all((out / c / "campaign.json").exists() for c in res["cells"] if c != bad)
    assert f"`{bad}`: failed" in (out / "summary.md").read_text(encoding="utf-8")
    monkeypatch.setattr(sweep, "run_campaign", real)
    again = run_sweep(path, out, workers=2, show_progress=False, plots=False)
    assert again["ran"] == [bad] and not again["failed"] and not (out / bad / "error.json").exists()


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            pass
    return kids


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc")
def test_a_killed_sweep_loses_no_finished_trial_and_resumes(tmp_path: Path) -> None:
    path, out = _sweep_file(tmp_path, 'trials = 40\nstrategies = ["trial-and-error", "oracle"]\n'), tmp_path / "out"
    code = f"from tools.sweep.run import run_sweep; run_sweep({str(path)!r}, {str(out)!r}, workers=2, show_progress=False)"
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = out / cell_name("trial-and-error", "default", [], 1) / "campaign.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not journal.exists() or journal.read_bytes().count(b"\n") < 6):
        time.sleep(0.1)
    workers = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert workers
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(Path(f"/proc/{w}").exists() for w in workers):
        time.sleep(0.1)
    assert not any(Path(f"/proc/{w}/status").exists() and "State:\tZ" not in Path(f"/proc/{w}/status").read_text()
                   for w in workers), "a worker outlived the killed sweep"
    before = [json.loads(line)["record"] for line in journal.read_text().splitlines()[1:] if line.endswith("}")]
    assert 5 <= len(before) < 40
    res = run_sweep(path, out, workers=2, show_progress=False, plots=False)
    assert not res["failed"]
    got = _records(out, cell_name("trial-and-error", "default", [], 1))
    assert len(got) == 40 and [r["index"] for r in got] == list(range(1, 41))
    assert [r["approach_motions"] for r in got[: len(before)]] == [r["approach_motions"] for r in before]


def test_the_dask_engine_on_a_local_cluster_gives_the_local_cells(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    path = _sweep_file(tmp_path, MINI.replace("seeds = [1, 2]", "seeds = [1]"))
    local = run_sweep(path, tmp_path / "local", workers=2, show_progress=False, plots=False)
    dask = run_sweep(path, tmp_path / "dask", engine="dask", workers=2, show_progress=False, plots=False)
    assert not local["failed"] and not dask["failed"] and sorted(dask["ran"]) == sorted(local["ran"])
    for cell in local["cells"]:
        assert _records(tmp_path / "dask", cell) == _records(tmp_path / "local", cell), cell
    assert (tmp_path / "dask" / "summary.csv").read_text() == (tmp_path / "local" / "summary.csv").read_text()


def test_a_missing_dask_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(RuntimeError, match=r"\[cluster\]"):
        make_engine("dask")
    with pytest.raises(ValueError, match="scheduler"):
        make_engine("local", scheduler="tcp://nowhere:8786")


def test_rvm2_sweep_prints_the_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _sweep_file(tmp_path, 'trials = 2\nstrategies = ["oracle"]\n')
    assert rvm2(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "1", "--no-plots"]) == 0
    printed = capsys.readouterr().out
    assert "| oracle | default | none | 1/1 |" in printed and "1 cells: 1 run now" in printed
    # --json (issue 23): the same outcome as one JSON document; the text goes to stderr.
    assert rvm2(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "1", "--no-plots", "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["ran"] == [] and doc["skipped"] == doc["cells"] and len(doc["cells"]) == 1 and doc["failed"] == {}
    assert all(Path(p).exists() for p in doc["paths"]) and "1 cells: 0 run now, 1 done before" in captured.err


def _http_status(port: int, path: str) -> int:
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as reply:
            return reply.status
    except urllib.error.HTTPError as exc:
        return exc.code


def test_the_dask_engine_serves_no_dashboard_unless_asked_and_then_on_loopback_only() -> None:
    pytest.importorskip("distributed")
    from distributed import Client

    from tools.sweep.run import DaskEngine

    cluster = DaskEngine(workers=1).local_cluster()
    try:
        http = cluster.scheduler.http_server
        assert http.address == "127.0.0.1" and http.port != 8787  # not Dask's usual port, not every interface
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        for path in ("/status", "/info/main/workers.html", "/json/identity.json", "/metrics", "/health"):
            assert _http_status(http.port, path) == 404, path  # nothing served: no dashboard, no /info
        with Client(cluster) as client:
            ports = client.run(lambda dask_worker: dask_worker.http_server.port)
            for port in ports.values():
                assert _http_status(port, "/metrics") == 404 and _http_status(port, "/health") == 404
    finally:
        cluster.close()
    cluster = DaskEngine(workers=1, dashboard=True).local_cluster()
    try:
        assert cluster.scheduler.http_server.address == "127.0.0.1"
        assert cluster.dashboard_link.startswith("http://127.0.0.1:")
    finally:
        cluster.close()


def test_a_dashboard_is_for_a_local_dask_cluster_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _sweep_file(tmp_path, 'trials = 2\nstrategies = ["oracle"]\n')
    assert rvm2(["sweep", str(path), "--out", str(tmp_path / "out"), "--dashboard"]) == 3
    assert "--dashboard is for --engine dask" in capsys.readouterr().err
    with pytest.raises(ValueError, match="its own"):
        make_engine("dask", scheduler="tcp://127.0.0.1:1", dashboard=True)
