"""``sim_twin.gym``: the twin's grasp as a Gymnasium environment (issue 23, docs/gym.md).
Gymnasium's own contract check passes; a grasp above the object earns the reward; the
episodes follow the campaign's placements; the constants match the controller's."""

from __future__ import annotations

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium", reason="the gym extra: pip install -e '.[gym]' (make test installs it)")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from sim_twin.gym import ENV_ID, LIFT_MM, READY_XYZ_MM, UNSEEN, TwinGraspEnv  # noqa: E402
from sim_twin.twin.placement import hover_height_mm, random_object_position, vertical_ik  # noqa: E402


@pytest.fixture
def env():
    e = TwinGraspEnv(seed=3)
    yield e
    e.close()


def _to_hover(env: TwinGraspEnv, placement: tuple[float, float]) -> int:
    """Joint steps (as actions) that bring the gripper above the object; how many."""
    target = vertical_ik(env.arm.model, *placement, hover_height_mm(env.twin.scene))
    assert target is not None
    for n in range(env.max_steps):
        d = np.array(target[:3]) - np.array(env.arm.joints[:3])
        if np.abs(d).max() < 0.05:
            return n
        _, _, terminated, truncated, info = env.step(np.r_[np.clip(d / env.max_step_deg, -1, 1), -1.0])
        assert not terminated and not truncated and info["refused"] is None, info
    raise AssertionError("the hover pose was not reached")


def test_gymnasium_check_env_passes(env) -> None:
    check_env(env, skip_render_check=True)
    made = gymnasium.make(ENV_ID, seed=1, render_mode="rgb_array")  # with a spec: the render modes are checked too
    try:
        check_env(made.unwrapped)
        made.reset(seed=1)
        assert made.render().shape == (512, 512, 3)
    finally:
        made.close()


def test_a_grasp_above_the_object_earns_the_reward_and_ends_the_episode(env) -> None:
    obs, info = env.reset(seed=3)
    assert obs.shape == (8,) and obs.dtype == np.float32 and info["seen"] and (obs >= 0).all()
    steps = _to_hover(env, info["placement_mm"])
    obs, reward, terminated, truncated, info = env.step(np.array([0, 0, 0, 1.0], dtype=np.float32))
    assert (reward, terminated, truncated, info["grasped"]) == (1.0, True, False, True), info
    assert env.steps == steps + 1 and env.twin.object_held()


def test_a_grasp_beside_the_object_earns_nothing(env) -> None:
    _, info = env.reset(seed=3)
    x, y = info["placement_mm"]
    _to_hover(env, (x + 60.0, y))
    _, reward, terminated, _, info = env.step(np.array([0, 0, 0, 1.0], dtype=np.float32))
    assert (reward, terminated, info["grasped"]) == (0.0, True, False) and info["reason"]


def test_episodes_take_the_campaigns_placements_in_order(env) -> None:
    seen = [env.reset(seed=4)[1]["placement_mm"], env.reset()[1]["placement_mm"], env.reset()[1]["placement_mm"]]
    assert [env.reset(seed=4)[1]["trial"], env.reset()[1]["trial"]] == [1, 2]
    env.reset(seed=4)
    env.arm.move_to_joints(env.ready_joints)
    for i, placement in enumerate(seen, start=1):  # rvm2 campaign --seed 4, trial i: default_rng([4, i])
        assert placement == pytest.approx(random_object_position(env.twin, np.random.default_rng([4, i])))
    assert env.reset(options={"placement": (0.0, 330.0)})[1]["placement_mm"] == (0.0, 330.0)


def test_random_episodes_end_within_max_steps_and_truncate() -> None:
    env = TwinGraspEnv(seed=2, max_steps=5)
    try:
        env.action_space.seed(0)
        for _ in range(5):
            env.reset()
            for n in range(1, 6):
                obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
                assert env.observation_space.contains(obs) and reward in (0.0, 1.0)
                if terminated or truncated:
                    break
            assert terminated or (truncated and n == 5)
        env.reset()
        _, _, terminated, truncated, _ = [env.step(np.array([0.1, 0, 0, -1], dtype=np.float32)) for _ in range(5)][-1]
        assert truncated and not terminated
    finally:
        env.close()


def test_a_refused_step_leaves_the_arm_and_says_why(env) -> None:
    env.reset(seed=3)
    for _ in range(30):
        joints = env.arm.joints
        _, _, _, truncated, info = env.step(np.array([0, 1, 1, -1], dtype=np.float32))  # shoulder and elbow down
        if info["refused"]:
            assert env.arm.joints == joints
            return
        assert not truncated
    raise AssertionError("no step was refused")


def test_shaping_rewards_a_step_towards_the_object() -> None:
    env = TwinGraspEnv(seed=3, shaping=1.0)
    try:
        _, info = env.reset(seed=3)
        target = vertical_ik(env.arm.model, *info["placement_mm"], hover_height_mm(env.twin.scene))
        d = np.array(target[:3]) - np.array(env.arm.joints[:3])
        _, towards, *_ = env.step(np.r_[np.clip(0.5 * d / env.max_step_deg, -1, 1), -1.0].astype(np.float32))
        _, away, *_ = env.step(np.r_[np.clip(-0.5 * d / env.max_step_deg, -1, 1), -1.0].astype(np.float32))
        assert towards > 0 > away
    finally:
        env.close()


def test_frames_are_both_rendered_images() -> None:
    env = TwinGraspEnv(seed=1, cameras="rendered", observation="frames")
    try:
        obs, info = env.reset(seed=1)
        assert obs.shape == (2, 512, 512, 3) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
        assert obs.std() > 10  # a rendered scene, not a blank
    finally:
        env.close()
    with pytest.raises(ValueError, match="needs cameras='rendered'"):
        TwinGraspEnv(observation="frames")


def test_the_constants_are_the_grasp_controllers() -> None:
    from kb.controller import READY_XYZ_MM as controller_ready
    from kb.grasp_types import GraspConfig

    assert READY_XYZ_MM == controller_ready and LIFT_MM == GraspConfig().lift_mm
    assert UNSEEN < 0
