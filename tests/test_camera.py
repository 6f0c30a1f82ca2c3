"""The static camera layered over its once-rendered fixed geometry gives a full render's image."""

import numpy as np
import pytest

from gym_calvin.env import STATIC_CAMERA, CalvinEnv
from gym_calvin.sim.camera import FixedCamera, visual_shapes


def scattered_env(scene: str, seed: int, closing) -> CalvinEnv:
    """A reset env with the desk's fixtures at random joint positions and both lights on."""
    env = closing(CalvinEnv(scene=scene, task="long_horizon", obs_type="pixels_static"))
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    desk = env.tabletop
    for joint, upper in zip(desk.joint_indices.values(), desk.joint_upper_limits(), strict=True):
        env.physics.resetJointState(desk.desk_uid, joint, rng.uniform(0.0, upper))
    desk.led = desk.lightbulb = 1
    desk._show_lights()
    return env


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
            layered, full = camera.image(size), full_render(camera, size)
            differ = np.any(layered != full, axis=-1)
            # Only where the moving and the fixed surface are at the same depth to float precision.
            _, depth, _, background_depth = camera.layers(size)
            ulps = np.abs(depth[differ] - background_depth[differ]) / np.spacing(background_depth[differ])
            assert np.all(ulps <= 2), ulps
            assert differ.sum() <= 4


def test_layering_leaves_every_colour_as_it_was(closing):
    env = scattered_env("B", 0, closing)
    before = {body: visual_shapes(env.physics, body) for body in range(env.physics.getNumBodies())}
    full_before = full_render(env.static_camera, 64)
    env.static_camera.image(64)
    after = {body: visual_shapes(env.physics, body) for body in range(env.physics.getNumBodies())}
    assert after == before
    np.testing.assert_array_equal(full_render(env.static_camera, 64), full_before)


def test_the_background_is_the_fixed_geometry_alone_drawn_once_per_env(closing):
    env = scattered_env("C", 0, closing)
    camera = env.static_camera
    rgb, _, background_rgb, background_depth = camera.layers(64)
    # The moving bodies alone leave the desk's body out: the two layers differ, the background
    # has pixels the moving layer lacks.
    assert np.any(rgb != background_rgb)
    assert np.any(background_depth < 1.0)
    env.step(np.zeros(7, dtype=np.float32))
    np.testing.assert_array_equal(camera.layers(64)[2], background_rgb)
    env.reset(seed=1)  # a rebuilt world: its fixed links are hidden per frame, the layers still agree
    layered, full = camera.image(64), full_render(camera, 64)
    assert np.any(layered != full, axis=-1).sum() <= 4


def test_fix_links_refuses_a_link_without_visual_shapes(closing):
    env = closing(CalvinEnv(scene="D", obs_type="state"))
    camera = env.static_camera
    with pytest.raises(ValueError, match="every fixed link needs a visual shape"):
        camera.fix_links([(env.tabletop.desk_uid, -1), (999, -1)])
