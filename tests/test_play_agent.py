"""The scripted play agent: CALVIN's rel_actions, task success under the oracles, replayability."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gym_calvin.data.dataset import ACTION
from gym_calvin.env import CalvinEnv
from gym_calvin.play import fixture_plans
from gym_calvin.play.agent import (
    WINDOW_LENGTH,
    PlayAgent,
    applicable_tasks,
    perform,
    play_episode,
    play_statistics,
    play_tasks,
    success_rates,
)
from gym_calvin.play.motion import (
    FRONT_RISE_CLEARANCE,
    MAX_TARGET_LEAD,
    MAX_TARGET_TURN_LEAD,
    Waypoint,
    bounded_step,
    rel_action,
)
from gym_calvin.play.scene_queries import PUSH_MIN_ROOM, REACH_X, tool_rotation
from gym_calvin.protocol.chains import initial_states
from gym_calvin.protocol.scene_states import initial_scene_obs
from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.sim import assets
from gym_calvin.sim.assets import BLOCK_HEIGHT, block_order
from gym_calvin.sim.scene_obs import BLOCK_DIM, BLOCKS_START


def test_rel_action_is_calvins_clipped_and_wrapped_difference():
    robot_obs = np.zeros(15)
    robot_obs[:6] = [0.1, 0.2, 0.3, 3.1, 0.0, -3.1]
    absolute = np.array([0.11, 0.15, 0.3, -3.1, 0.02, 3.1, -0.3])
    action = rel_action(absolute, robot_obs)
    # 0.01 m -> 0.5; -0.05 m clipped to -0.02 m -> -1; roll 3.1 -> -3.1 is +0.083 rad across pi,
    # clipped to 0.05 -> 1; yaw -3.1 -> 3.1 is -0.083 -> -1; pitch 0.02 -> 0.4; gripper binarised.
    np.testing.assert_allclose(action, [0.5, -1.0, 0.0, 1.0, 0.4, -1.0, -1.0], atol=1e-9)


def test_play_never_puts_a_second_block_on_the_open_side_of_the_cabinet():
    holding = {
        "led": 0,
        "lightbulb": 0,
        "slider": "left",
        "drawer": "closed",
        "grasped": 1,
        "red_block": "grasped",
        "blue_block": "table",
        "pink_block": "slider_right",
    }
    assert "place_in_slider" in play_tasks(holding)  # the open (left) side is empty
    crowded = {**holding, "pink_block": "slider_left"}
    assert "place_in_slider" in applicable_tasks(crowded)
    assert "place_in_slider" not in play_tasks(crowded)
    assert set(play_tasks(crowded)) == set(applicable_tasks(crowded)) - {"place_in_slider"}


def test_play_never_lifts_a_block_it_could_not_put_anywhere():
    # Drawer closed, the open (right) cabinet side taken, no other block on the table: a lifted pink
    # block could be neither placed nor stacked, and CALVIN has no task that puts it back down.
    cornered = {
        "led": 0,
        "lightbulb": 1,
        "slider": "right",
        "drawer": "closed",
        "grasped": 0,
        "red_block": "slider_left",
        "blue_block": "slider_right",
        "pink_block": "table",
    }
    assert "lift_pink_block_table" in applicable_tasks(cornered)
    assert "lift_pink_block_table" not in play_tasks(cornered)
    assert "rotate_pink_block_left" in play_tasks(cornered)
    assert play_tasks({**cornered, "drawer": "open"}).count("lift_pink_block_table") == 1


def test_play_episode_ends_after_its_last_whole_task_attempt():
    short = play_episode("D", 300, 7, cameras=False)
    longer = play_episode("D", 3000, 7, cameras=False)
    assert 0 < short.num_frames <= 300
    # The same seed plays the same attempts: the short episode is the longer one cut between two
    # attempts, before the one that would have run past 300 frames.
    assert short.attempts == longer.attempts[: len(short.attempts)]
    assert len(longer.attempts) > len(short.attempts)
    np.testing.assert_array_equal(short.frames[ACTION], longer.frames[ACTION][: short.num_frames])
    assert short.completed == [(end, task) for end, task in longer.completed if end < short.num_frames]
    # A length that not even one attempt fits in still gives that many frames.
    assert play_episode("D", 20, 7, cameras=False).num_frames == 20


def test_play_episode_draws_tasks_by_their_weights():
    lights = {"turn_on_led", "turn_off_led", "turn_on_lightbulb", "turn_off_lightbulb"}
    weights = {task: 1e-12 for task in TASK_NAMES} | {task: 1.0 for task in lights}
    episode = play_episode("D", 400, 3, cameras=False, task_weights=weights)
    assert len(episode.attempts) >= 2 and {task for task, _ in episode.attempts} <= lights


def test_language_windows_span_the_attempt_or_calvins_64_frames():
    attempt = play_episode("D", 600, 5, cameras=False, language_windows="attempt")
    calvin = play_episode("D", 600, 5, cameras=False)
    assert attempt.completed == calvin.completed and len(attempt.windows) >= 2
    previous_end = -1
    for whole, last in zip(attempt.windows, calvin.windows, strict=True):
        assert (whole.end, whole.sentence) == (last.end, last.sentence)
        assert last.end - last.start + 1 == min(WINDOW_LENGTH, last.end + 1)
        # The whole attempt (it starts after the previous one ended), or CALVIN's window where longer.
        assert whole.start == last.start or previous_end < whole.start < last.start
        previous_end = whole.end
    assert any(whole.start < last.start for whole, last in zip(attempt.windows, calvin.windows, strict=True))
    with pytest.raises(ValueError, match="language_windows"):
        play_episode("D", 10, 5, cameras=False, language_windows="all")


def test_play_statistics_count_every_attempt_of_the_play_episodes():
    episode = play_episode("D", 300, 5, cameras=False)
    assert episode.attempts and [(w.end, w.task_name) for w in episode.windows] == episode.completed
    assert sum(done for _, done in episode.attempts) >= len(episode.completed)
    stats = play_statistics("D", episodes=1, length=300, seed=5)
    assert stats["frames"] == episode.num_frames
    assert stats["attempts"] == len(episode.attempts)
    assert stats["completions_per_100_frames"] == pytest.approx(100 * len(episode.completed) / episode.num_frames)
    for task, row in stats["per_task"].items():
        tries = [done for name, done in episode.attempts if name == task]
        assert row == {"attempts": len(tries), "rate": sum(tries) / len(tries)}


# A sample of task families: joints, lights, blocks on the table, in the cabinet and in the gripper.
SAMPLE_TASKS = (
    "open_drawer",
    "move_slider_left",
    "turn_on_lightbulb",
    "turn_off_led",
    "lift_red_block_table",
    "push_blue_block_left",
    "rotate_pink_block_right",
    "stack_block",
)


def test_agent_solves_a_sample_of_tasks_under_their_oracles():
    rates = success_rates(SAMPLE_TASKS, trials=2, scene="D", seed=1)
    assert rates == {task: 1.0 for task in SAMPLE_TASKS}


def test_the_agents_command_line_prints_each_tasks_rate():
    command = [sys.executable, "-m", "gym_calvin.play.agent", "--trials", "1", "--tasks", "turn_on_led"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, check=True)
    lines = result.stdout.splitlines()
    assert [line.split()[0] for line in lines[-2:]] == ["turn_on_led", "mean"]
    assert lines[-1].split()[1] == "100.0%"


def test_recorded_rel_actions_replay_the_trajectory(closing):
    env = closing(CalvinEnv(scene="D", task="lift_blue_block_table", obs_type="state"))
    observation, _ = env.reset(seed=5)
    start_scene, start_robot = env.scene_obs(), env.robot_obs()
    actions, tcp = [], []

    def record(obs, action, absolute):
        actions.append(action)
        tcp.append(obs["agent_pos"][:3])
        assert np.all(np.abs(action) <= 1.0) and abs(action[6]) == 1.0
        assert absolute.shape == (7,) and absolute[6] == action[6]
        # The recorded absolute action is the one CALVIN's formula maps to the executed step.
        np.testing.assert_allclose(rel_action(absolute, obs["agent_pos"].astype(np.float64)), action, atol=1e-4)

    result = perform(env, PlayAgent(env, np.random.default_rng(0)), "lift_blue_block_table", observation, record)
    assert result.done_at is not None
    # Replaying the rel_actions from the same start reproduces the tool path.
    env.reset(options={"scene_obs": start_scene, "robot_obs": start_robot})
    replayed = []
    for action in actions:
        replayed.append(env.robot_obs()[:3])
        env.step(action.astype(np.float32))
    np.testing.assert_allclose(np.array(replayed), np.array(tcp), atol=2e-3)


def test_agent_refuses_absolute_mode_and_unknown_tasks(closing):
    env = closing(CalvinEnv(task="open_drawer", obs_type="state", action_mode="absolute"))
    with pytest.raises(ValueError, match="relative"):
        PlayAgent(env, np.random.default_rng(0))
    env = closing(CalvinEnv(task="open_drawer", obs_type="state"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="open_drawer"):
        next(PlayAgent(env, np.random.default_rng(0)).motion("open_the_fridge"))


def test_pushes_keep_clear_of_other_blocks_the_button_and_the_end_of_reach(closing):
    env = closing(CalvinEnv(scene="D", task="push_red_block_right", obs_type="state"))
    agent = PlayAgent(env, np.random.default_rng(0))
    start = next(s for s in initial_states() if s["red_block"] == s["blue_block"] == "table")
    scene_obs = initial_scene_obs(start, "D", np.random.default_rng(0))
    order = block_order("D")
    red, blue = (BLOCKS_START + BLOCK_DIM * order.index(color) for color in ("red", "blue"))

    def place(red_x: float, blue_x: float) -> None:
        obs = scene_obs.copy()
        obs[red : red + 3] = (red_x, -0.12, obs[red + 2])
        obs[blue : blue + 3] = (blue_x, -0.12, obs[blue + 2])
        obs[red + 5] = obs[blue + 5] = np.pi / 2
        env.reset(seed=0, options={"scene_obs": obs})

    place(0.05, 0.23)
    gap = 0.18 - 0.05  # centre distance less two half blocks (each at least 0.025 wide along x)
    room = agent.push_room("red", "right")
    assert 0.0 < room < gap
    assert 0.0 < agent.push_room("blue", "left") < gap
    # Left of the red block is the button (x -0.12 in D): too close for CALVIN's 0.1 m.
    assert agent.push_room("red", "left") < PUSH_MIN_ROOM
    assert not agent.feasible("push_red_block_left") and agent.feasible("push_red_block_right")
    assert agent.feasible("rotate_red_block_left")  # the blocks are far enough apart to grasp
    place(0.05, 0.30)
    assert agent.push_room("red", "right") == pytest.approx(room + 0.07)
    place(0.0, REACH_X + 0.02)  # beyond the reach: no push either way
    assert agent.push_room("blue", "left") == agent.push_room("blue", "right") == 0.0
    assert agent.push_room("red", "right") > PUSH_MIN_ROOM


def test_bounded_step_keeps_the_ik_target_near_a_blocked_hand():
    robot_obs = np.zeros(15)
    robot_obs[:6] = (0.1, -0.1, 0.5, np.pi, 0.0, 1.5)
    absolute = np.r_[0.1, -0.1, 0.45, np.pi, 0.0, 1.6, -1.0]  # 5 cm below and 0.1 rad round
    # Target on the hand: the action is CALVIN's plain clipped step, unchanged.
    np.testing.assert_array_equal(bounded_step(absolute, robot_obs, robot_obs[:3], robot_obs[3:6]), absolute)
    # A hand held back while the target ran MAX_TARGET_LEAD ahead: no further step that way, the
    # step back is allowed, and the returned pose is the one CALVIN's rel_action maps to that step.
    target = robot_obs[:3] - (0.0, 0.0, MAX_TARGET_LEAD)
    turned = robot_obs[3:6] + (0.0, 0.0, MAX_TARGET_TURN_LEAD)
    bounded = bounded_step(absolute, robot_obs, target, turned)
    action = rel_action(bounded, robot_obs)
    assert action[2] == pytest.approx(0.0) and action[5] == pytest.approx(0.0)
    np.testing.assert_allclose(action[[0, 1, 3, 4]], 0.0, atol=1e-12)
    assert action[6] == -1.0
    up = bounded_step(np.r_[robot_obs[:3] + (0, 0, 0.05), robot_obs[3:6], 1.0], robot_obs, target, turned)
    assert rel_action(up, robot_obs)[2] == pytest.approx(1.0)


def _reset_with(env: CalvinEnv, **where) -> None:
    """Reset D's env from an initial state with the red and blue blocks on the table, blocks moved
    onto the table at `where` (colour -> x, y, yaw), and `slider`/`drawer` joint values if given."""
    start = next(s for s in initial_states() if s["red_block"] == s["blue_block"] == "table")
    obs = initial_scene_obs(start, "D", np.random.default_rng(0))
    order = block_order("D")
    for key, value in where.items():
        if key in ("slider", "drawer"):
            obs[("slider", "drawer").index(key)] = value
            continue
        i = BLOCKS_START + BLOCK_DIM * order.index(key)
        x, y, yaw = value
        obs[i : i + 3] = x, y, assets.DESK_TOP_Z + BLOCK_HEIGHT / 2
        obs[i + 5] = yaw
    env.reset(seed=0, options={"scene_obs": obs})


def test_grasps_from_above_keep_the_open_fingers_off_a_neighbouring_block(closing):
    # In D the blue block is a 4 cm cube, the red one 5.6 cm long: with yaw pi/2 its 4 cm side,
    # which the fingers close across, lies along world x.
    env = closing(CalvinEnv(scene="D", task="lift_red_block_table", obs_type="state"))
    agent = PlayAgent(env, np.random.default_rng(0))
    far = (-0.3, -0.05, 0.0)  # the pink block, out of the way
    _reset_with(env, red=(0.05, -0.12, np.pi / 2), blue=(0.11, -0.12, np.pi / 2), pink=far)
    # The fingers close along (sin yaw, -cos yaw): only yaws 0 and pi (fingers along y) clear
    # the cube's neighbour along x; the red block can only be grasped along x, into the cube.
    yaws = agent.clear_grasp_yaws("blue")
    np.testing.assert_allclose(np.abs(np.sin(yaws)), 0.0, atol=1e-6)
    assert len(yaws) == 2 and agent.feasible("lift_blue_block_table")
    assert not agent.clear_grasp_yaws("red").size
    assert not agent.feasible("lift_red_block_table") and not agent.feasible("rotate_red_block_left")
    _reset_with(env, red=(0.05, -0.12, np.pi / 2), blue=(0.25, -0.12, np.pi / 2), pink=far)
    assert len(agent.clear_grasp_yaws("red")) == 2 and len(agent.clear_grasp_yaws("blue")) == 4
    assert agent.feasible("lift_red_block_table") and agent.feasible("rotate_red_block_left")
    _reset_with(env, red=(REACH_X + 0.02, -0.12, np.pi / 2), blue=(0.05, -0.12, np.pi / 2), pink=far)
    assert agent.feasible("lift_red_block_table") and not agent.feasible("rotate_red_block_left")


def test_a_push_needs_room_for_the_fingers_behind_the_block(closing):
    env = closing(CalvinEnv(scene="D", task="push_blue_block_right", obs_type="state"))
    agent = PlayAgent(env, np.random.default_rng(0))
    far = (-0.3, -0.05, 0.0)
    _reset_with(env, red=(0.0, -0.12, np.pi / 2), blue=(0.07, -0.12, np.pi / 2), pink=far)
    assert agent.push_room("blue", "right") == 0.0  # the red block is where the fingers come down
    assert agent.push_room("blue", "left") < PUSH_MIN_ROOM  # and in the way
    _reset_with(env, red=(-0.05, -0.12, np.pi / 2), blue=(0.07, -0.12, np.pi / 2), pink=far)
    assert agent.push_room("blue", "right") > PUSH_MIN_ROOM


def test_drawer_and_door_moves_need_calvins_threshold_of_travel(closing):
    env = closing(CalvinEnv(scene="D", task="open_drawer", obs_type="state"))
    agent = PlayAgent(env, np.random.default_rng(0))
    _reset_with(env, drawer=0.11, slider=0.14)  # half way: neither way has 0.12 m / 0.15 m left
    assert not any(agent.feasible(t) for t in ("open_drawer", "close_drawer", "move_slider_left", "move_slider_right"))
    _reset_with(env, drawer=0.0, slider=0.0)
    assert agent.feasible("open_drawer") and agent.feasible("move_slider_left")
    assert not agent.feasible("close_drawer") and not agent.feasible("move_slider_right")
    _reset_with(env, drawer=assets.DRAWER_UPPER, slider=env.tabletop.layout.slide_upper)
    assert agent.feasible("close_drawer") and agent.feasible("move_slider_right")


def test_free_moves_from_low_in_front_of_the_desk_rise_before_crossing_it(closing):
    env = closing(CalvinEnv(scene="D", task="open_drawer", obs_type="state"))
    env.reset(seed=0)
    agent = PlayAgent(env, np.random.default_rng(0))
    rotation = agent.measured().rotation
    agent.cmd = Waypoint(np.array([0.1, -0.45, 0.37]), rotation, 1.0)  # where opening the drawer ends
    path = np.array([a[:3] for a in agent.move((0.1, -0.1, 0.55), settle=False)])
    height = assets.DESK_TOP_Z + FRONT_RISE_CLEARANCE
    # It rises straight up to the clearance height before moving towards the desk (the straight
    # line would be 0.2 m closer to it by then); the drift is millimetres.
    below = path[:, 2] < height - 0.01
    assert below.any() and np.all(np.abs(path[below, :2] - (0.1, -0.45)) < 0.01)
    np.testing.assert_allclose(path[-1], (0.1, -0.1, 0.55), atol=0.01)
    agent.cmd = Waypoint(np.array([0.1, -0.45, 0.37]), rotation, 1.0)
    low = np.array([a[:3] for a in agent.move((0.15, -0.43, 0.36), settle=False)])  # staying in front
    assert low[:, 2].max() < 0.38


def test_switch_grips_take_the_smaller_of_the_two_symmetric_turns(closing):
    env = closing(CalvinEnv(scene="D", task="turn_on_lightbulb", obs_type="state"))
    env.reset(seed=0)
    agent = PlayAgent(env, np.random.default_rng(0))
    tilt = 1.0
    grip = tool_rotation(0.0, tilt)
    for yaw, expect_flip in ((0.3, False), (np.pi - 0.3, True)):
        agent.cmd = Waypoint(np.zeros(3), tool_rotation(yaw, 0.2), 1.0)
        chosen = agent.nearer_grip(grip)
        flipped = grip * Rotation.from_euler("z", np.pi)
        # Either way the fingers close along the same axis: the hand is symmetric about it.
        np.testing.assert_allclose(np.abs(chosen.as_matrix()[:, 1] @ grip.as_matrix()[:, 1]), 1.0, atol=1e-9)
        np.testing.assert_allclose(chosen.as_matrix()[:, 2], grip.as_matrix()[:, 2], atol=1e-9)
        expected = flipped if expect_flip else grip
        assert (chosen * expected.inv()).magnitude() < 1e-9
        assert (chosen * agent.cmd.rotation.inv()).magnitude() < np.pi / 2


def test_unstack_is_offered_only_for_a_stack_on_blocks_within_reach_in_front_of_the_cabinet(closing):
    env = closing(CalvinEnv(scene="D", task="unstack_block", obs_type="state"))
    agent = PlayAgent(env, np.random.default_rng(0))
    far = (-0.3, -0.05, 0.0)

    def stack(x: float, y: float) -> None:
        _reset_with(env, red=(x, y, np.pi / 2), pink=far)
        obs = env.scene_obs()
        i = BLOCKS_START + BLOCK_DIM * block_order("D").index("blue")
        obs[i : i + 6] = x, y, assets.DESK_TOP_Z + 1.5 * BLOCK_HEIGHT + 0.001, 0.0, 0.0, np.pi / 2
        env.reset(seed=0, options={"scene_obs": obs})

    stack(0.05, -0.12)
    assert agent.unstack_color() == "blue" and agent.feasible("unstack_block")
    stack(REACH_X + 0.03, -0.12)  # beyond REACH_X
    assert agent.unstack_color() is None and not agent.feasible("unstack_block")
    stack(0.05, assets.DOOR_Y[0] - 0.02)  # against the cabinet: the hand would come down on it
    assert agent.unstack_color() is None
    stack(-0.08, -0.12)  # against the button (x -0.12 in D): CALVIN's oracle would not count it
    assert "button" in env.scene_state().blocks["blue"].contacts
    assert agent.unstack_color() is None
    _reset_with(env, red=(0.05, -0.12, np.pi / 2), blue=(0.2, -0.12, np.pi / 2), pink=far)
    assert agent.unstack_color() is None  # no stack at all


def test_crossings_to_the_front_of_a_target_keep_the_gripper_when_asked(closing):
    env = closing(CalvinEnv(scene="D", task="place_in_slider", obs_type="state"))
    env.reset(seed=0)
    agent = PlayAgent(env, np.random.default_rng(0))
    rotation = agent.measured().rotation
    # Holding a block, level with the target: the straight line would run along the door.
    agent.cmd = Waypoint(np.array([0.2, -0.05, 0.55]), rotation, -1.0)
    target = np.array([-0.1, -0.05, 0.6])
    path = np.array(list(fixture_plans.approach_front(agent, target, rotation, back=0.0, ahead=0.08, gripper=None)))
    assert np.all(path[:, 6] == -1.0)  # still closed
    # The hand goes to 8 cm in front of the target, at the target's x, and only then comes to it.
    front = int(np.argmin(path[:, 1]))
    np.testing.assert_allclose(path[front, :2], (target[0], target[1] - 0.08), atol=0.01)
    np.testing.assert_allclose(path[-1, :3], target, atol=0.01)
    agent.cmd = Waypoint(np.array([0.2, -0.05, 0.55]), rotation, -1.0)
    assert list(fixture_plans.approach_front(agent, target, rotation))[-1][6] == 1.0  # by default it opens
