"""python -m tools.sweep.compare: the strategies report from a sweep, and issue 9's goals read
from its rows."""

from __future__ import annotations

from pathlib import Path

from kb.strategies import memory_names
from tools.sweep import compare


def _row(strategy: str, events: str = "none", **figures: float | None) -> dict:
    return {"status": "done", "strategy": strategy, "events": events, **figures}


def test_the_goals_are_checked_per_memory_and_the_best_is_named() -> None:
    rows = [
        _row("oracle", late_vs_oracle=1.0),
        _row("paper", late_vs_oracle=2.3, recall_only_late=0.0, error_after_recall_px=16.0, curve_at_50=2.4, failed=0),
        _row("kalman", late_vs_oracle=1.1, recall_only_late=0.9, error_after_recall_px=1.0, curve_at_50=1.4, failed=1),
        _row("kalman", "camera1.yaw+5@100", **{"recovery:camera1.yaw+5@100": 8.0}, failed=0),
        _row("paper", "camera1.yaw+5@100", **{"recovery:camera1.yaw+5@100": None}, failed=0),
    ]
    table, best = compare.goals_table(rows)
    lines = {line.split(" | ")[0].strip("| "): line for line in table.splitlines()[2:]}
    assert best == "kalman" and "oracle" not in lines
    assert "1.100 ✓" in lines["kalman"] and "90% ✓" in lines["kalman"] and "8.0 ✓" in lines["kalman"]
    assert lines["kalman"].rstrip(" |").endswith("1 ✗")  # a failed grasp misses "no failed grasp anywhere"
    assert "2.300 ✗" in lines["paper"] and "0% ✗" in lines["paper"] and "not back in 1 of 1 seeds ✗" in lines["paper"]


def test_the_report_holds_every_strategy_the_table_and_the_plots(tmp_path: Path) -> None:
    sweep = tmp_path / "mini.toml"
    sweep.write_text('trials = 2\nstrategies = ["paper", "oracle"]\nevents = [[], ["camera1.yaw+5@2"]]\n', encoding="utf-8")
    out, doc = tmp_path / "out", tmp_path / "docs" / "strategies.md"
    assert compare.main(["--sweep", str(sweep), "--out", str(out), "--doc", str(doc), "--workers", "1"]) == 0
    text = doc.read_text(encoding="utf-8")
    assert "| paper | default | none | 1/1 |" in text and "| paper | default | camera1.yaw+5@2 | 1/1 |" in text
    for name in memory_names():
        assert f"### `{name}`" in text
    assert "Jägersand" in text and "Ritter" in text  # each memory's source, from its module
    assert (tmp_path / "docs" / "strategies" / "learning_curves.png").read_bytes()[:4] == b"\x89PNG"
    assert "![learning_curves](strategies/learning_curves.png)" in text
    again = compare.main(["--no-run", "--sweep", str(sweep), "--out", str(out), "--doc", str(doc)])
    assert again == 0 and doc.read_text(encoding="utf-8") == text  # the same sweep, the same report
