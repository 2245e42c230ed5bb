"""A campaign rides out a noisy line and interruptions without losing a finished trial:
the journal, resumption, transient faults, kills, workers dying with their parent, and
arguments refused before the first grasp."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tools.campaign.run import CampaignConfig, run_campaign
from tools.campaign.journal import CampaignJournal, JournalError
from tools.rundir import RunDir
from tools.cli import main as rvm2

ROOT = Path(__file__).resolve().parent.parent
RVM2 = [sys.executable, "-m", "tools.cli"]


def journal_lines(folder: Path) -> list[dict]:
    """The journal's complete lines (a last line cut by a kill is left out)."""
    text = RunDir(folder).journal.read_text()
    lines = text.splitlines()
    if text and not text.endswith("\n"):
        lines = lines[:-1]
    return [json.loads(line) for line in lines]


def trials_by_strategy(folder: Path) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for entry in journal_lines(folder)[1:]:
        out.setdefault(entry["record"]["strategy"], []).append(entry["record"]["index"])
    return out


def test_every_trial_is_journaled_as_it_ends_and_a_rerun_resumes(tmp_path):
    cfg = CampaignConfig(trials=4, strategies=("paper", "trial-and-error"), seed=3, backend="inprocess", workers=1)
    first = run_campaign(cfg, out=tmp_path, show_progress=False)
    lines = journal_lines(tmp_path)
    assert lines[0]["kind"] == "header" and lines[0]["config"]["seed"] == 3
    assert trials_by_strategy(tmp_path) == {"paper": [1, 2, 3, 4], "trial-and-error": [1, 2, 3, 4]}
    assert (tmp_path / "kb-paper.rvm2kb").exists()  # the base lives beside the journal, for resumption
    longer = CampaignConfig(trials=6, strategies=("paper", "trial-and-error"), seed=3, backend="inprocess", workers=1)
    second = run_campaign(longer, out=tmp_path, show_progress=False)
    assert trials_by_strategy(tmp_path) == {"paper": list(range(1, 7)), "trial-and-error": list(range(1, 7))}
    assert [r.index for r in second["records"] if r.strategy == "paper"] == list(range(1, 7))
    assert second["records"][:4] == first["records"][:4]  # the finished trials, as they were
    assert second["records"][4].used_kb  # the base learned in the first run was resumed
    assert len(second["kb_fill"]["paper"]) == 6


def test_another_configuration_is_refused_and_fresh_starts_anew(tmp_path):
    run_campaign(CampaignConfig(trials=2, strategies=("oracle",), seed=1, backend="inprocess", workers=1), out=tmp_path,
                 show_progress=False)
    with pytest.raises(JournalError, match="seed differ"):
        run_campaign(CampaignConfig(trials=2, strategies=("oracle",), seed=2, backend="inprocess", workers=1), out=tmp_path,
                     show_progress=False)
    res = run_campaign(CampaignConfig(trials=1, strategies=("oracle",), seed=2, backend="inprocess", workers=1),
                       out=tmp_path, fresh=True, show_progress=False)
    assert len(res["records"]) == 1 and trials_by_strategy(tmp_path) == {"oracle": [1]}


def test_a_line_cut_by_a_kill_is_ignored_and_the_trial_rerun(tmp_path):
    cfg = CampaignConfig(trials=3, strategies=("oracle",), seed=1, backend="inprocess", workers=1)
    run_campaign(cfg, out=tmp_path, show_progress=False)
    path = RunDir(tmp_path).journal
    text = path.read_text().splitlines(keepends=True)
    path.write_text("".join(text[:-1]) + text[-1][: len(text[-1]) // 2])  # trial 3 cut in half
    journal = CampaignJournal(tmp_path, __import__("dataclasses").asdict(cfg))
    assert journal.finished("oracle") == 2
    journal.close()
    res = run_campaign(cfg, out=tmp_path, show_progress=False)
    assert [r.index for r in res["records"]] == [1, 2, 3]
    assert trials_by_strategy(tmp_path) == {"oracle": [1, 2, 3]}


def test_a_noisy_line_costs_at_most_a_trial_not_the_campaign(tmp_path, caplog):
    cfg = CampaignConfig(trials=10, strategies=("paper",), seed=2, workers=1, faults="drop=0.01,garble=0.01")
    with caplog.at_level("WARNING"):
        res = run_campaign(cfg, out=tmp_path, show_progress=False)
    recs = res["records"]
    assert [r.index for r in recs] == list(range(1, 11)) and not res["errors"]  # every trial ran and is recorded
    assert trials_by_strategy(tmp_path) == {"paper": list(range(1, 11))}
    assert any("asking again" in m or "re-synchronis" in m or "resynchronising" in m for m in caplog.messages), \
        "the faults (1 % of reply bytes) did not bite"
    assert sum(r.success for r in recs) >= 9, [r.reason for r in recs if not r.success]


@pytest.mark.parametrize("argv, words", [
    (["--strategies", ""], "no strategy"),
    (["--strategies", "paper,paper"], "given twice"),
    (["--faults", "drop=2"], "drop"),
    (["--faults", "shake=0.1"], "unknown"),
    (["--faults", "drop=0.1", "--backend", "inprocess"], "serial backend"),
])
def test_bad_arguments_are_refused_before_the_first_grasp(argv, words, tmp_path, capsys):
    out = tmp_path / "o"
    assert rvm2(["campaign", "--trials", "2", "--out", str(out), *argv]) == 3
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert not RunDir(out).journal.exists()  # nothing ran


@pytest.mark.parametrize("argv, words", [
    (["--workers", "0"], "argument --workers: '0' is out of range"),
    (["--trials", "-2"], "argument --trials: '-2' is out of range"),
    (["--speed", "12"], "argument --speed: '12' is out of range"),
])
def test_bad_numbers_are_usage_errors_before_the_first_grasp(argv, words, tmp_path, capsys):
    out = tmp_path / "o"
    with pytest.raises(SystemExit) as info:
        rvm2(["campaign", "--trials", "2", "--out", str(out), *argv])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert not RunDir(out).journal.exists()  # nothing ran


def test_an_unwritable_out_folder_is_refused_before_the_first_grasp(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert rvm2(["campaign", "--trials", "2", "--strategies", "oracle", "--out", str(blocker / "sub")]) == 3
    assert "--out" in capsys.readouterr().err
    assert rvm2(["campaign", "--trials", "2", "--strategies", "paper", "--out", str(tmp_path / "ok"),
                 "--kb-dir", str(blocker / "kb")]) == 3
    assert "--kb-dir" in capsys.readouterr().err
    assert not RunDir(tmp_path / "ok").journal.exists()


def _start(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*RVM2, "campaign", "--trials", "30", "--strategies", "paper,trial-and-error", "--seed", "5", "--no-plots",
         "--out", str(out), *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_trials(out: Path, n: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if RunDir(out).journal.exists() and sum(map(len, trials_by_strategy(out).values())) >= n:
            return
        time.sleep(0.05)
    raise AssertionError(f"the campaign did not get to {n} trials (exit {proc.poll()})")


@pytest.mark.slow
def test_sigkill_keeps_every_finished_trial_and_a_rerun_completes(tmp_path):
    out = tmp_path / "c"
    for n in (3, 12):  # two kills at different moments, then a run to the end
        proc = _start(out, "--workers", "1")
        _wait_for_trials(out, n, proc)
        proc.kill()
        proc.wait(10)
        done = trials_by_strategy(out)
        for s, idx in done.items():
            assert idx == list(range(1, len(idx) + 1)), (s, idx)  # consecutive, no trial lost or doubled
    proc = _start(out, "--workers", "1")
    assert proc.wait(300) == 0, proc.stderr.read()[-2000:]
    assert trials_by_strategy(out) == {"paper": list(range(1, 31)), "trial-and-error": list(range(1, 31))}
    doc = json.loads((out / "campaign.json").read_text())
    assert len(doc["trials"]) == 60


def _children(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                kids.append(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").exists(), reason="reads /proc to find the worker processes")
def test_workers_die_with_a_killed_parent(tmp_path):
    out = tmp_path / "c"
    proc = _start(out, "--workers", "2")
    _wait_for_trials(out, 2, proc)
    workers = _children(proc.pid)
    assert len(workers) >= 2, workers
    proc.kill()
    proc.wait(10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), [w for w in workers if _alive(w)]


@pytest.mark.slow
def test_sigterm_ends_the_campaign_and_keeps_its_records(tmp_path):
    out = tmp_path / "c"
    proc = _start(out, "--workers", "2")
    _wait_for_trials(out, 2, proc)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 130
    assert "resume" in proc.stderr.read()
    done = trials_by_strategy(out)
    assert sum(map(len, done.values())) >= 2
    for idx in done.values():
        assert idx == list(range(1, len(idx) + 1))
    assert RunDir(out).journal.exists()
