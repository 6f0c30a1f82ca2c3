"""The env's action modes (gym_calvin/sim/action_modes.py): rotation vectors of tool orientations, the
`absolute_rotvec` mode, and play data written for it (gym_calvin/data/dataset.py)."""

import numpy as np
import pybullet
import pytest
from lerobot.datasets import LeRobotDataset

from gym_calvin.data.dataset import (
    ABSOLUTE_ACTION,
    ACTION,
    PlayDatasetWriter,
    play_features,
)
from gym_calvin.env import CalvinEnv
from gym_calvin.play.agent import PlayAgent, perform
from gym_calvin.sim.action_modes import ACTION_MODES
from gym_calvin.sim.orientation import NEUTRAL_TOOL_EULER, euler_from_rotvec, rotvec_from_euler

HOLD_STEPS = 10


def same_rotation(euler_a, euler_b) -> bool:
    qa, qb = (np.array(pybullet.getQuaternionFromEuler(list(e))) for e in (euler_a, euler_b))
    return abs(abs(qa @ qb) - 1) < 1e-9


def test_rotation_vectors_round_trip_in_pybullets_euler_convention():
    eulers = np.random.default_rng(0).uniform(-np.pi, np.pi, size=(200, 3))
    rotvecs = rotvec_from_euler(eulers)
    assert rotvecs.shape == eulers.shape and np.linalg.norm(rotvecs, axis=1).max() <= np.pi + 1e-9
    back = euler_from_rotvec(rotvecs)
    assert all(same_rotation(a, b) for a, b in zip(eulers, back, strict=True))
    np.testing.assert_allclose(rotvec_from_euler(np.array(NEUTRAL_TOOL_EULER)), 0, atol=1e-12)
    # A turn about the neutral tool frame's own z axis (the hand's yaw) is a rotation vector along z.
    neutral = pybullet.getQuaternionFromEuler(NEUTRAL_TOOL_EULER)
    _, turned = pybullet.multiplyTransforms(
        (0, 0, 0), neutral, (0, 0, 0), pybullet.getQuaternionFromAxisAngle((0, 0, 1), 0.4)
    )
    np.testing.assert_allclose(
        rotvec_from_euler(np.array(pybullet.getEulerFromQuaternion(turned))), [0, 0, 0.4], atol=1e-6
    )


def test_rotation_vectors_are_continuous_where_euler_angles_wrap():
    # The hand pointing down has its roll at the +-pi seam: Euler angles jump by 2 pi, the rotation vector does not.
    near_seam = np.array([[np.pi - 1e-3, -0.02, 1.5], [-np.pi + 1e-3, -0.02, 1.5]])
    rotvecs = rotvec_from_euler(near_seam)
    assert np.abs(near_seam[0] - near_seam[1]).max() > 6
    assert np.abs(rotvecs[0] - rotvecs[1]).max() < 3e-3


def test_every_env_action_mode_has_a_dataset_action_column():
    assert tuple(ACTION_MODES) == ("relative", "absolute", "absolute_rotvec")
    assert all(len(mode.names) == len(mode.low) == len(mode.high) == 7 for mode in ACTION_MODES.values())
    assert play_features(action_mode="absolute_rotvec")[ACTION]["names"] == list(ACTION_MODES["absolute_rotvec"].names)
    with pytest.raises(ValueError, match="Unknown action_mode 'euler'"):
        play_features(action_mode="euler")
    with pytest.raises(ValueError, match="relative"):
        ACTION_MODES["relative"].from_absolute(np.zeros(7))


def test_absolute_rotvec_steps_as_the_absolute_euler_action_does(closing):
    envs = [
        closing(CalvinEnv(task="open_drawer", obs_type="state", action_mode=m)) for m in ("absolute", "absolute_rotvec")
    ]
    observations = [env.reset(seed=3)[0] for env in envs]
    np.testing.assert_array_equal(observations[0]["agent_pos"], observations[1]["agent_pos"])
    target = np.r_[observations[0]["agent_pos"][:3] + [0.04, -0.03, 0.02], 2.9, 0.1, 1.2, -1.0]
    for _ in range(5):
        observations = [env.step(ACTION_MODES[env.action_mode].from_absolute(target))[0] for env in envs]
    np.testing.assert_allclose(observations[0]["agent_pos"], observations[1]["agent_pos"], atol=1e-5)
    assert not np.allclose(observations[0]["agent_pos"][:3], target[:3] - [0.04, -0.03, 0.02], atol=0.01)  # it moved


@pytest.mark.parametrize(("task", "seed"), [("lift_blue_block_table", 5), ("rotate_red_block_right", 0)])
def test_recorded_absolute_actions_perform_the_task_again_in_absolute_rotvec_mode(closing, task, seed):
    env = closing(CalvinEnv(scene="D", task=task, obs_type="state"))
    observation, _ = env.reset(seed=seed)
    start_scene, start_robot = env.scene_obs(), env.robot_obs()
    absolute = []
    result = perform(
        env, PlayAgent(env, np.random.default_rng(0)), task, observation, lambda o, a, b: absolute.append(b)
    )
    assert result.done_at is not None
    replay = closing(CalvinEnv(scene="D", task=task, obs_type="state", action_mode="absolute_rotvec"))
    replay.reset(options={"scene_obs": start_scene, "robot_obs": start_robot})
    actions = ACTION_MODES["absolute_rotvec"].from_absolute(np.array(absolute))
    assert all(replay.action_space.contains(action) for action in actions)
    # The poses are waypoints a step ahead of the measured tool, so the arm tracks them a little
    # behind the relative demonstration: replay them, then hold the last one.
    for action in np.concatenate([actions, np.repeat(actions[-1:], HOLD_STEPS, axis=0)]):
        _, reward, terminated, _, info = replay.step(action)
        if terminated:
            break
    assert terminated and info["is_success"] and reward == 1


def test_a_dataset_written_for_absolute_rotvec_keeps_the_euler_pose_beside_it(tmp_path):
    rng = np.random.default_rng(0)
    absolute = np.c_[rng.uniform(-0.3, 0.3, (6, 3)), rng.uniform(-np.pi, np.pi, (6, 3)), rng.choice([-1.0, 1.0], 6)]
    with PlayDatasetWriter(tmp_path / "play", "test/play", cameras=False, action_mode="absolute_rotvec") as writer:
        for row in absolute:
            frame = {"observation.state": np.zeros(15), "observation.environment_state": np.zeros(24)}
            writer.add_frame({**frame, ACTION: np.zeros(7), ABSOLUTE_ACTION: row.astype(np.float32)})
        writer.save_episode()
    dataset = LeRobotDataset("test/play", root=tmp_path / "play")
    assert dataset.meta.features[ACTION]["names"] == list(ACTION_MODES["absolute_rotvec"].names)
    stored = np.stack([dataset[i][ACTION].numpy() for i in range(len(dataset))])
    np.testing.assert_allclose(
        stored, ACTION_MODES["absolute_rotvec"].from_absolute(absolute.astype(np.float32)), atol=1e-6
    )
    np.testing.assert_allclose(np.stack([dataset[i][ABSOLUTE_ACTION].numpy() for i in range(6)]), absolute, atol=1e-6)
