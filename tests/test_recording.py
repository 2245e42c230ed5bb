"""Recording grasps: the chosen grasps kept as replayable sessions and videos."""

from __future__ import annotations

import cv2
import pytest

from tools.campaign.run import CampaignConfig, run_campaign
from tools.campaign.recording import parse_keep
from vision.record import load_session, session_sources


def test_keep_modes_parse_and_choose() -> None:
    from tools.campaign.recording import GraspRecorder

    assert parse_keep("failures") == ("failures", 0) and parse_keep("every:5") == ("every", 5)
    for bad in ("some", "every:0", "every:x"):
        with pytest.raises(ValueError, match="--keep"):
            parse_keep(bad)


def test_wanted_grasps(tmp_path) -> None:
    from tools.campaign.recording import GraspRecorder

    every = GraspRecorder(tmp_path / "a", "every:3")
    assert [every.wanted(i, True) for i in range(1, 7)] == [False, False, True, False, False, True]
    assert every.wanted(2, False)  # a failure is always kept
    assert not GraspRecorder(tmp_path / "b").wanted(1, True) and GraspRecorder(tmp_path / "b").wanted(1, False)
    assert GraspRecorder(tmp_path / "c", "all").wanted(1, True)


@pytest.mark.slow
def test_a_rendered_campaign_keeps_its_grasps_as_sessions_and_videos(tmp_path) -> None:
    frames = tmp_path / "frames"
    cfg = CampaignConfig(trials=2, strategies=("trial-and-error",), seed=3, cameras="rendered", workers=1,
                         record=str(frames), keep="all")
    res = run_campaign(cfg, show_progress=False)
    assert len(res["records"]) == 2
    for i in (1, 2):
        session = frames / f"trial-and-error-{i:04d}"
        meta = load_session(session)
        assert len(meta) >= 10  # every observation of the grasp
        a, b = session_sources(session)
        with a, b:
            assert a.read().image.shape == (512, 512, 3)
        video = cv2.VideoCapture(str(frames / f"trial-and-error-{i:04d}.mp4"))
        n = int(video.get(cv2.CAP_PROP_FRAME_COUNT))
        ok, frame = video.read()
        assert ok and frame.shape == (512, 1024, 3) and n > len(meta)  # both cameras side by side, plus the verdict


def test_recording_needs_rendered_frames() -> None:
    with pytest.raises(ValueError, match="--cameras rendered"):
        run_campaign(CampaignConfig(trials=1, record="/tmp/x"), show_progress=False)
