"""The static camera layered over its once-rendered fixed geometry gives a full render's image."""

import numpy as np
import pybullet
import pytest

from gym_calvin.env import CalvinEnv
from gym_calvin.sim import camera as camera_module
from gym_calvin.sim.camera import STATIC_CAMERA, FixedCamera, all_shapes, set_visible


def scattered_env(scene: str, seed: int, closing, obs_type: str = "pixels_static") -> CalvinEnv:
    """A reset env with the desk's fixtures at random joint positions and both lights on."""
    env = closing(CalvinEnv(scene=scene, task="long_horizon", obs_type=obs_type))
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    desk = env.tabletop
    for joint, upper in zip(desk.joint_indices.values(), desk.joint_upper_limits(), strict=True):
        env.physics.resetJointState(desk.desk_uid, joint, rng.uniform(0.0, upper))
    desk.led = desk.lightbulb = 1
    desk._show_lights()
    return env


def assert_depth_ties_only(camera: FixedCamera, size: int) -> None:
    """The layered image equals a full render but where the moving and the fixed surface are at
    the same depth to float precision, at a handful of pixels."""
    layered, full = camera.image(size), full_render(camera, size)
    differ = np.any(layered != full, axis=-1)
    _, depth, _, background_depth = camera.layers(size)
    ulps = np.abs(depth[differ] - background_depth[differ]) / np.spacing(background_depth[differ])
    assert np.all(ulps <= 2), ulps
    assert differ.sum() <= 4


def full_render(camera: FixedCamera, size: int) -> np.ndarray:
    camera.layered = False
    try:
        return camera.image(size)
    finally:
        camera.layered = True


@pytest.mark.parametrize(("scene", "seed"), [("A", 1001), ("D", 1000)])
def test_layered_image_is_the_full_render_up_to_depth_ties(scene, seed, closing):
    env = scattered_env(scene, seed, closing)
    camera = env.static_camera
    assert camera.layered
    rng = np.random.default_rng(0)
    for _ in range(12):
        action = rng.uniform(-1, 1, size=7).astype(np.float32)
        env.step(action)
        for size in (STATIC_CAMERA["size"], 100):
            assert_depth_ties_only(camera, size)


def test_layering_leaves_every_colour_as_it_was(closing):
    # A state env renders nothing on reset: the reference is the world before any layered image.
    env = scattered_env("B", 0, closing, obs_type="state")
    full_before = full_render(env.static_camera, 64)
    for _ in range(2):
        env.static_camera.image(64)
        np.testing.assert_array_equal(full_render(env.static_camera, 64), full_before)


def test_the_background_is_the_fixed_links_alone_rendered_once_per_size(closing, monkeypatch):
    env = scattered_env("C", 0, closing, obs_type="state")
    camera = env.static_camera
    renders = []
    real_camera_image = camera_module.camera_image
    monkeypatch.setattr(
        camera_module, "camera_image", lambda client, *args: renders.append(client) or real_camera_image(client, *args)
    )
    _, _, background_rgb, background_depth = camera.layers(64)
    assert len(renders) == 2 and renders[0] is not env.physics  # the copy's background, then the frame
    env.step(np.zeros(7, dtype=np.float32))
    camera.layers(64)
    assert len(renders) == 3  # the background is kept
    # It is what the world itself shows with everything but the fixed links hidden.
    fixed = set(env.tabletop.fixed_links())
    set_visible(env.physics, [s for s in all_shapes(env.physics) if (s.body, s.link) not in fixed], False)
    rgb, depth = real_camera_image(env.physics, pybullet.ER_TINY_RENDERER, 64, camera._view, camera._projection)
    np.testing.assert_array_equal(rgb, background_rgb)
    np.testing.assert_array_equal(depth, background_depth)


def test_a_rebuilt_world_is_layered_alike_and_close_disconnects_the_copy(closing):
    env = scattered_env("A", 1001, closing)
    env.reset(seed=1002)  # a rebuilt world
    env.step(np.zeros(7, dtype=np.float32))
    assert_depth_ties_only(env.static_camera, STATIC_CAMERA["size"])
    copy = env.static_camera._copy
    env.close()
    assert not pybullet.getConnectionInfo(physicsClientId=copy.id)["isConnected"]


def test_fix_links_refuses_a_link_without_visual_shapes_and_layering_needs_tiny(closing):
    env = closing(CalvinEnv(scene="D", obs_type="state"))
    camera = env.static_camera
    with pytest.raises(ValueError, match=r"these \(body, link\) have none: \[\(999, -1\)\]"):
        camera.fix_links([(env.tabletop.desk_uid, -1), (999, -1)])
    other = FixedCamera(env.physics, pybullet.ER_BULLET_HARDWARE_OPENGL, camera._view, camera._projection, None)
    assert not other.layered
    with pytest.raises(ValueError, match="TinyRenderer"):
        other.layered = True
