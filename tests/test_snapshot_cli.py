"""``rvm2 snapshot``: both turret cameras rendered, detections against ground truth."""

from __future__ import annotations

import math
import re

import cv2

from tools.cli import main as rvm2


def test_snapshot_writes_both_cameras_with_detections_near_the_truth(tmp_path, capsys):
    assert rvm2(["snapshot", "--out", str(tmp_path), "--seed", "3"]) == 0
    out = capsys.readouterr().out
    for name in ("camera1", "camera2"):
        for suffix in ("", "_annotated"):
            img = cv2.imread(str(tmp_path / f"{name}{suffix}.png"))
            assert img is not None and img.shape == (512, 512, 3)
    pairs = re.findall(r"(gripper|object) det \(([\d.]+),([\d.]+)\) truth \(([\d.]+),([\d.]+)\)", out)
    assert len(pairs) == 4  # both targets in both cameras
    for target, du, dv, tu, tv in pairs:
        # The gripper against the image-of-sphere centre; the object's blob against the
        # projection of its centre (a cylinder's blob centroid lies near, not on it).
        limit = 0.5 if target == "gripper" else 1.5
        assert math.dist((float(du), float(dv)), (float(tu), float(tv))) < limit, (target, du, dv, tu, tv)
    assert (tmp_path / "truth.txt").read_text().startswith("scene ")


def test_snapshot_refuses_bad_joints(tmp_path, capsys):
    assert rvm2(["snapshot", "--out", str(tmp_path), "--joints", "0,0,0"]) == 2
    assert "five" in capsys.readouterr().err
