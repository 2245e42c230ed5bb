"""Learning the targets' appearance from the arm's own motions (tools.vision_learning) and
the vision flag of campaigns (``--vision builtin|learn|FILE``): learning stays within
the issue's budget and ends at the ready pose; learned colours grasp on the default scene
and on a repainted one where the built-in colours fail; a learned file round-trips;
bad flags are refused before any grasp; a resumed campaign learns again.
"""

from __future__ import annotations

import colorsys
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from kb.controller import ready_joints
from movemaster.clock import SimulatedClock
from sim_twin.twin import get_scene
from tools.campaign.journal import CampaignJournal
from tools.campaign.run import CampaignConfig, run_campaign
from tools.cli import main as rvm2
from tools.vision_learning import MOTION_BUDGET, SECONDS_BUDGET, learning_looks
from vision.config import VisionConfig, load_config

SCENES = Path(__file__).resolve().parent.parent / "sim_twin" / "scenes"
#: Repainted targets under a warm lamp: the built-in colours do not see the object.
HELDOUT = str(SCENES / "heldout-colours.toml")


def _campaign(tmp_path: Path, trials: int, *, scene: str | None = None, vision: str = "learn",
              strategies: tuple[str, ...] = ("paper", "trial-and-error"), fresh: bool = True) -> dict:
    cfg = CampaignConfig(trials=trials, strategies=strategies, seed=7, scene=scene, cameras="rendered", vision=vision,
                         workers=1)
    return run_campaign(cfg, out=tmp_path / "out", fresh=fresh, show_progress=False)


def _journal(tmp_path: Path) -> list[dict]:
    return [json.loads(line) for line in (tmp_path / "out" / "campaign.jsonl").read_text().splitlines()]


def test_learning_motions_label_their_looks_and_end_at_the_ready_pose() -> None:
    from sim_twin.twin import Twin
    from tools.arms import open_arm

    clock = SimulatedClock()
    with Twin(None, None, clock=clock, seed=3) as twin, open_arm("inprocess", twin.model, twin=twin) as arm:
        arm.home()
        ready = ready_joints(arm.model)
        arm.move_to_joints(ready)
        t0 = clock.now()
        looks, motions = learning_looks(arm, lambda: (twin.render(0), twin.render(1)))
        assert [lk.moved for lk in looks] == ["none", "gripper", "gripper", "gripper", "gripper", "turret"] * 2
        assert motions <= MOTION_BUDGET and clock.now() - t0 <= SECONDS_BUDGET
        assert tuple(arm.joints) == ready


@pytest.mark.slow
def test_learn_on_the_default_scene_within_budget_and_grasps(tmp_path) -> None:
    result = _campaign(tmp_path, 2)
    assert all(r.success for r in result["records"]), [r.reason for r in result["records"]]
    assert result["vision"]["mode"] == "learn" and result["config"]["vision"] == "learn"
    for strategy in ("paper", "trial-and-error"):
        (learned,) = result["vision"]["learning"][strategy]
        assert learned["motions"] <= MOTION_BUDGET and learned["seconds"] <= SECONDS_BUDGET and learned["within_budget"]
        assert "learned from 12 looks" in learned["summary"]
    lines = _journal(tmp_path)
    assert lines[0]["config"]["vision"] == "learn"
    assert sorted(e["strategy"] for e in lines if e["kind"] == "learning") == ["paper", "trial-and-error"]


@pytest.mark.slow
def test_on_repainted_targets_builtin_fails_and_learn_grasps(tmp_path) -> None:
    builtin = _campaign(tmp_path / "builtin", 1, scene=HELDOUT, vision="builtin", strategies=("trial-and-error",))
    assert not any(r.success for r in builtin["records"])
    learned = _campaign(tmp_path / "learn", 2, scene=HELDOUT, strategies=("trial-and-error",))
    assert all(r.success for r in learned["records"]), [r.reason for r in learned["records"]]


@pytest.mark.slow
def test_a_learned_file_round_trips_into_a_campaign(tmp_path, capsys) -> None:
    out = tmp_path / "learned.toml"
    assert rvm2(["vision", "learn", "--twin", "--scene", HELDOUT, "--seed", "3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "learned from 12 looks" in printed and "learning cost 12 motions" in printed
    cfg = load_config(out)
    assert cfg.object.chroma.chroma != VisionConfig().object.chroma.chroma  # the blue object's, not the built-in orange
    result = _campaign(tmp_path, 2, scene=HELDOUT, vision=str(out), strategies=("trial-and-error",))
    assert all(r.success for r in result["records"]), [r.reason for r in result["records"]]
    assert result["vision"] == {"mode": str(out), "learning": {}}


@pytest.mark.slow
def test_a_resumed_campaign_learns_again(tmp_path) -> None:
    _campaign(tmp_path, 1, strategies=("trial-and-error",))
    result = _campaign(tmp_path, 2, strategies=("trial-and-error",), fresh=False)
    assert [r.index for r in result["records"]] == [1, 2]
    assert [e["before_trial"] for e in result["vision"]["learning"]["trial-and-error"]] == [1, 2]


def test_vision_learn_refuses_an_ambiguous_object_with_the_learners_reason(tmp_path, capsys) -> None:
    # Realistic scene, seed 1: an orange look-alike stands in view beside the object.
    code = rvm2(["vision", "learn", "--twin", "--scene", str(SCENES / "realistic.toml"), "--seed", "1", "--rule", "refuse",
                 "--out", str(tmp_path / "x.toml")])
    assert code == 3 and "give a hint" in capsys.readouterr().err
    assert not (tmp_path / "x.toml").exists()


@pytest.mark.parametrize("args, message", [
    (["--vision", "/no/such/vision.toml"], "--vision /no/such/vision.toml: cannot read"),
    (["--vision", "learn", "--cameras", "geometric"], "needs --cameras rendered"),
    (["--vision", "builtin", "--object-hint", "1:200,300", "--cameras", "rendered"], "needs --vision learn"),
    (["--object-hint", "1:200,300"], "needs --vision learn"),  # the geometric cameras read no colours
    (["--vision", "learn", "--object-hint", "3:200,300", "--cameras", "rendered"], "camera is 1 or 2"),
    (["--vision", "learn", "--object-hint", "1:200,300", "--object-hint", "3:1,1", "--cameras", "rendered"],
     "camera is 1 or 2"),  # the second of two hints is read too
])
def test_bad_vision_flags_are_refused_before_any_grasp(tmp_path, capsys, args, message) -> None:
    code = rvm2(["campaign", "--trials", "1", "--out", str(tmp_path / "out"), "--no-plots", *args])
    assert code == 3 and message in capsys.readouterr().err
    assert not (tmp_path / "out" / "campaign.jsonl").exists()


def test_rendered_campaigns_learn_the_colours_unless_told_otherwise() -> None:
    assert CampaignConfig(cameras="rendered").vision == "learn"
    assert CampaignConfig(cameras="geometric").vision == "builtin"
    assert CampaignConfig(cameras="rendered", vision="builtin").vision == "builtin"


def test_a_bad_vision_file_is_refused_naming_it(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[gripper]\nchroma = 7\n")
    with pytest.raises(ValueError, match=f"--vision {bad}"):
        CampaignConfig(cameras="rendered", vision=str(bad)).validate()


def test_a_journal_from_before_the_vision_flag_still_resumes(tmp_path) -> None:
    cfg = {"trials": 1, "seed": 7}
    (tmp_path / "campaign.jsonl").write_text(json.dumps({"kind": "header", "schema": 1, "config": cfg}) + "\n")
    CampaignJournal(tmp_path, {**cfg, "vision": "builtin", "object_hint": None}).close()
    with pytest.raises(ValueError, match="vision differ"):
        CampaignJournal(tmp_path, {**cfg, "vision": "learn", "object_hint": None})


def test_a_hint_in_each_camera_reaches_the_learner() -> None:
    from tools.campaign.run import HINT_SEPARATOR, CampaignConfig

    cfg = CampaignConfig(cameras="rendered", vision="learn", object_hint=HINT_SEPARATOR.join(["1:240,220", "2:343.5,286"]))
    cfg.validate()
    assert [(h.camera, h.u, h.v) for h in cfg.hints()] == [(1, 240.0, 220.0), (2, 343.5, 286.0)]
    assert CampaignConfig().hints() == []


#: The hue sweep (issue 21): markers round the colour circle, each object this far round
#: (the synthetic sweep's offset, tests/test_vision_appearance.py), HSV saturation 0.85 and
#: value 0.85 like the default paint's.
SWEEP_MARKER_HUES = (0, 60, 120, 180, 240, 300)
SWEEP_OBJECT_OFFSET = 150


def _painted_scene(tmp_path: Path, marker_hue: float, object_hue: float) -> str:
    """The default scene with the marker and the object repainted (HSV hue, 0.85, 0.85)."""
    def paint(hue: float) -> str:
        return "[" + ", ".join(f"{c:.3f}" for c in colorsys.hsv_to_rgb((hue % 360) / 360.0, 0.85, 0.85)) + "]"

    text = (SCENES / "default.toml").read_text()
    for table, hue in (("object", object_hue), ("marker", marker_hue)):
        text, n = re.subn(rf"(\n\[{table}\]\n(?:#[^\n]*\n|[^\[\n][^\n]*\n)*?)colour = \[[^\]]*\]", rf"\g<1>colour = {paint(hue)}",
                          text, count=1)
        assert n == 1, table
    path = tmp_path / f"painted-{marker_hue}.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.slow
@pytest.mark.parametrize("marker_hue", SWEEP_MARKER_HUES)
def test_every_painted_pair_round_the_colour_circle_is_learned_and_grasped(tmp_path, marker_hue) -> None:
    object_hue = marker_hue + SWEEP_OBJECT_OFFSET
    scene = _painted_scene(tmp_path, marker_hue, object_hue)
    painted = get_scene(scene)
    assert painted.marker.colour == pytest.approx(colorsys.hsv_to_rgb(marker_hue % 360 / 360, 0.85, 0.85), abs=1e-3)
    assert painted.object.colour == pytest.approx(colorsys.hsv_to_rgb(object_hue % 360 / 360, 0.85, 0.85), abs=1e-3)
    result = _campaign(tmp_path, 2, scene=scene, strategies=("trial-and-error",))
    assert all(r.success for r in result["records"]), (marker_hue, [r.reason for r in result["records"]])
    learning = result["vision"]["learning"]["trial-and-error"][0]
    assert learning["within_budget"] and learning["motions"] <= MOTION_BUDGET


@pytest.mark.slow
def test_a_light_change_too_sudden_to_follow_calls_for_relearning_and_a_failed_relearning_is_recorded(tmp_path) -> None:
    # The lamp nearly off before trial 2: both targets lost, the campaign learns again
    # after it; in the dark that fails, is journalled with its reason, and the campaign
    # goes on with the appearance it had.
    cfg = CampaignConfig(trials=3, strategies=("trial-and-error",), seed=7, cameras="rendered", vision="learn",
                         events=["light.level=0.02@2"], workers=1)
    result = run_campaign(cfg, out=tmp_path / "out", fresh=True, show_progress=False)
    records = result["records"]
    assert records[0].success and not records[1].success and len(records) == 3
    learning = result["vision"]["learning"]["trial-and-error"]
    assert learning[0]["before_trial"] == 1 and "error" not in learning[0]
    assert learning[1]["before_trial"] == 3 and "MarkerNotFoundError" in learning[1]["error"]
    trials = [e for e in _journal(tmp_path) if e["kind"] == "trial"]
    assert trials[1]["appearance"]["relearn_due"] and not trials[0]["appearance"]["relearn_due"]


def test_the_learning_spot_stands_below_the_ready_pose_and_passes_the_placement_checks() -> None:
    from sim_twin.twin import Twin
    from sim_twin.twin.placement import object_position_near, placement_problem
    from tools.vision_learning import LEARNING_SPOT_MM, learning_spot
    from kb.controller import READY_XYZ_MM

    with Twin(None, None, seed=3) as twin:
        spots = [learning_spot(twin, [seed, 0]) for seed in range(1, 21)]
        assert all(math.dist(xy, READY_XYZ_MM[:2]) <= LEARNING_SPOT_MM + 1e-9 for xy in spots)
        assert all(placement_problem(twin, *xy) == "" for xy in spots)
        assert len(set(spots)) == len(spots)  # drawn from the seed
        # Nowhere near is allowed (off the table): a random placement of the region instead.
        far = object_position_near(twin, (5000.0, 5000.0), 10.0, np.random.default_rng(1))
        assert placement_problem(twin, *far) == ""


@pytest.mark.slow
def test_the_rv_m1_learns_too_from_its_own_reachable_stations() -> None:
    # The RV-M1's vertical wrist cannot take the second station's first place (its pitch
    # would pass -89 deg): the alternative is taken, and learning works from its ready pose.
    from tools.vision_learning import learn_on_twin

    learned, cost = learn_on_twin(HELDOUT, 5, model="RV-M1", speed=5)
    assert cost.within_budget and learned.report.marker_stations == 2
    assert min(learned.report.confidence.values()) > 0.8
