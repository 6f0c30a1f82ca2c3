"""`CalvinEnv`: the CALVIN tabletop as a Gymnasium env, for one task or CALVIN's 5-task chains.

Observation (a dict, the keys LeRobot maps to `observation.*`):
- "pixels": {"static": 200x200x3 uint8, "gripper": 84x84x3 uint8} (see `obs_type`),
- "agent_pos": CALVIN's robot_obs (15) float32,
- "environment_state": CALVIN's scene_obs (24) float32 with the blocks always as red, blue, pink
  (`gym_calvin.sim.scene.to_rgb_order`); `scene_obs()` gives the scene's own CALVIN order.

Goal images ("pixels"/"goal") are added by the `gym_calvin.goal_images.GoalImages` wrapper, which
`gym.make(..., goal_type="image")` and the LeRobot env config apply; this module knows only
language goals.

Action (7), in one of the modes of `gym_calvin.sim.action_modes`: relative (default)
`[dx, dy, dz, droll, dpitch, dyaw, gripper]` in [-1, 1], scaled by 0.02 m / 0.05 rad and added to an
internal target pose that starts at the measured tool pose; absolute (CALVIN's `actions`: the target
pose itself); or "absolute_rotvec", that target with its orientation as a rotation vector. Values
outside the action space are clipped to it; the gripper opens for a positive value and closes otherwise.
"""

from __future__ import annotations

import importlib.util

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gym_calvin.episodes import make_episode
from gym_calvin.protocol import chains, scene_states
from gym_calvin.protocol.chains import LONG_HORIZON, SymbolicState
from gym_calvin.protocol.language import EVAL_SENTENCES, TRAIN_SENTENCES
from gym_calvin.sim.action_modes import ACTION_DIM, get_action_mode
from gym_calvin.sim.assets import BLOCK_HEIGHT, SCENES
from gym_calvin.sim.bullet import pybullet
from gym_calvin.sim.calvin_checkout import CalvinCheckout, resolve_checkout_path
from gym_calvin.sim.calvin_scene import CalvinPanda, load_calvin_tabletop
from gym_calvin.sim.camera import STATIC_CAMERA, FixedCamera, camera_image, camera_settings
from gym_calvin.sim.robot import PandaRobot
from gym_calvin.sim.scene import CONTROL_HZ, SUBSTEPS, PhysicsClient, TabletopScene
from gym_calvin.sim.scene_obs import SCENE_OBS_DIM, to_rgb_order
from gym_calvin.sim.state import SceneState

ROBOT_OBS_DIM = 15
OBS_TYPES = ("pixels_agent_pos", "pixels_static", "state")
RENDERERS = ("tiny", "egl")
LANGUAGE_GOAL_TYPES = ("language", "train_language")


# Finger opening that closes the gripper on the 4 cm side of a block (CALVIN's block height).
GRASPED_BLOCK_OPENING = BLOCK_HEIGHT
# The inverse kinematics that brings the hand to a grasped block's start position: at most this many
# solves until the tool-centre point is this close (m).
IK_MAX_SOLVES = 20
IK_TOLERANCE = 5e-4


def _check_choice(name: str, value: str, choices) -> None:
    if value not in choices:
        raise ValueError(f"Unknown {name} {value!r}; valid values: {', '.join(choices)}")


def check_settings(scene: str, obs_type: str, action_mode: str, renderer: str, render_size: int) -> None:
    """The checks of the env's settings, shared by `CalvinEnv` and LeRobot's `CalvinEnvConfig`."""
    _check_choice("scene", scene, SCENES)
    _check_choice("obs_type", obs_type, OBS_TYPES)
    get_action_mode(action_mode)
    _check_choice("renderer", renderer, RENDERERS)
    if not isinstance(render_size, int) or render_size < 1:
        raise ValueError(f"render_size must be a positive int (pixels), got {render_size!r}")


def load_world(
    client: PhysicsClient, scene: str, checkout: CalvinCheckout | None = None
) -> tuple[PandaRobot, TabletopScene]:
    """The robot and one scene's tabletop, loaded into an empty client: our procedural ones, or
    CALVIN's own from a calvin_env checkout."""
    if checkout is None:
        robot = PandaRobot(client)
        return robot, TabletopScene(client, scene, robot.uid)
    robot = CalvinPanda(client, checkout.robot(scene))
    bodies = load_calvin_tabletop(client, checkout, scene)
    return robot, TabletopScene(client, scene, robot.uid, bodies, deterministic_pairs=False)


class CalvinEnv(gym.Env):
    """CALVIN's tabletop with a Panda, in scene A, B, C or D.

    ## Description
    A Franka Panda at a desk with a drawer, a sliding door, a button that toggles a green LED, a
    switch that toggles a lightbulb, and three blocks (red, blue, pink). An episode is one of CALVIN's
    1000 evaluation chains of 5 instructions (`task="long_horizon"`), one of its 34 tasks, or free play.

    ## Action Space
    `Box(7)`, float32, in the mode `action_mode` names (`gym_calvin.sim.action_modes`): "relative"
    (CALVIN's rel_actions in [-1, 1]), "absolute" (the target tool pose, Euler angles) or
    "absolute_rotvec" (its orientation as a rotation vector). Values outside the box are clipped.

    ## Observation Space
    `Dict`: "agent_pos" (15, CALVIN's robot_obs), "environment_state" (24, CALVIN's scene_obs, blocks
    as red, blue, pink), and for `obs_type` "pixels_agent_pos" / "pixels_static" "pixels" with
    "static" (200x200x3) and "gripper" (84x84x3) uint8 images.

    ## Rewards
    1 each time the current (sub)task's oracle fires (CALVIN's `Tasks`: `gym_calvin.protocol.tasks`), else 0.

    ## Starting State
    long_horizon: the chain's start state by CALVIN's rule (reset option "chain_index"; without it a
    seeded reset runs chain `chain_index(seed)`, an unseeded one a random chain). A task: a random
    start state in which the task applies; a block that starts in the hand is held over the table
    (`scene_states.grasped_block_pos`). free_play: one of CALVIN's start states. Reset options
    "scene_obs" (24, CALVIN's block order) and "robot_obs" (15) start from a given state instead;
    other keys are ignored (LeRobot adds its own).

    ## Episode End
    `terminated` when every (sub)task is done: 5 in a chain, 1 for a task. `truncated` when the
    current (sub)task runs out of CALVIN's 360 steps: a time limit, not a terminal state, so a value
    function should bootstrap through it. `info["is_success"]` is True once all are done, and
    `info["completed"]` counts the finished subtasks. LeRobot's rollout ends an episode on either flag
    and reads success from `info`, which is how CALVIN counts a chain. free_play never ends.
    Stepping after the end, or before the first reset, is an error.

    ## Arguments
    scene, task, obs_type, action_mode, renderer ("tiny": TinyRenderer, "egl": PyBullet's EGL, the
    look of CALVIN's dataset), render_mode ("rgb_array"), render_size (pixels of `render()`),
    goal_type ("language": the instruction is `task_description`, CALVIN's evaluation sentence;
    "train_language": our first training paraphrase instead, which tells language generalisation from
    control), calvin_env_path (a calvin_env checkout to build CALVIN's own scene, robot and cameras
    from, `gym_calvin.sim.calvin_checkout`; $CALVIN_ENV_PATH when not given; neither: our procedural
    scene). `gym.make("gym_calvin/<task>-v0", goal_type="image")` adds goal images
    (`gym_calvin.goal_images`).

    ## Version History
    - v0: CALVIN's protocol (chains, start states, oracles as calvin_env judges them), procedural or
      CALVIN's own scenes; a subtask's time limit is `truncated`.

    One class, as Gymnasium's own envs are (spaces, seeding, reset, step, rendering and the chain's
    bookkeeping in one place), so it is longer than our other classes; the simulation is `sim/`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}

    def __init__(
        self,
        scene: str = "D",
        task: str = LONG_HORIZON,
        obs_type: str = "pixels_agent_pos",
        action_mode: str = "relative",
        renderer: str = "tiny",
        render_mode: str | None = "rgb_array",
        goal_type: str = "language",
        render_size: int = STATIC_CAMERA["size"],
        calvin_env_path: str | None = None,
    ):
        check_settings(scene, obs_type, action_mode, renderer, render_size)
        self._episode = make_episode(task)
        _check_choice("goal_type", goal_type, LANGUAGE_GOAL_TYPES)
        if render_mode is not None:
            _check_choice("render_mode", render_mode, self.metadata["render_modes"])
        self.render_size = render_size
        self.scene = scene
        self.task = task
        self.obs_type = obs_type
        self.action_mode = action_mode
        self._action_mode = get_action_mode(action_mode)
        self.render_mode = render_mode
        self.goal_type = goal_type
        root = resolve_checkout_path(calvin_env_path)
        self.checkout = None if root is None else CalvinCheckout(root)
        self.calvin_env_path = None if root is None else str(root)
        static, gripper = camera_settings(self.checkout)
        self._camera_sizes = {"static": static["size"], "gripper": gripper["size"]}

        self._p = PhysicsClient()
        self.renderer = renderer
        self._renderer = self._start_renderer(renderer)
        self._static_view = self._p.computeViewMatrix(static["eye"], static["target"], static["up"])
        self._static_projection = self._p.computeProjectionMatrixFOV(static["fov"], 1.0, static["near"], static["far"])
        checkout = self.checkout
        self._static_camera = FixedCamera(
            self._p,
            self._renderer,
            self._static_view,
            self._static_projection,
            load_world=lambda client: load_world(client, scene, checkout)[1].fixed_links(),
        )
        if checkout is not None:
            # Full renders, so that the images are calvin_env's to the pixel (a layered image can differ
            # from a full render where two surfaces tie in depth; BENCHMARKS.md, "CALVIN's own scenes
            # against calvin_env").
            self._static_camera.layered = False
        self._build_world()
        self._gripper_projection = self._p.computeProjectionMatrixFOV(
            gripper["fov"], 1.0, gripper["near"], gripper["far"]
        )

        low, high = (np.array(bound, dtype=np.float32) for bound in (self._action_mode.low, self._action_mode.high))
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        observation = {
            "agent_pos": spaces.Box(-np.inf, np.inf, shape=(ROBOT_OBS_DIM,), dtype=np.float32),
            "environment_state": spaces.Box(-np.inf, np.inf, shape=(SCENE_OBS_DIM,), dtype=np.float32),
        }
        cameras = {"pixels_agent_pos": ("static", "gripper"), "pixels_static": ("static",), "state": ()}[obs_type]
        self._cameras = cameras
        if cameras:
            sizes = self._camera_sizes
            observation["pixels"] = spaces.Dict(
                {c: spaces.Box(0, 255, shape=(sizes[c], sizes[c], 3), dtype=np.uint8) for c in cameras}
            )
        self.observation_space = spaces.Dict(observation)

        self._needs_reset = True

    # --- rendering ----------------------------------------------------------------------------

    def _start_renderer(self, renderer: str) -> int:
        if renderer == "tiny":
            return pybullet.ER_TINY_RENDERER
        egl = importlib.util.find_spec("eglRenderer")
        plugin = -1 if egl is None else self._p.loadPlugin(egl.origin, "_eglRendererPlugin")
        if plugin < 0:
            raise RuntimeError(
                "renderer='egl' needs PyBullet's eglRenderer plugin and a working EGL driver, "
                "which could not be loaded here; use renderer='tiny' (CPU) instead"
            )
        return pybullet.ER_BULLET_HARDWARE_OPENGL

    def render_static(self) -> np.ndarray:
        return self._static_camera.image(self._camera_sizes["static"])

    def render_gripper(self) -> np.ndarray:
        view = self._robot.gripper_camera_view()
        return camera_image(self._p, self._renderer, self._camera_sizes["gripper"], view, self._gripper_projection)[0]

    def render(self) -> np.ndarray:
        """The static camera's RGB image at render_size (200, its observation size, by default): the
        frames of lerobot-eval's videos, which cost a render at every step of a recorded episode."""
        return self._static_camera.image(self.render_size)

    # --- state --------------------------------------------------------------------------------

    @property
    def physics(self) -> PhysicsClient:
        """The PyBullet client (for tools and tests that need to poke the simulation). The static
        camera draws the desk's body and the ground once: move or recolour them only with
        `static_camera.layered = False`."""
        return self._p

    @property
    def static_camera(self) -> FixedCamera:
        return self._static_camera

    @property
    def robot(self) -> PandaRobot:
        return self._robot

    @property
    def tabletop(self) -> TabletopScene:
        return self._scene

    def scene_obs(self) -> np.ndarray:
        """CALVIN's scene_obs (24) with the blocks in this scene's CALVIN order."""
        return self._scene.scene_obs()

    def robot_obs(self) -> np.ndarray:
        return self._robot.robot_obs()

    def scene_state(self) -> SceneState:
        return self._scene.scene_state()

    @property
    def subtasks(self) -> tuple[str, ...]:
        return self._episode.subtasks

    @property
    def current_subtask(self) -> str | None:
        """The subtask being attempted (None in free play)."""
        return self._episode.current_subtask

    @property
    def task_description(self) -> str:
        """CALVIN's evaluation sentence of the current subtask (LeRobot feeds it to the policy),
        our first training paraphrase of it with goal_type "train_language"."""
        if self.current_subtask is None:
            raise RuntimeError(f"task_description needs a task: call reset() first ({self.task!r} has none)")
        if self.goal_type == "train_language":
            return TRAIN_SENTENCES[self.current_subtask][0]
        return EVAL_SENTENCES[self.current_subtask]

    def subtask_index(self) -> int:
        """The index of the current subtask in `subtasks` (the last one once all are done)."""
        return min(self._episode.completed, len(self.subtasks) - 1)

    def _observation(self) -> dict:
        obs = {
            "agent_pos": self._robot.robot_obs().astype(np.float32),
            "environment_state": to_rgb_order(self._scene.scene_obs(), self.scene).astype(np.float32),
        }
        pixels = {}
        if self._cameras:
            pixels["static"] = self.render_static()
            if "gripper" in self._cameras:
                pixels["gripper"] = self.render_gripper()
        if pixels:
            obs["pixels"] = pixels
        return obs

    def _info(self) -> dict:
        episode = self._episode
        return {
            "is_success": episode.is_success,
            "completed": episode.completed,
            "subtask": episode.current_subtask,
            "chain_index": episode.chain_index,
            "tasks": episode.subtasks,
        }

    # --- episode ------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        symbolic = self._episode.start(self.np_random, seed, options)
        scene_obs = options.get("scene_obs")
        if scene_obs is None:
            # A chain starts where CALVIN's chain does: its slot order and yaws come from the state.
            rng = scene_states.calvin_state_rng(symbolic) if self._episode.calvin_start else self.np_random
            scene_obs = scene_states.initial_scene_obs(symbolic, self.scene, rng)
        if self._world_used:
            self._p.resetSimulation()
            self._build_world()
        self._world_used = True
        self._scene.set_scene_obs(scene_obs)
        self._reset_robot(options.get("robot_obs"), None if symbolic is None or "scene_obs" in options else symbolic)
        if self.checkout is not None:
            self._p.stepSimulation()  # calvin_env's reset ends with one physics step
        else:
            self._p.performCollisionDetection()

        self._episode.begin(self._scene.scene_state())
        self._needs_reset = False
        return self._observation(), self._info()

    def _build_world(self):
        """Load the robot and the scene into an empty simulation.

        Every episode after the first starts in a rebuilt world: Bullet keeps contact pairs and their
        warm-start impulses across teleports and even across restoreState, and drops stale pairs a
        few at a time, so an episode's physics would otherwise depend on the episodes before it.
        """
        self._robot, self._scene = load_world(self._p, self.scene, self.checkout)
        self._static_camera.fix_links(self._scene.fixed_links())
        self._world_used = False

    def _reset_robot(self, robot_obs, symbolic: SymbolicState | None):
        if robot_obs is not None:
            robot_obs = np.asarray(robot_obs, dtype=np.float64)
            if robot_obs.shape != (ROBOT_OBS_DIM,) or not np.all(np.isfinite(robot_obs)):
                raise ValueError(f"robot_obs must be {ROBOT_OBS_DIM} finite values, got {robot_obs!r}")
            self._robot.reset(robot_obs[7:14], gripper_opening=robot_obs[6], gripper_action=robot_obs[14])
        elif symbolic is not None and chains.grasped_block(symbolic) is not None:
            # initial_scene_obs put the grasped block over the table: bring the hand there, close on it.
            joints = self._arm_joints_at(scene_states.grasped_block_pos(self.scene))
            self._robot.reset(joints, gripper_opening=GRASPED_BLOCK_OPENING, gripper_action=-1)
        else:
            self._robot.reset()

    def _arm_joints_at(self, tcp_pos: np.ndarray) -> np.ndarray:
        """Arm joints that put the tool-centre point at `tcp_pos` in the neutral orientation.

        The robot's inverse kinematics, solved again from each solution with its aim moved by what
        the last one missed: one solve stops short of a move this long, and the IK's pull towards the
        rest pose leaves a few millimetres however often it is repeated with the same aim.
        """
        robot = self._robot
        robot.reset()
        orientation = self._p.getQuaternionFromEuler(robot.tool_pose()[1].tolist())
        aim = np.array(tcp_pos, dtype=float)
        for _ in range(IK_MAX_SOLVES):
            joints = robot.solve_ik(aim.tolist(), orientation)
            robot.reset(joints)
            miss = tcp_pos - robot.tool_pose()[0]
            if np.linalg.norm(miss) < IK_TOLERANCE:
                return joints
            aim += miss
        raise RuntimeError(f"{robot.urdf_name}: inverse kinematics does not reach the tool position {tcp_pos}")

    def step(self, action):
        if self._needs_reset:
            if self._episode.subtask_start is None:
                raise RuntimeError("Call reset() before step()")
            raise RuntimeError("The episode has ended: call reset() before stepping again")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action}")
        action = np.clip(action, self.action_space.low, self.action_space.high)
        if self._action_mode.is_relative:
            self._robot.apply_relative(action)
        else:
            self._robot.apply_absolute(self._action_mode.to_absolute(action))
        for _ in range(SUBSTEPS):
            self._p.stepSimulation()
        self._scene.update_lights()

        reward, terminated, truncated = self._episode.update(self._scene.scene_state)
        self._needs_reset = terminated or truncated
        return self._observation(), reward, terminated, truncated, self._info()

    def close(self):
        if self._p is not None:
            self._static_camera.close()
            self._p.close()
            self._p = None
