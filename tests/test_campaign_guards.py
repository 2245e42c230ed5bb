"""Faults that used to get through a campaign (issue 24): two campaigns on one folder,
one strategy's error mode I beside a healthy one, outputs through symbolic links, a full
disk that named no file, an output path that failed only after the whole campaign ran."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kb.atomicfile import write_atomic
from movemaster.outfiles import OutputFileError, check_output
from movemaster.sessionlog import SessionLog
from sim_twin.line import FaultPlan
from tools.campaign import run as campaign
from tools.campaign.journal import CampaignJournal
from tools.cli import main as rvm2
from tools.rundir import RunDir

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="flock, /dev/full and forked workers")

ROOT = Path(__file__).resolve().parents[1]
#: A file even root may not open for writing (read-only sysfs attribute).
KERNEL_READ_ONLY = "/sys/kernel/notes"
QUICK = ["campaign", "--trials", "1", "--strategies", "trial-and-error", "--backend", "inprocess", "--workers", "1",
         "--no-plots"]


def _lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


def test_a_second_campaign_on_a_running_ones_folder_is_refused_and_its_journal_kept(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    first = subprocess.Popen([sys.executable, "-m", "tools.cli", "campaign", "--trials", "400", "--strategies",
                              "trial-and-error", "--backend", "inprocess", "--workers", "1", "--no-plots", "--out", str(out)],
                             cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        journal = RunDir(out).journal
        deadline = time.monotonic() + 120
        while _lines(journal) < 3 and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert first.poll() is None and _lines(journal) >= 3, "the first campaign did not get going"
        head = journal.read_bytes().split(b"\n", 1)[0]
        before = journal.stat().st_size
        for extra in ([], ["--fresh"]):  # resuming or starting anew: refused alike
            assert rvm2([*QUICK[:2], "5", *QUICK[3:], "--out", str(out), *extra]) == 3
            err = capsys.readouterr().err
            assert str(out) in err and "in use by another campaign" in err and f"pid {first.pid}" in err, err
            assert "Traceback" not in err
        assert journal.read_bytes().split(b"\n", 1)[0] == head and journal.stat().st_size >= before
        assert first.poll() is None  # the first one runs on
    finally:
        first.terminate()
        first.wait(timeout=60)
    # Once the first has ended, the folder is free (and resumes its journal).
    assert not RunDir(out).lock.exists()
    assert rvm2([*QUICK[:2], str(_lines(RunDir(out).journal)), *QUICK[3:], "--out", str(out)]) == 0


def test_one_strategys_error_mode_one_stops_it_only_and_keeps_the_instruction(tmp_path: Path, monkeypatch, capsys) -> None:
    made = campaign._make_arm

    def arm_with_mode_one_for_paper(cfg, twin, name, line_log=None):
        if "paper" not in name:
            return made(cfg, twin, name, line_log)
        return campaign.open_arm(campaign.VIRTUAL_PORT, twin.model, twin=twin, name=name,
                                 faults=FaultPlan(errmode1_after=60))  # mid-run: after homing and some motions

    monkeypatch.setattr(campaign, "_make_arm", arm_with_mode_one_for_paper)  # the workers are forked: they see it
    code = rvm2(["campaign", "--trials", "4", "--strategies", "paper,trial-and-error", "--workers", "2", "--no-plots",
                 "--out", str(tmp_path / "run")])
    captured = capsys.readouterr()
    assert code == 3
    assert "strategy paper stopped early: ControllerError" in captured.err and "power-cycle the drive unit" in captured.err
    assert "trial-and-error stopped" not in captured.err and "Traceback" not in captured.err
    assert "BrokenProcessPool" not in captured.err
    records = RunDir(tmp_path / "run").read_result()[0]
    assert len([r for r in records if r.strategy == "trial-and-error"]) == 4


@pytest.mark.parametrize("name", ["campaign.csv", "campaign.jsonl", "campaign.json", "learning_curve.png"])
def test_an_output_through_a_symbolic_link_is_refused_before_the_run(tmp_path: Path, name: str, capsys) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    out = tmp_path / "run"
    out.mkdir()
    (out / name).symlink_to(victim)
    assert rvm2([*QUICK, "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "symbolic link" in err and name in err and "Traceback" not in err
    assert victim.read_text() == "keep me\n" and (out / name).is_symlink()
    assert not any(p.name.startswith("campaign.") and p.name != name for p in out.iterdir())  # nothing ran


def test_a_session_log_through_a_symbolic_link_is_refused_before_the_run(tmp_path: Path, capsys) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    (tmp_path / "lines-trial-and-error.jsonl").symlink_to(victim)
    argv = ["campaign", "--trials", "1", "--strategies", "trial-and-error", "--workers", "1", "--no-plots",
            "--log", str(tmp_path / "lines.jsonl"), "--out", str(tmp_path / "run")]
    assert rvm2(argv) == 3
    err = capsys.readouterr().err
    assert "--log" in err and "symbolic link" in err and "Traceback" not in err
    assert victim.read_text() == "keep me\n" and not RunDir(tmp_path / "run").journal.exists()
    with pytest.raises(OutputFileError, match="symbolic link"):  # the library refuses it too
        SessionLog(tmp_path / "lines-trial-and-error.jsonl").event("open")
    assert victim.read_text() == "keep me\n"


@pytest.mark.parametrize("where", ["/proc/rvm2-campaign.json", "missing-folder/result.json"])
def test_an_unwritable_json_path_fails_before_the_campaign_runs(tmp_path: Path, where: str, capsys) -> None:
    path = where if where.startswith("/") else str(tmp_path / where)
    t0 = time.perf_counter()
    assert rvm2([*QUICK, "--out", str(tmp_path / "run"), "--json", path]) == 3
    err = capsys.readouterr().err
    assert "--json" in err and path in err and "Traceback" not in err
    assert not RunDir(tmp_path / "run").journal.exists() and time.perf_counter() - t0 < 30


def test_a_read_only_file_is_refused_by_the_output_check(tmp_path: Path) -> None:
    if os.geteuid() == 0:  # root writes a file of mode 0444; a kernel file it may not write stands in
        if not Path(KERNEL_READ_ONLY).exists():
            pytest.skip(f"root passes permission bits and {KERNEL_READ_ONLY} is not here")
        with pytest.raises(ValueError, match=f"--json {KERNEL_READ_ONLY}: the file cannot be written"):
            check_output(KERNEL_READ_ONLY, "--json")
        return
    ro = tmp_path / "ro.json"
    ro.write_text("{}")
    ro.chmod(0o444)
    with pytest.raises(ValueError, match="the file cannot be written"):
        check_output(ro, "--json")


def test_a_full_disk_names_the_file(tmp_path: Path, monkeypatch) -> None:
    journal = CampaignJournal(tmp_path, {"trials": 1})
    journal._fh = open("/dev/full", "w", encoding="utf-8")  # noqa: SIM115 - every write: ENOSPC
    with pytest.raises(OSError) as info:
        journal.note_learning("paper", {"x": 1})
    assert info.value.errno == errno.ENOSPC and str(journal.path) in str(info.value)
    journal._fh = None

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    target = tmp_path / "campaign.json"
    with pytest.raises(OSError) as info:
        write_atomic(target, "{}")
    assert info.value.errno == errno.ENOSPC and str(target) in str(info.value) and not target.exists()
    assert not list(tmp_path.glob("campaign.json.*.tmp"))
