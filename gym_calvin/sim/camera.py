"""CALVIN's two cameras (`STATIC_CAMERA`, `GRIPPER_CAMERA`, or a checkout's: `camera_settings`), and a
fixed camera whose image is the scene's fixed geometry, rendered once, under the moving bodies.

PyBullet's CPU renderer (TinyRenderer) visits every pixel of each front-facing triangle's screen
box, whether the triangle ends up hidden or not, and skips a shape whose colour has alpha 0. The
desk's body fills most of the static camera's view, and with the camera fixed its (and the robot
pedestal's) colour and depth never change: TinyRenderer lights each fragment from its own surface only (we
render without shadows). So `FixedCamera` renders those once per image size (in a copy of the
world, everything else made transparent), and each frame renders the moving bodies alone (the
fixed shapes made transparent) and keeps, pixel by pixel, the nearer of the two: the image one
full render gives, except where a moving surface and a fixed one lie within the depth buffer's
float resolution of each other (the edge of a block resting on the desk), where rounding picks
either colour (tests/test_camera.py).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from gym_calvin.sim.bullet import pybullet
from gym_calvin.sim.calvin_checkout import CalvinCheckout, CheckoutError
from gym_calvin.sim.scene import PhysicsClient

# calvin_env conf/cameras/static.yaml and gripper.yaml (world frame, after the 0.8 scaling).
STATIC_CAMERA = {
    "size": 200,
    "fov": 10.0,
    "near": 0.01,
    "far": 10.0,
    "eye": (2.871459, -2.166602, 2.555160),
    "target": (-0.026242, -0.030233, 0.392000),
    "up": (0.404140, 0.226298, 0.886262),
}
GRIPPER_CAMERA = {"size": 84, "fov": 75.0, "near": 0.01, "far": 2.0}

LinkIds = Iterable[tuple[int, int]]  # (body, link) pairs, link -1 being a body's base


@dataclass(frozen=True)
class VisualShape:
    """One visual shape: its body, link (-1: the base), index among the link's shapes and colour."""

    body: int
    link: int
    index: int
    rgba: tuple[float, float, float, float]


def visual_shapes(client, body: int) -> list[VisualShape]:
    """The body's visual shapes with their current colours, in PyBullet's order."""
    shapes, per_link = [], {}
    for data in client.getVisualShapeData(body):  # a link's shapes in its shapeIndex order
        link = data[1]
        index = per_link.get(link, 0)
        per_link[link] = index + 1
        shapes.append(VisualShape(body, link, index, tuple(data[7])))
    return shapes


def fixed_shapes(client, links: LinkIds) -> list[VisualShape]:
    """The visual shapes of the (body, link) pairs in links, refusing a link that has none."""
    links = set(links)
    shapes = [s for s in all_shapes(client) if (s.body, s.link) in links]
    missing = links - {(s.body, s.link) for s in shapes}
    if missing:
        raise ValueError(f"every fixed link needs a visual shape; these (body, link) have none: {sorted(missing)}")
    return shapes


def all_shapes(client) -> list[VisualShape]:
    return [s for i in range(client.getNumBodies()) for s in visual_shapes(client, client.getBodyUniqueId(i))]


def camera_settings(checkout: CalvinCheckout | None) -> tuple[dict, dict]:
    """The static and gripper cameras: calvin_env's, as we store them or as a checkout holds them."""
    if checkout is None:
        return STATIC_CAMERA, GRIPPER_CAMERA
    cameras = []
    for name in ("static", "gripper"):
        config = checkout.camera(name)
        if config.width != config.height:
            size = f"{config.width}x{config.height}"
            raise CheckoutError(f"the {name} camera of {checkout.root} must be square, got {size}")
        camera = {"size": config.width, "fov": config.fov, "near": config.near, "far": config.far}
        if name == "static":
            camera.update(eye=config.eye, target=config.target, up=config.up)
        cameras.append(camera)
    return cameras[0], cameras[1]


def camera_image(client, renderer: int, size: int, view, projection) -> tuple[np.ndarray, np.ndarray]:
    """One camera image: (size, size, 3) uint8 RGB and (size, size) float32 depth-buffer values."""
    _, _, rgba, depth, _ = client.getCameraImage(
        size, size, view, projection, renderer=renderer, flags=pybullet.ER_NO_SEGMENTATION_MASK
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[..., :3].copy()
    return rgb, np.asarray(depth, dtype=np.float32).reshape(size, size)


def set_visible(client, shapes: Iterable[VisualShape], visible: bool) -> None:
    """Show the shapes in their colours, or make them transparent (TinyRenderer skips them)."""
    for s in shapes:
        rgba = s.rgba if visible else (*s.rgba[:3], 0.0)
        client.changeVisualShape(s.body, s.link, shapeIndex=s.index, rgbaColor=rgba)


class FixedCamera:
    """RGB images of a camera that never moves, over the links that never move nor change colour
    (given by `fix_links` after each world build), rendered once per image size.

    Those links are rendered in a copy of the world, built by `load_world(client)` into an empty
    client (which returns the copy's fixed links), with everything else made transparent: PyBullet
    does not report every shape's colour faithfully (see `fix_links`), so shapes it hides there stay
    hidden. In the world itself only the fixed links are hidden and shown again, in the colours read
    when the world was built. `layered` is on for TinyRenderer only (OpenGL draws transparent shapes
    into its depth buffer); turning it off renders every frame in full (the benchmarks' baseline)."""

    def __init__(self, client, renderer: int, view, projection, load_world: Callable[[PhysicsClient], LinkIds]):
        self._p = client
        self._renderer = renderer
        self._view = view
        self._projection = projection
        self._load_world = load_world
        self._layered = renderer == pybullet.ER_TINY_RENDERER
        self._fixed: list[VisualShape] = []
        self._copy: PhysicsClient | None = None
        self._backgrounds: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def layered(self) -> bool:
        return self._layered

    @layered.setter
    def layered(self, on: bool) -> None:
        if on and self._renderer != pybullet.ER_TINY_RENDERER:
            raise ValueError("layered images need TinyRenderer (renderer='tiny')")
        self._layered = on

    def fix_links(self, links: LinkIds) -> None:
        """Call on a freshly built world: once a shape's colour has been changed, PyBullet reports
        that colour for every shape of its link (it renders each in its own), so the colours to
        restore are read here."""
        self._fixed = fixed_shapes(self._p, links)

    def image(self, size: int) -> np.ndarray:
        """The camera's (size, size, 3) uint8 image of the scene as it is now."""
        if not self.layered:
            return self._render(self._p, size)[0]
        rgb, depth, background_rgb, background_depth = self.layers(size)
        # Strictly nearer, so empty pixels (both at the far depth) keep the background; where a
        # moving and a fixed surface tie in depth, a full render's draw order may pick either.
        return np.where((depth < background_depth)[..., None], rgb, background_rgb)

    def layers(self, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """RGB and depth of the moving bodies alone, then of the fixed links alone (rendered once)."""
        background = self._backgrounds.get(size) or self._render_background(size)
        set_visible(self._p, self._fixed, False)
        try:
            return (*self._render(self._p, size), *background)
        finally:
            set_visible(self._p, self._fixed, True)

    def close(self) -> None:
        if self._copy is not None:
            self._copy.close()
            self._copy = None

    def _render_background(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        if self._copy is None:
            self._copy = PhysicsClient()
            fixed = set(self._load_world(self._copy))
            set_visible(self._copy, [s for s in all_shapes(self._copy) if (s.body, s.link) not in fixed], False)
        self._backgrounds[size] = self._render(self._copy, size)
        return self._backgrounds[size]

    def _render(self, client, size: int) -> tuple[np.ndarray, np.ndarray]:
        return camera_image(client, self._renderer, size, self._view, self._projection)
