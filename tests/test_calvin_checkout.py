"""CALVIN's own scenes from a calvin_env checkout, on a stand-in checkout written into tmp_path."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest
from calvin_checkout_standin import write_standin_checkout
from test_env_eval import RecordingPolicy, run_rollout

from gym_calvin import episodes
from gym_calvin.env import CalvinEnv
from gym_calvin.env_config import CalvinEnvConfig
from gym_calvin.protocol.chains import LONG_HORIZON
from gym_calvin.sim import robot as robot_module
from gym_calvin.sim import scene as scene_module
from gym_calvin.sim.calvin_checkout import ENV_VAR, CalvinCheckout, CheckoutError, resolve_checkout_path
from gym_calvin.sim.calvin_scene import block_load_poses
from gym_calvin.sim.scene import JOINT_PARTS

JOINT_NAMES = {
    "slide_door": "base__slide",
    "drawer": "base__drawer",
    "button": "base__button",
    "switch": "base__switch",
}


@pytest.fixture
def checkout(tmp_path):
    return write_standin_checkout(tmp_path / "calvin_env")


def make_env(closing, checkout, **kwargs):
    return closing(CalvinEnv(obs_type="state", calvin_env_path=str(checkout), **kwargs))


def test_env_builds_the_scene_and_robot_from_the_checkout_by_name(closing, checkout):
    env = make_env(closing, checkout)
    env.reset(seed=0)
    p, desk = env.physics, env.tabletop.desk_uid
    for part, index in env.tabletop.joint_indices.items():
        assert p.getJointInfo(desk, index)[1].decode() == JOINT_NAMES[part]
    # The table is loaded at calvin_env's 0.8 scaling: its joint limits are the scaled ones.
    np.testing.assert_allclose(env.tabletop.joint_upper_limits(), np.array([0.35, 0.275, 0.025, 0.11]) * 0.8)
    robot = env.robot
    assert robot.arm_joints == tuple(range(7)) and robot.finger_joints == (9, 11) and robot.tcp_link == 15
    assert p.getJointInfo(robot.uid, 15)[12].decode() == "tcp"
    # calvin_env's body order: robot, its base cylinder, the blocks in the scene file's order, table, plane.
    assert (robot.uid, *env.tabletop.bodies.blocks.values(), desk, env.tabletop.ground_uid) == (0, 2, 3, 4, 5, 6)
    assert tuple(env.tabletop.bodies.blocks) == ("red", "blue", "pink")
    obs = env.robot_obs()
    assert obs.shape == (15,) and obs[6] == pytest.approx(0.08, abs=1e-3) and obs[14] == 1


def test_scene_obs_round_trips(closing, checkout):
    env = make_env(closing, checkout, task="free_play")
    env.reset(seed=0)
    scene_obs = env.scene_obs().copy()
    scene_obs[:4] = [0.1, 0.05, 0.0, 0.02]
    scene_obs[4:6] = [1, 1]
    scene_obs[6:9] = [0.1, -0.1, 0.6]
    scene_obs[11] = 0.4
    env.tabletop.set_scene_obs(scene_obs)
    np.testing.assert_allclose(env.scene_obs(), scene_obs, atol=1e-6)
    assert (env.tabletop.lightbulb, env.tabletop.led) == (1, 1)


def test_chain_reset_and_steps_run_in_calvin_mode(closing, checkout):
    env = make_env(closing, checkout)
    obs, info = env.reset(options={"chain_index": 0})
    assert info["chain_index"] == 0 and obs["environment_state"].shape == (24,)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(np.array([0.5, 0.0, -0.2, 0.0, 0.0, 0.1, 1.0]))
    assert np.all(np.isfinite(obs["agent_pos"])) and not truncated


def test_cameras_render_at_the_checkouts_sizes(closing, checkout):
    env = closing(CalvinEnv(calvin_env_path=str(checkout)))
    obs, _ = env.reset(seed=0)
    assert obs["pixels"]["static"].shape == (200, 200, 3) and obs["pixels"]["gripper"].shape == (84, 84, 3)
    assert obs["pixels"]["static"].std() > 0


def test_a_missing_file_is_named(closing, checkout):
    (checkout / "data" / "plane" / "plane.urdf").unlink()
    with pytest.raises(CheckoutError, match="lacks data/plane/plane.urdf"):
        make_env(closing, checkout)


def test_a_file_pybullet_cannot_load_is_named(closing, checkout):
    (checkout / "data" / "blocks" / "block_blue_small.urdf").write_text("<robot name='broken'><link")
    with pytest.raises(CheckoutError, match="cannot load .*block_blue_small.urdf"):
        make_env(closing, checkout)


def test_a_robot_urdf_without_a_panda_joint_is_named(closing, checkout):
    urdf = checkout / "data" / "franka_panda" / "panda_longer_finger.urdf"
    urdf.write_text(urdf.read_text().replace('"panda_joint4"', '"elbow"'))
    with pytest.raises(CheckoutError, match=r"panda_longer_finger.urdf: the Panda URDF has no .*panda_joint4"):
        make_env(closing, checkout)


def test_a_missing_config_value_is_named(checkout):
    path = checkout / "conf" / "robot" / "panda.yaml"
    path.write_text(path.read_text().replace("tcp_link_id: 13\n", ""))
    longer_finger = checkout / "conf" / "robot" / "panda_longer_finger.yaml"
    longer_finger.write_text("filename: franka_panda/panda_longer_finger.urdf\n")
    with pytest.raises(CheckoutError, match="has no tcp_link_id"):
        CalvinCheckout(checkout).robot("D")
    with pytest.raises(CheckoutError, match="lacks conf/scene/calvin_scene_A.yaml"):
        CalvinCheckout(checkout).table("A")
    with pytest.raises(CheckoutError, match="is not a directory"):
        resolve_checkout_path(checkout / "nowhere")


def test_nothing_is_read_from_outside_the_checkout(closing, checkout, monkeypatch):
    def refuse(_text):
        raise AssertionError("checkout mode wrote one of our procedural URDFs")

    monkeypatch.setattr(scene_module, "write_urdf", refuse)
    monkeypatch.setattr(robot_module, "write_urdf", refuse)
    loaded = []
    load_urdf = pybullet.loadURDF

    def recording(path, *args, **kwargs):
        loaded.append(str(path))
        return load_urdf(path, *args, **kwargs)

    monkeypatch.setattr(pybullet, "loadURDF", recording)
    env = closing(CalvinEnv(calvin_env_path=str(checkout)))
    env.reset(seed=0)
    assert len(loaded) >= 6 and all(path.startswith(str(checkout)) for path in loaded), loaded
    p = env.physics
    meshes = {data[4].decode() for i in range(p.getNumBodies()) for data in p.getVisualShapeData(p.getBodyUniqueId(i))}
    assert all(not mesh or mesh.startswith(str(checkout)) for mesh in meshes), meshes


def test_the_environment_variable_is_the_fallback(closing, checkout, monkeypatch):
    monkeypatch.setenv(ENV_VAR, str(checkout))
    env = closing(CalvinEnv(obs_type="state"))
    assert env.calvin_env_path == str(checkout.resolve())
    monkeypatch.delenv(ENV_VAR)
    assert closing(CalvinEnv(obs_type="state")).checkout is None


def test_env_config_passes_the_checkout(checkout):
    config = CalvinEnvConfig(calvin_env_path=str(checkout))
    assert config.gym_kwargs["calvin_env_path"] == str(checkout)
    assert JOINT_PARTS == tuple(JOINT_NAMES)


def test_lerobot_rollout_runs_chains_in_calvin_mode(checkout, monkeypatch, calvin_env):
    monkeypatch.setattr(episodes, "is_task_done", lambda task, start, now: True)
    config = CalvinEnvConfig(task=LONG_HORIZON, obs_type="state", calvin_env_path=str(checkout))
    vec = calvin_env(config, n_envs=2)
    out = run_rollout(vec, config, RecordingPolicy(), seeds=[1000, 1001])
    assert all(env.unwrapped.calvin_env_path == str(checkout.resolve()) for env in vec._envs)
    assert out["reward"].sum(dim=1).tolist() == [5.0, 5.0]


def test_the_play_agent_and_goal_images_act_in_the_checkouts_scene(checkout, closing):
    from gym_calvin.goal_images import GoalImages
    from gym_calvin.play.agent import PlayAgent

    env = make_env(closing, checkout, task="free_play")
    env.reset(seed=0)
    agent = PlayAgent(env, np.random.default_rng(0))
    assert agent.env.tabletop.bodies.desk == 5  # CALVIN's table, loaded after the robot, its cylinder and 3 blocks
    assert agent.robot_lags, "calvin_env's robot: a carried block's crossing waits for the hand"
    assert not PlayAgent(closing(CalvinEnv(task="free_play", obs_type="state")), np.random.default_rng(0)).robot_lags
    goals = closing(GoalImages(CalvinEnv(obs_type="state", calvin_env_path=str(checkout))))
    assert goals._renderer._env.calvin_env_path == str(checkout.resolve())


def test_blocks_are_first_loaded_where_calvin_env_first_loads_them(checkout):
    """calvin_env's first poses: a configured position as it is, "any" drawn in a surface's box, all
    from the env seed's generator (the broadphase's history, and so the contact order, follows them)."""
    scene_file = checkout / "conf" / "scene" / "calvin_scene_D.yaml"
    scene_file.write_text(scene_file.read_text().replace("initial_pos: any", "initial_pos: [0.1, -0.1, 0.46]", 1))
    first = block_load_poses(CalvinCheckout(checkout), "D")
    again = block_load_poses(CalvinCheckout(checkout), "D")
    assert all(np.array_equal(a[0], b[0]) and a[1] == b[1] for a, b in zip(first, again, strict=True))
    np.testing.assert_array_equal(first[0][0], [0.1, -0.1, 0.46])  # red's configured position
    low, high = CalvinCheckout(checkout).surfaces("D")["table"]
    for position, orientation in first[1:]:
        assert np.all(np.asarray(low) <= position) and np.all(position <= np.asarray(high))
        assert orientation[:2] == (0.0, 0.0)  # a yaw only
    env_file = checkout / "conf" / "env" / "play_table_env.yaml"
    env_file.write_text(env_file.read_text().replace("seed: 0", "seed: 1"))
    assert not np.array_equal(block_load_poses(CalvinCheckout(checkout), "D")[1][0], first[1][0])
