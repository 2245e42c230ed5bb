"""Campaign records: windows, ratios, recovery, files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kb.records import FIELDS, TrialRecord, moving_average, read_json, recovery, summarize, write_csv, write_json


def rec(strategy, i, motions, success=True, secs=10.0):
    return TrialRecord(strategy, i, success, motions, 3 if strategy != "paper" else 0, strategy == "paper", 5.0, 1.0, 1.2, secs)


def test_moving_average_is_trailing():
    assert np.allclose(moving_average([2, 4, 6, 8], 2), [2, 3, 5, 7])
    assert moving_average([], 3).size == 0


def test_summary_windows_and_ratio():
    recs = [rec("paper", i, 6 if i <= 50 else 2, secs=8 if i > 150 else 20) for i in range(1, 201)]
    recs += [rec("trial-and-error", i, 9, secs=24) for i in range(1, 201)]
    s = summarize(recs, early=(1, 50), late=(151, 200))
    assert s["strategies"]["paper"]["early"]["approach_motions"] == 6
    assert s["strategies"]["paper"]["late"]["approach_motions"] == 2
    assert s["late_motion_ratio"] == pytest.approx(2 / 9)
    assert s["late_seconds_ratio"] == pytest.approx(8 / 24)


def test_recovery_finds_the_trial_it_is_back():
    motions = [2] * 99 + [8, 7, 6, 5, 4, 3] + [2] * 60
    recs = [rec("paper", i + 1, m) for i, m in enumerate(motions)]
    r = recovery(recs, 100, baseline=20, within=40, factor=1.25, smooth=10)
    assert r["baseline_motions"] == 2 and r["recovered_within"] and r["failures_after_event"] == 0
    assert r["back_at_trial"] is not None and 100 < r["back_at_trial"] < 140
    never = recovery([rec("paper", i + 1, 2 if i < 99 else 9) for i in range(160)], 100)
    assert never["back_at_trial"] is None and not never["recovered_within"]


def test_json_and_csv_have_the_required_keys(tmp_path):
    recs = [rec("paper", 1, 4), rec("trial-and-error", 1, 9, success=False)]
    write_json(tmp_path / "c.json", recs, {"meta": {"seed": 1}})
    doc = json.loads((tmp_path / "c.json").read_text())
    required = {"strategy", "index", "success", "approach_motions", "test_motions", "used_kb", "first_error_px", "final_error_px", "final_error_mm", "sim_seconds"}
    assert all(required <= set(t) for t in doc["trials"])
    back, rest = read_json(tmp_path / "c.json")
    assert back == recs and rest["meta"] == {"seed": 1}
    write_csv(tmp_path / "c.csv", recs)
    lines = (tmp_path / "c.csv").read_text().splitlines()
    assert lines[0].split(",") == FIELDS and len(lines) == 3
