"""The gym_calvin env: scene layout, cameras, desk dynamics, actions, state, task flow, LeRobot config."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from gym_calvin import episodes
from gym_calvin.config_errors import ConfigError
from gym_calvin.env import CalvinEnv
from gym_calvin.env_config import CalvinEnvConfig
from gym_calvin.env_processor import CalvinInstructionStep
from gym_calvin.episodes import FREE_PLAY
from gym_calvin.protocol.chains import LONG_HORIZON, SUBTASK_MAX_STEPS, get_sequences
from gym_calvin.protocol.language import EVAL_SENTENCES, TRAIN_SENTENCES
from gym_calvin.protocol.scene_states import calvin_state_rng, initial_scene_obs
from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.sim import assets
from gym_calvin.sim.assets import block_order
from gym_calvin.sim.scene_obs import from_rgb_order, to_rgb_order
from gym_calvin.sim.state import BLOCK_COLORS, BUTTON, DESK, ROBOT, SHELF, SWITCH

OPEN = 1.0  # gripper command that keeps the gripper open
STILL = np.array([0, 0, 0, 0, 0, 0, OPEN], dtype=np.float32)


def table_scene_obs(scene: str, slider=0.0, drawer=0.0, button=0.0, switch=0.0, lightbulb=0, led=0) -> np.ndarray:
    """A scene_obs (CALVIN's order) with red and blue on the table, pink on the shelf."""
    poses = {
        "red": (0.05, -0.12, 0.46, 0.0, 0.0, 1.5),
        "blue": (0.23, -0.12, 0.46, 0.0, 0.0, 1.5),
        "pink": (assets.get_layout(scene).shelf_x[0] + 0.12, 0.09, 0.461, 0.0, 0.0, 1.5),
    }
    blocks = [v for c in block_order(scene) for v in poses[c]]
    return np.array([slider, drawer, button, switch, lightbulb, led, *blocks])


@pytest.fixture(scope="module")
def state_env():
    env = CalvinEnv(scene="D", task="open_drawer", obs_type="state")
    yield env
    env.close()


def run(env, action, steps):
    for _ in range(steps):
        out = env.step(action)
    return out


@pytest.mark.parametrize("scene", assets.SCENES)
def test_scene_layout_joint_limits_block_sizes_and_desk_height(scene, closing):
    env = closing(CalvinEnv(scene=scene, task="open_drawer", obs_type="state"))
    layout = assets.get_layout(scene)
    np.testing.assert_allclose(env.tabletop.joint_upper_limits(), [layout.slide_upper, 0.22, 0.02, 0.088])
    p = env.physics
    for color in BLOCK_COLORS:
        lo, hi = p.getAABB(env.tabletop.block_uids[color])
        expected = assets.BLOCK_SIZES[layout.block_sizes[color]]
        np.testing.assert_allclose(np.subtract(hi, lo), expected, atol=0.005)  # AABB adds a small margin
        assert p.getDynamicsInfo(env.tabletop.block_uids[color], -1)[0] == pytest.approx(1.0)
    # Blocks dropped onto the desk top and the shelf come to rest at CALVIN's heights.
    env.reset(options={"scene_obs": table_scene_obs(scene) + np.r_[np.zeros(6), np.tile([0, 0, 0.01, 0, 0, 0], 3)]})
    run(env, STILL, 20)
    state = env.scene_state()
    for color, (height, support) in {"red": (0.46, DESK), "blue": (0.46, DESK), "pink": (0.461, SHELF)}.items():
        assert state.blocks[color].pos[2] == pytest.approx(height, abs=0.002)
        assert state.blocks[color].contacts == {support}


def test_cameras_see_the_desk_and_blocks(closing):
    env = closing(CalvinEnv(scene="D", task="open_drawer"))
    obs, _ = env.reset(seed=0, options={"scene_obs": table_scene_obs("D")})
    static, gripper = obs["pixels"]["static"], obs["pixels"]["gripper"]
    assert static.shape == (200, 200, 3) and static.dtype == np.uint8
    assert gripper.shape == (84, 84, 3) and gripper.dtype == np.uint8
    np.testing.assert_array_equal(env.render(), static)
    red = (static[..., 0] > 150) & (static[..., 1] < 80) & (static[..., 2] < 80)
    assert red.sum() > 20, "the red block on the table should be visible"
    # Moving the desk away changes much of the static image: the camera looks at the desk (rendered
    # in full: the layered camera draws the desk's body, which never moves in the env, only once).
    env.static_camera.layered = False
    env.physics.resetBasePositionAndOrientation(env.tabletop.desk_uid, (0, 0, -20), (0, 0, 0, 1))
    changed = np.abs(env.render().astype(int) - static.astype(int)).sum(-1) > 30
    assert changed.mean() > 0.25
    assert gripper.std() > 10


def test_render_size_sets_the_video_frames_size_and_bad_sizes_are_named(closing):
    env = closing(CalvinEnv(scene="D", task="open_drawer", obs_type="state", render_size=64))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and frame.std() > 10
    with pytest.raises(ValueError, match="render_size"):
        CalvinEnv(task="open_drawer", obs_type="state", render_size=0)


def test_egl_renderer_renders_or_raises_a_clear_error():
    try:
        env = CalvinEnv(task="open_drawer", renderer="egl")
    except RuntimeError as error:
        assert "egl" in str(error).lower()
    else:
        obs, _ = env.reset(seed=0)
        assert obs["pixels"]["static"].shape == (200, 200, 3)
        assert not env.static_camera.layered  # OpenGL draws transparent shapes into its depth buffer
        env.close()


def test_button_press_toggles_led_and_button_springs_back(state_env):
    env = state_env
    env.reset(options={"scene_obs": table_scene_obs("D", led=0)})
    button = env.tabletop.joint_indices[BUTTON]
    leds = []
    for _ in range(2):
        env.physics.resetJointState(env.tabletop.desk_uid, button, 0.018)
        env.step(STILL)
        leds.append(env.scene_state().led)
        run(env, STILL, 30)
        assert env.scene_state().button < 0.01, "the button springs back"
        assert env.scene_state().led == leds[-1], "releasing the button does not toggle the LED"
    assert leds == [1, 0]
    assert env.scene_obs()[5] == 0


def test_lightbulb_follows_the_switch_and_the_switch_holds_its_position(state_env):
    env = state_env
    env.reset(options={"scene_obs": table_scene_obs("D", switch=0.0, lightbulb=0)})
    switch = env.tabletop.joint_indices[SWITCH]
    for q, bulb in ((0.06, 1), (0.03, 0), (0.08, 1)):
        env.physics.resetJointState(env.tabletop.desk_uid, switch, q)
        run(env, STILL, 10)
        state = env.scene_state()
        assert state.lightbulb == bulb
        assert state.switch == pytest.approx(q, abs=0.005), "velocity control acts as friction"


@pytest.mark.parametrize(("axis", "sign"), [(0, 1), (1, -1), (2, -1)])
def test_relative_action_moves_the_tool_in_the_commanded_direction(state_env, axis, sign):
    env = state_env
    obs, _ = env.reset(seed=0)
    start = obs["agent_pos"][:3].copy()
    action = STILL.copy()
    action[axis] = sign
    obs, *_ = run(env, action, 8)
    moved = obs["agent_pos"][:3] - start
    assert sign * moved[axis] > 0.08  # 8 steps of up to 0.02 m
    assert np.abs(np.delete(moved, axis)).max() < 0.02


def test_absolute_action_reaches_the_target_pose(closing):
    env = closing(CalvinEnv(task="open_drawer", obs_type="state", action_mode="absolute"))
    obs, _ = env.reset(seed=0)
    target = obs["agent_pos"][:6].astype(np.float64) + [0.05, 0.05, -0.05, 0, 0, 0.3]
    obs, *_ = run(env, np.r_[target, OPEN].astype(np.float32), 30)
    np.testing.assert_allclose(obs["agent_pos"][:3], target[:3], atol=0.01)
    assert abs(np.angle(np.exp(1j * (obs["agent_pos"][5] - target[5])))) < 0.05


def test_gripper_command_is_binarised_by_sign(state_env):
    env = state_env
    env.reset(seed=0)
    obs, *_ = run(env, np.array([0, 0, 0, 0, 0, 0, -0.2], dtype=np.float32), 15)
    assert obs["agent_pos"][14] == -1 and obs["agent_pos"][6] < 0.01
    obs, *_ = run(env, np.array([0, 0, 0, 0, 0, 0, 0.3], dtype=np.float32), 15)
    assert obs["agent_pos"][14] == 1 and obs["agent_pos"][6] > 0.07


def test_state_round_trip_and_environment_state_in_rgb_order(closing):
    env = closing(CalvinEnv(scene="A", task="open_drawer", obs_type="state"))
    scene_obs = table_scene_obs("A", slider=0.1, drawer=0.05, switch=0.07, lightbulb=1, led=1)
    robot_obs = env.robot_obs()
    robot_obs[7:14] += 0.05
    obs, _ = env.reset(options={"scene_obs": scene_obs, "robot_obs": robot_obs})
    np.testing.assert_allclose(env.scene_obs(), scene_obs, atol=1e-6)
    np.testing.assert_allclose(obs["agent_pos"][7:14], robot_obs[7:14], atol=1e-6)
    np.testing.assert_allclose(obs["environment_state"], to_rgb_order(scene_obs, "A"), atol=1e-6)
    # In scene A CALVIN lists pink, blue, red; environment_state lists red first.
    np.testing.assert_allclose(obs["environment_state"][6:9], [0.05, -0.12, 0.46], atol=1e-6)


@pytest.mark.parametrize("scene", assets.SCENES)
def test_rgb_order_conversion_is_a_permutation_and_its_inverse(scene):
    scene_obs = np.arange(48.0).reshape(2, 24)
    rgb = to_rgb_order(scene_obs, scene)
    np.testing.assert_array_equal(from_rgb_order(rgb, scene), scene_obs)
    np.testing.assert_array_equal(rgb[:, :6], scene_obs[:, :6])
    red = 6 + 6 * block_order(scene).index("red")
    np.testing.assert_array_equal(rgb[:, 6:12], scene_obs[:, red : red + 6])
    with pytest.raises(ValueError, match="24"):
        to_rgb_order(np.zeros(23), scene)


def test_bad_actions_raise_and_out_of_range_actions_are_clipped(state_env):
    env = state_env
    env.reset(seed=0)
    for bad in (np.zeros(6), np.zeros((1, 7)), np.r_[np.zeros(6), np.nan], np.r_[np.inf, np.zeros(6)]):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    big = np.array([5, 0, -3, 0, 0, 0, 9], dtype=np.float32)
    env.reset(seed=0)
    clipped_obs, *_ = env.step(big)
    env.reset(seed=0)
    unit_obs, *_ = env.step(np.clip(big, -1, 1))
    np.testing.assert_array_equal(clipped_obs["agent_pos"], unit_obs["agent_pos"])


def test_unknown_names_raise_errors_that_list_the_valid_ones():
    with pytest.raises(ValueError, match="open_drawer"):
        CalvinEnv(task="open_the_fridge")
    with pytest.raises(ValueError, match="A, B, C, D"):
        CalvinEnv(scene="E")
    with pytest.raises(ValueError, match="pixels_agent_pos"):
        CalvinEnv(obs_type="rgb")
    with pytest.raises(ValueError, match="tiny"):
        CalvinEnv(renderer="vulkan")
    with pytest.raises(ConfigError, match="open_drawer"):
        CalvinEnvConfig(task="open_the_fridge")


def test_bad_reset_states_raise(state_env):
    with pytest.raises(ValueError, match="scene_obs"):
        state_env.reset(options={"scene_obs": np.zeros(20)})
    with pytest.raises(ValueError, match="robot_obs"):
        state_env.reset(options={"robot_obs": np.full(15, np.nan)})


@pytest.mark.parametrize("obs_type", ["state", "pixels_agent_pos"])
def test_check_env_passes(obs_type, closing):
    env = closing(gym.make("gym_calvin/turn_on_led-v0", obs_type=obs_type))
    check_env(env.unwrapped)


@pytest.mark.parametrize("task", [LONG_HORIZON, *TASK_NAMES])
def test_every_gym_id_passes_check_env(task, closing):
    """Tasks that start with a block in the hand included: a reset does not depend on the episode before."""
    env = closing(gym.make(f"gym_calvin/{task}-v0", obs_type="state"))
    check_env(env.unwrapped, skip_render_check=True)


def test_a_step_does_not_depend_on_the_episodes_before(closing):
    """With a block in the hand, contacts left from earlier episodes used to change the first step."""
    env = closing(CalvinEnv(task="place_in_drawer", obs_type="state"))
    for seed in range(123, 130):
        env.action_space.seed(seed)
        action = env.action_space.sample()
        first, second = [], []
        for steps in (first, second):
            env.reset(seed=seed)
            steps.append(env.step(action)[0])
        for key in first[0]:
            np.testing.assert_array_equal(first[0][key], second[0][key], err_msg=f"seed {seed}, {key}")


def test_seeded_resets_and_steps_are_deterministic():
    envs = [CalvinEnv(task="lift_red_block_table", obs_type="state") for _ in range(2)]
    try:
        rng = np.random.default_rng(0)
        actions = rng.uniform(-1, 1, size=(10, 7)).astype(np.float32)
        trajectories = []
        for env in envs:
            obs, _ = env.reset(seed=7)
            trajectory = [obs["environment_state"]]
            for action in actions:
                trajectory.append(env.step(action)[0]["environment_state"])
            trajectories.append(np.array(trajectory))
        np.testing.assert_array_equal(trajectories[0], trajectories[1])
        other, _ = envs[0].reset(seed=8)
        assert not np.array_equal(other["environment_state"], trajectories[0][0])
    finally:
        for env in envs:
            env.close()


def test_train_language_goals_give_our_paraphrase_instead_of_the_evaluation_sentence(closing):
    env = closing(CalvinEnv(task="rotate_red_block_left", obs_type="state", goal_type="train_language"))
    env.reset(seed=0)
    assert env.task_description == TRAIN_SENTENCES["rotate_red_block_left"][0]
    assert env.task_description != EVAL_SENTENCES["rotate_red_block_left"]
    config = CalvinEnvConfig(task="open_drawer", obs_type="state", goal_type="train_language")
    assert config.gym_kwargs["goal_type"] == "train_language"
    assert "pixels/goal" not in config.features
    with pytest.raises(ConfigError, match="goal_type"):
        CalvinEnvConfig(goal_type="sentences")


def test_gym_ids_are_registered_with_time_limits(closing):
    for task in (LONG_HORIZON, *TASK_NAMES):
        spec = gym.spec(f"gym_calvin/{task}-v0")
        assert spec.max_episode_steps == (5 * SUBTASK_MAX_STEPS if task == LONG_HORIZON else SUBTASK_MAX_STEPS)
    env = closing(gym.make("gym_calvin/turn_on_led-v0", obs_type="state"))
    env.reset(seed=0)
    assert env.unwrapped.task_description == EVAL_SENTENCES["turn_on_led"]
    assert env.unwrapped.scene_state().led == 0, "turn_on_led starts with the LED off"
    assert env.metadata["render_fps"] == 30 and env.get_wrapper_attr("_max_episode_steps") == 360


def test_single_task_succeeds_when_the_oracle_fires(state_env):
    env = state_env
    env.reset(seed=3)
    assert env.scene_state().drawer < 0.1
    scene_obs = env.scene_obs()
    scene_obs[1] = 0.21  # drawer pulled open
    env.tabletop.set_scene_obs(scene_obs)
    _, reward, terminated, truncated, info = env.step(STILL)
    assert (reward, terminated, truncated, info["is_success"]) == (1.0, True, False, True)


def test_stepping_before_reset_or_after_the_episode_ended_is_an_error(closing):
    env = closing(CalvinEnv(task="open_drawer", obs_type="state"))
    with pytest.raises(RuntimeError, match="Call reset"):
        env.step(STILL)
    env.reset(seed=3)
    scene_obs = env.scene_obs()
    scene_obs[1] = 0.21  # drawer pulled open
    env.tabletop.set_scene_obs(scene_obs)
    assert env.step(STILL)[2], "the success ends the episode"
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(STILL)
    env.reset(seed=3)
    assert env.step(STILL)[1] == 0.0, "a reset starts a new episode"


def test_free_play_has_no_task_and_never_ends(closing):
    env = closing(CalvinEnv(task=FREE_PLAY, obs_type="state"))
    _, info = env.reset(seed=0)
    assert info["subtask"] is None and not info["is_success"]
    for _ in range(SUBTASK_MAX_STEPS + 1):
        _, reward, terminated, truncated, info = env.step(STILL)
        assert (reward, terminated, truncated, info["completed"]) == (0.0, False, False, 0)
    with pytest.raises(RuntimeError, match="needs a task"):
        _ = env.task_description


def test_grasped_start_state_holds_the_block(closing):
    env = closing(CalvinEnv(task="place_in_slider", obs_type="state"))
    env.reset(seed=0)
    obs, *_ = run(env, np.zeros(7, dtype=np.float32) - np.eye(7)[6], 20)  # stay, gripper closed
    state = env.scene_state()
    held = [c for c, b in state.blocks.items() if b.contacts == {ROBOT}]
    assert len(held) == 1
    # The robot touches that block alone (its base on the pedestal does not count), as CALVIN's place needs.
    assert state.robot_contacts == {f"{held[0]}_block"}
    assert obs["agent_pos"][6] > 0.03, "the closed fingers rest on the block, not on each other"


def test_chain_switches_instruction_and_rewards_each_real_success(closing):
    env = closing(CalvinEnv(task=LONG_HORIZON, obs_type="state"))
    _, info = env.reset(options={"chain_index": 0})
    _, tasks = get_sequences()[0]
    assert info["tasks"] == tasks[:5] and info["chain_index"] == 0
    assert tasks[:2] == ("rotate_blue_block_right", "move_slider_right")
    assert env.task_description == EVAL_SENTENCES["rotate_blue_block_right"]
    _, reward, terminated, *_ = env.step(STILL)
    assert (reward, terminated) == (0.0, False)

    scene_obs = env.scene_obs()
    yaw = 6 + 6 * block_order("D").index("blue") + 5
    scene_obs[yaw] -= np.pi / 2  # blue block turned right
    env.tabletop.set_scene_obs(scene_obs)
    _, reward, terminated, _, info = env.step(STILL)
    assert (reward, terminated, info["completed"]) == (1.0, False, 1)
    assert env.task_description == EVAL_SENTENCES["move_slider_right"]

    scene_obs = env.scene_obs()
    scene_obs[0] = 0.0  # sliding door moved right
    env.tabletop.set_scene_obs(scene_obs)
    _, reward, _, _, info = env.step(STILL)
    assert (reward, info["completed"]) == (1.0, 2)
    assert env.task_description == EVAL_SENTENCES[tasks[2]]

    steps = 0
    truncated = False
    while not truncated and steps < SUBTASK_MAX_STEPS:
        _, reward, terminated, truncated, info = env.step(STILL)
        steps += 1
    assert (steps, truncated) == (SUBTASK_MAX_STEPS, True), "a subtask times out after 360 steps"
    assert (reward, terminated, info["is_success"], info["completed"]) == (0.0, False, False, 2)


def test_a_chain_starts_from_calvins_start_state_whatever_the_seed(closing):
    env = closing(CalvinEnv(task=LONG_HORIZON, obs_type="state"))
    state, _ = get_sequences()[3]
    expected = initial_scene_obs(state, "D", calvin_state_rng(state))
    for seed in (0, 7):
        env.reset(seed=seed, options={"chain_index": 3})
        np.testing.assert_allclose(env.scene_obs()[6:], expected[6:], atol=1e-6)


def test_chain_of_five_successes_ends_with_success(monkeypatch, closing):
    env = closing(CalvinEnv(task=LONG_HORIZON, obs_type="state"))
    monkeypatch.setattr(episodes, "is_task_done", lambda task, start, now: True)
    _, info = env.reset(seed=5)
    described = []
    for _ in range(5):
        described.append(env.task_description)
        _, reward, terminated, _, info = env.step(STILL)
        assert reward == 1.0
    assert terminated and info["is_success"] and info["completed"] == 5
    assert described == [EVAL_SENTENCES[t] for t in info["tasks"]]
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(STILL)  # the completed count cannot grow past the chain's length


def test_env_config_features_and_parallel_envs(calvin_env):
    config = CalvinEnvConfig(obs_type="state")
    preprocessor, postprocessor = config.get_env_processors()
    assert [type(step) for step in preprocessor.steps] == [CalvinInstructionStep] and not postprocessor.steps
    assert config.episode_length == 5 * SUBTASK_MAX_STEPS
    assert set(config.features) == {"action", "agent_pos", "environment_state"}
    assert set(config.features) <= set(config.features_map)
    pixels = CalvinEnvConfig(task="open_drawer")
    assert pixels.episode_length == SUBTASK_MAX_STEPS
    assert pixels.features["pixels/static"].shape == (200, 200, 3)
    assert pixels.features["pixels/gripper"].shape == (84, 84, 3)
    assert pixels.features_map["pixels/gripper"] == "observation.images.gripper"

    vec = calvin_env(CalvinEnvConfig(task="open_drawer", obs_type="state"), n_envs=2, use_async_envs=True)
    assert (vec.task_group, vec.task_id) == ("open_drawer", TASK_NAMES.index("open_drawer"))
    obs, _ = vec.reset(seed=[0, 1])
    assert obs["observation.state"].shape == (2, 15) and obs["observation.environment_state"].shape == (2, 24)
    assert list(vec.call("task_description")) == [EVAL_SENTENCES["open_drawer"]] * 2
    assert vec.call("_max_episode_steps") == (SUBTASK_MAX_STEPS, SUBTASK_MAX_STEPS)
    obs, reward, *_ = vec.step(np.tile(STILL, (2, 1)))
    assert reward.shape == (2,)
    # LeRobot's descriptor: CALVIN's control rate, relative actions as deltas, the dataset's names.
    descriptor = vec.descriptor
    assert descriptor.fps == 30 and descriptor.control_mode == "delta" and descriptor.robot_type == "franka_panda"
    assert descriptor.action_feature.names[0] == "rel_x"
    absolute = calvin_env(CalvinEnvConfig(task="open_drawer", obs_type="state", action_mode="absolute"))
    assert absolute.descriptor.control_mode == "eef_pose" and absolute.descriptor.action_feature.names[0] == "tcp_x"


def test_unversioned_gym_ids_make_the_latest_version_with_a_warning(closing):
    with pytest.warns(UserWarning, match="latest versioned environment `gym_calvin/turn_on_led-v0`"):
        env = closing(gym.make("gym_calvin/turn_on_led", obs_type="state"))
    assert env.spec.id == "gym_calvin/turn_on_led-v0" and env.unwrapped.task == "turn_on_led"


def test_each_env_task_has_its_episode_kind():
    assert isinstance(episodes.make_episode(LONG_HORIZON), episodes.ChainEpisode)
    assert isinstance(episodes.make_episode(FREE_PLAY), episodes.FreePlay)
    task = episodes.make_episode("open_drawer")
    assert isinstance(task, episodes.TaskEpisode) and task.subtasks == ("open_drawer",)
    assert task.current_subtask == "open_drawer" and not task.is_success
    with pytest.raises(ValueError, match="Unknown task 'open_the_fridge'"):
        episodes.make_episode("open_the_fridge")
