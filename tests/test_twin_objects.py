"""Several objects in one scene, grasped in turn: the scene file, the swap, the grasp
height above the table, and campaigns that report success per object."""

from __future__ import annotations

import numpy as np
import pytest

from movemaster.clock import SimulatedClock
from movemaster.tomlconf import ConfigError
from sim_twin.twin import Twin, TwinArm
from sim_twin.twin.evaluation import intended_grasp_point
from sim_twin.twin.objects import object_for_trial, use_object
from sim_twin.twin.scene import load_scene, scene_from_mapping
from sim_twin.twin.truth import ground_truth
from tests.test_twin_scene import _two_cameras
from tools.campaign.run import CampaignConfig, run_campaign

SMALL = "sim_twin/scenes/small-objects.toml"


def test_objects_start_from_the_object_table_and_need_their_own_names() -> None:
    scene = load_scene(SMALL)
    assert [o.name for o in scene.graspable] == ["cylinder40", "cube15", "disc10"]
    cube = scene.graspable[1]
    assert cube.shape == "box" and cube.radius_mm == 7.5 and cube.region == scene.object.region
    assert cube.friction == scene.object.friction  # inherited from [object]
    with pytest.raises(ConfigError, match="own name"):
        scene_from_mapping({"cameras": _two_cameras(), "objects": [{"height_mm": 10.0}]}, origin="s.toml")
    with pytest.raises(ConfigError, match=r"objects #1.*shape"):
        scene_from_mapping({"cameras": _two_cameras(), "objects": [{"name": "x", "shape": "cone"}]}, origin="s.toml")
    assert [o.name for o in (object_for_trial(scene.graspable, i) for i in range(1, 7))] == [
        "cylinder40", "cube15", "disc10", "cylinder40", "cube15", "disc10"]


def test_a_swapped_object_is_the_one_the_cameras_and_contacts_see() -> None:
    with Twin(None, SMALL, seed=2) as twin:
        x, y, _ = twin.object_position_mm()
        use_object(twin, twin.scene.graspable[2])
        assert twin.scene.object.name == "disc10"
        lo, hi = twin.client.getAABB(twin.object_id)
        assert np.allclose(np.subtract(hi, lo) * 1e3, (44.0, 44.0, 14.0), atol=1.0)  # the disc, plus 2 mm of collision margin
        assert np.allclose(twin.object_position_mm(), [x, y, 5.0], atol=1e-6)
        gt = ground_truth(twin)
        assert gt.object.valid  # the ray tests know the new body
        _, seg = twin.render_with_segmentation(0, noise=False)
        assert np.count_nonzero((seg & 0xFFFFFF) == twin.object_id) > 200
        use_object(twin, twin.scene.graspable[1])
        lo, hi = twin.client.getAABB(twin.object_id)
        assert np.subtract(hi, lo)[2] * 1e3 == pytest.approx(15.0, abs=1.0)  # the cube (a box has no mesh margin)
        assert twin.client.getNumBodies() == 3 + len(twin.distractor_ids)  # arm, table, one object


@pytest.mark.parametrize("index", [1, 2])
def test_the_small_objects_can_be_gripped_at_their_grasp_point(index: int) -> None:
    from types import SimpleNamespace

    clock = SimulatedClock()
    with Twin(None, SMALL, clock=clock, seed=3) as twin:
        arm = TwinArm(twin)
        arm.connect()
        arm.home()
        spec = twin.scene.graspable[index]
        use_object(twin, spec)
        cfg = SimpleNamespace(grasp_mm=30.0, table_z_mm=0.0, finger_reach_mm=35.0, table_clearance_mm=3.0)
        for yaw in (0.0, 30.0, 45.0):
            twin.place_object(0.0, 380.0, yaw)
            arm.open_gripper()
            g = intended_grasp_point(twin.object_position_mm(), cfg)
            assert g[2] >= 38.0 - 1e-9  # the fingertips stay 3 mm above the table
            arm.move_to_joints(arm.model.inverse_vertical(g[0], g[1], g[2] + 60.0))
            arm.move_to_joints(arm.model.inverse_vertical(*g))
            arm.close_gripper()
            arm.move_straight(0.0, 0.0, 50.0)
            assert twin.object_held(), (spec.name, yaw)
            arm.move_straight(0.0, 0.0, -50.0)
            arm.open_gripper()
            arm.move_straight(0.0, 0.0, 60.0)


def test_a_campaign_grasps_the_objects_in_turn_and_reports_each() -> None:
    cfg = CampaignConfig(trials=6, strategies=("trial-and-error",), seed=4, scene=SMALL, backend="inprocess", workers=1)
    res = run_campaign(cfg, show_progress=False)
    assert [r.object for r in res["records"]] == ["cylinder40", "cube15", "disc10"] * 2
    per = res["objects"]["trial-and-error"]
    assert set(per) == {"cylinder40", "cube15", "disc10"} and all(v["n"] == 2 for v in per.values())
    assert sum(r.success for r in res["records"]) >= 5, [r.reason for r in res["records"] if not r.success]
