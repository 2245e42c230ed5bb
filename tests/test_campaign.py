"""Short campaigns on the twin: every strategy, both backends, events, files, resumption,
events checked before the first grasp."""

from __future__ import annotations

import json

import pytest

from kb.knowledge_base import KnowledgeBase, KnowledgeBaseFileError
from kb.grasp_types import GraspConfig
from tools.campaign import run as campaign
from tools.campaign.run import CampaignConfig, format_table, run_campaign, write_outputs
from tools.cli import main as rvm2

REQUIRED = {"strategy", "index", "success", "approach_motions", "test_motions", "used_kb", "first_error_px", "approach_error_px", "approach_error_mm", "grasp_error_mm", "sim_seconds"}


@pytest.fixture(scope="module")
def serial_result():
    cfg = CampaignConfig(trials=12, strategies=("paper", "trial-and-error", "oracle"), seed=4, workers=1)
    return run_campaign(cfg, show_progress=False)


def test_serial_campaign_grasps_and_learns(serial_result):
    recs = serial_result["records"]
    assert len(recs) == 36
    by = {s: [r for r in recs if r.strategy == s] for s in ("paper", "trial-and-error", "oracle")}
    for rs in by.values():
        assert [r.index for r in rs] == list(range(1, 13))
        assert sum(r.success for r in rs) >= 11, [r.reason for r in rs if not r.success]
    assert all(r.approach_motions == 1 for r in by["oracle"])
    paper, tae = by["paper"], by["trial-and-error"]
    assert not paper[0].used_kb and any(r.used_kb for r in paper[4:])
    assert paper[-1].kb_filled > 16
    assert sum(r.approach_motions for r in paper[6:]) < sum(r.approach_motions for r in tae[6:])
    handoff = GraspConfig().straight_handoff_px
    for r in paper + tae:
        if r.success:
            # An approach whose last step the straight descent made ended within the handoff.
            assert r.approach_error_px <= (handoff if r.last_step_down else 1.5) and r.sim_seconds > 1.0
            assert not (r.last_step_down and r.strategy == "trial-and-error")  # no memory, no learned descent
            # "hover_mm above" is expressed in the images with a secant's scale: the hover
            # point is off by a few mm, mostly in height; the descent measures real heights.
            assert r.approach_error_mm < 20.0 and (r.last_step_down or r.hover_lateral_mm < 6.0)
            # The descent measures its line's perspective (kb.descent): the gripper closes
            # within a few mm of the grasp point (issue 14: max 3 mm over 600 grasps).
            assert r.grasp_error_mm is not None and r.grasp_error_mm < 3.0


def test_same_placements_for_every_strategy(serial_result):
    # The first observation of the object is the same picture for every strategy
    # (same placement, same ready pose); the image noise differs only by the draw.
    recs = serial_result["records"]
    assert len({r.seed for r in recs}) == 1


def test_outputs_have_the_schema_and_plots(serial_result, tmp_path):
    paths = write_outputs(serial_result, tmp_path)
    names = {p.name for p in paths}
    assert {"campaign.json", "campaign.csv", "learning_curve.png", "kb_fill.png"} <= names
    doc = json.loads((tmp_path / "campaign.json").read_text())
    assert len(doc["trials"]) == 36 and all(REQUIRED <= set(t) for t in doc["trials"])
    assert (tmp_path / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = format_table(serial_result)
    assert "paper" in table and "trial-and-error" in table and "grasps/s" in table


def test_inprocess_backend_and_an_event(tmp_path):
    cfg = CampaignConfig(trials=8, strategies=("paper",), seed=6, backend="inprocess", events=("camera1.yaw+5@5",), workers=1, kb_dir=str(tmp_path))
    res = run_campaign(cfg, show_progress=False)
    recs = res["records"]
    assert sum(r.success for r in recs) >= 7
    assert recs[4].events == ["camera1.yaw+5@5"] and all(not r.events for i, r in enumerate(recs) if i != 4)
    assert "camera1.yaw+5@5" in res["recovery"]
    # The base was saved after every update and can be resumed.
    kb = KnowledgeBase.load(tmp_path / "kb-paper.rvm2kb")
    reached = sum(r.approach_error_px is not None and r.approach_error_px <= 1.5 for r in recs)  # learned from these
    assert kb.n_events == reached and kb.n_filled > 0
    res2 = run_campaign(CampaignConfig(trials=2, strategies=("paper",), seed=7, backend="inprocess", workers=1, kb_dir=str(tmp_path)), show_progress=False)
    assert res2["records"][0].used_kb


def test_a_memory_under_its_old_name_is_read_and_resumed_in_place(tmp_path):
    cfg = CampaignConfig(trials=4, strategies=("paper",), seed=6, backend="inprocess", workers=1, kb_dir=str(tmp_path))
    run_campaign(cfg, show_progress=False)
    legacy = tmp_path / "kb-paper.json"
    (tmp_path / "kb-paper.rvm2kb").rename(legacy)
    learned = KnowledgeBase.load(legacy).n_events
    assert learned > 0
    res = run_campaign(CampaignConfig(trials=2, strategies=("paper",), seed=7, backend="inprocess", workers=1,
                                      kb_dir=str(tmp_path)), show_progress=False)
    assert res["records"][0].used_kb  # recalled from the old file
    assert not (tmp_path / "kb-paper.rvm2kb").exists() and KnowledgeBase.load(legacy).n_events >= learned


@pytest.mark.parametrize("name", ["kb-paper.rvm2kb", "kb-paper.json"])
def test_a_corrupt_base_is_refused_and_kept(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(b'{"format": "rvm2-knowledge-base", "version": 1, "sha256": "0", "payload": {}}')
    with pytest.raises(KnowledgeBaseFileError):
        run_campaign(CampaignConfig(trials=1, strategies=("paper",), backend="inprocess", workers=1, kb_dir=str(tmp_path)), show_progress=False)
    assert path.read_bytes().startswith(b'{"format"')
    assert rvm2(["campaign", "--trials", "1", "--strategies", "paper", "--backend", "inprocess", "--kb-dir", str(tmp_path), "--out", str(tmp_path / "o"), "--workers", "1"]) == 3


def test_cli_campaign_writes_json(tmp_path, capsys):
    out = tmp_path / "c"
    assert rvm2(["campaign", "--trials", "3", "--strategies", "trial-and-error,oracle", "--out", str(out), "--json", str(tmp_path / "x.json"), "--no-plots", "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "trial-and-error" in text and "oracle" in text
    doc = json.loads((tmp_path / "x.json").read_text())
    assert len(doc["trials"]) == 6


def test_bad_strategy_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown strategies"):
        run_campaign(CampaignConfig(trials=1, strategies=("magic",)), show_progress=False)


def test_an_event_without_its_trial_is_refused_before_any_grasp(monkeypatch):
    def no_grasp(*args, **kwargs):
        raise AssertionError("a trial ran")

    monkeypatch.setattr(campaign, "run_strategy", no_grasp)
    with pytest.raises(ValueError, match=r"'camera1.yaw\+5' names no trial.*camera1.yaw\+5@TRIAL"):
        run_campaign(CampaignConfig(trials=3, events=("camera1.yaw+5",), workers=1), show_progress=False)
    with pytest.raises(ValueError, match="cannot parse scene event"):
        run_campaign(CampaignConfig(trials=3, events=("camera1.yaw+@5",), workers=1), show_progress=False)


def test_an_event_past_the_last_trial_is_warned_about_before_the_first_grasp(monkeypatch, caplog):
    warned_before = []
    real = campaign.run_strategy

    def recording(cfg, strategy, progress=None, **kwargs):
        warned_before.append(any("joint.elbow+1@9" in r.getMessage() and r.levelname == "WARNING" for r in caplog.records))
        return real(cfg, strategy, progress, **kwargs)

    monkeypatch.setattr(campaign, "run_strategy", recording)
    cfg = CampaignConfig(trials=2, strategies=("oracle",), backend="inprocess", events=("camera1.yaw+2@2", "joint.elbow+1@9"), workers=1)
    with caplog.at_level("WARNING", logger="tools.campaign.run"):
        res = run_campaign(cfg, show_progress=False)
    assert warned_before == [True]
    assert [m for m in caplog.messages if "will not apply" in m] == [
        "scene event joint.elbow+1@9 comes before trial 9; the campaign runs trials 1..2 and will not apply it"]
    assert [r.events for r in res["records"]] == [[], ["camera1.yaw+2@2"]]  # applied through Twin.apply_events_for_trial
    assert set(res["recovery"]) == {"camera1.yaw+2@2", "joint.elbow+1@9"}


def test_kb_fill_plot_counts_the_grid_of_the_observed_images(serial_result, tmp_path, monkeypatch):
    import matplotlib.axes

    assert serial_result["image_size"] == [512, 512]
    titles = []
    real = matplotlib.axes.Axes.set_title

    def set_title(ax, label, *args, **kwargs):
        titles.append(label)
        return real(ax, label, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "set_title", set_title)
    campaign.plot(serial_result, tmp_path)
    campaign.plot(dict(serial_result, image_size=[256, 320]), tmp_path)  # 5 x 6 support points per camera
    assert titles == ["Knowledge base fill (of 6561 support points)", "Knowledge base fill (of 900 support points)"]


def test_every_memory_reports_its_statistics_and_the_fill_plot_draws_the_grid(tmp_path):
    """Memory.stats() after each trial for every memory (the sweep's memory size column
    reads their items); the fill plot takes the memories that report a grid's fill."""
    cfg = CampaignConfig(trials=3, strategies=("paper", "kalman", "trial-and-error"), seed=4, workers=1, backend="inprocess")
    result = run_campaign(cfg, show_progress=False)
    fills = result["kb_fill"]
    assert set(fills) == {"paper", "kalman"}  # trial and error has no memory
    assert [r["index"] for r in fills["kalman"]] == [1, 2, 3]
    assert fills["kalman"][-1]["items"] > 0 and "filled" not in fills["kalman"][-1]
    paper = [r for r in result["records"] if r.strategy == "paper"]
    assert fills["paper"][-1]["filled"] == paper[-1].kb_filled > 0
    assert all(r.kb_filled == 0 for r in result["records"] if r.strategy == "kalman")
    paths = write_outputs(result, tmp_path)
    assert tmp_path / "kb_fill.png" in paths
