"""The commands' other outputs: never written through a symbolic link, and checked
before the work (issue 24)."""

from __future__ import annotations

from pathlib import Path

from tools.cli import main as rvm2


def test_fit_timing_refuses_a_linked_out_before_the_probe_moves_the_arm(tmp_path: Path, capsys) -> None:
    victim = tmp_path / "victim.toml"
    victim.write_text("keep me\n")
    out = tmp_path / "fit.toml"
    out.symlink_to(victim)
    assert rvm2(["fit-timing", "--out", str(out), "--probe", "rvm2sim://"]) == 3
    err = capsys.readouterr().err
    assert "--out" in err and "symbolic link" in err and "Traceback" not in err
    assert victim.read_text() == "keep me\n" and not (tmp_path / "fit-probe.jsonl").exists()  # no probe ran


def test_snapshot_images_are_not_written_through_a_link(tmp_path: Path, capsys) -> None:
    victim = tmp_path / "victim.png"
    victim.write_bytes(b"keep me")
    out = tmp_path / "snap"
    out.mkdir()
    (out / "camera1.png").symlink_to(victim)
    assert rvm2(["snapshot", "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "symbolic link" in err and "camera1.png" in err and "Traceback" not in err
    assert victim.read_bytes() == b"keep me"
