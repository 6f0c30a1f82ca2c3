"""The desk's geometry that the scripted play agent plans with, read from the loaded desk.

World coordinates in metres, every moving part at joint position 0 (a part at joint value q sits
`q * axis` away). For our procedural desk the figures are those it was built from
(`gym_calvin.sim.assets`); for CALVIN's tables (`gym_calvin.sim.calvin_scene`) they are measured on
the loaded URDF: link bounding boxes, rays cast at one link at a time, and the joints' limits and
directions. A handle is what stands more than HANDLE_MIN_DEPTH in front of its door or drawer;
the measurement and the procedural figures agree within a few millimetres on our desk (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gym_calvin.sim import assets
from gym_calvin.sim.bullet import pybullet
from gym_calvin.sim.state import BUTTON, DRAWER, SHELF, SLIDE_DOOR, SWITCH

# Our design: the ray grid's pitch, and how far a handle stands in front of its panel at least.
RAY_PITCH = 0.004
HANDLE_MIN_DEPTH = 0.01
JOINT_PROBE = 0.01  # m a joint is moved to read the world direction it moves its link


@dataclass(frozen=True)
class PartBox:
    """An axis-aligned box at joint position 0: centre and full edge lengths."""

    center: np.ndarray
    size: np.ndarray

    @classmethod
    def between(cls, lo, hi) -> PartBox:
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        return cls(center=(lo + hi) / 2, size=hi - lo)


@dataclass(frozen=True)
class DeskGeometry:
    desk_half_x: float  # the desk top spans x in [-desk_half_x, desk_half_x]
    desk_front_y: float  # y of the desk top's front edge
    desk_top_z: float
    door_x: tuple[float, float]  # the sliding door's x-span
    door_front_y: float  # the door's front face at its foot
    door_handle: PartBox
    shelf_x: tuple[float, float]  # the plank inside the cabinet
    shelf_top_z: float
    drawer_x: float  # the drawer's centre
    drawer_width: float
    drawer_floor_top_z: float
    drawer_handle: PartBox
    # The drawer's front panel, from its front face back to the desk's front edge.
    drawer_panel: PartBox
    button_xy: tuple[float, float]
    button_top_z: float
    button_footprint: float  # edge of the button's square housing
    switch_center: np.ndarray  # the switch knob's centre
    axes: dict[str, np.ndarray]  # part -> the world direction its joint moves it
    upper: dict[str, float]  # part -> its joint's upper limit (lower limits are 0)

    def moved_point(self, part: str, point: np.ndarray, q: float) -> np.ndarray:
        """A point of `part` (given at joint position 0) with the part's joint at `q`."""
        return point + q * self.axes[part]

    def moved(self, part: str, box: PartBox, q: float) -> tuple[np.ndarray, np.ndarray]:
        """Centre and size of a box of `part` with the part's joint at `q`."""
        return self.moved_point(part, box.center, q), box.size

    @classmethod
    def from_layout(cls, layout: assets.SceneLayout) -> DeskGeometry:
        """The figures our procedural desk of `layout` is built from."""
        _, parts = assets.desk_parts(layout)
        parts = {part.name: part for part in parts}

        def box(part: str, index: int) -> PartBox:
            spec = parts[part].boxes[index]
            return PartBox(center=np.asarray(spec.center), size=np.asarray(spec.size))

        return cls(
            desk_half_x=assets.DESK_HALF_X,
            desk_front_y=-assets.DESK_HALF_Y,
            desk_top_z=assets.DESK_TOP_Z,
            door_x=layout.door_x,
            door_front_y=assets.DOOR_Y[0],
            door_handle=box(SLIDE_DOOR, 1),
            shelf_x=layout.shelf_x,
            shelf_top_z=assets.SHELF_TOP_Z,
            drawer_x=layout.drawer_x,
            drawer_width=assets.DRAWER_WIDTH,
            drawer_floor_top_z=assets.DRAWER_FLOOR_TOP_Z,
            drawer_handle=box(DRAWER, 1),
            drawer_panel=box(DRAWER, 0),
            button_xy=layout.button_xy,
            button_top_z=assets.BUTTON_TOP_Z,
            button_footprint=assets.BUTTON_FOOTPRINT,
            switch_center=box(SWITCH, 0).center,
            axes={name: np.asarray(parts[name].axis) for name in (SLIDE_DOOR, DRAWER, BUTTON, SWITCH)},
            upper={name: parts[name].upper for name in (SLIDE_DOOR, DRAWER, BUTTON, SWITCH)},
        )


class _LinkProbe:
    """Rays and bounding boxes of one link at a time of a desk loaded alone into its own client."""

    def __init__(self, client, desk: int, links: dict[str, int]):
        self._p, self.desk, self.links = client, desk, links
        # Each link in a collision group of its own, above Bullet's six default groups; a ray hits the
        # links whose groups its mask holds. Every link's mask holds group 1, that of PyBullet's rays.
        self._groups = {link: 64 << i for i, link in enumerate([-1, *links.values()])}
        for link, group in self._groups.items():
            client.setCollisionFilterGroupMask(desk, link, group, group | 1)

    def aabb(self, part: str | None) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self._p.getAABB(self.desk, self._link(part))
        return np.array(lo), np.array(hi)

    def _link(self, part: str | None) -> int:
        return -1 if part is None else self.links[part]

    def hits(self, part: str | None, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """Where rays from `start` to `end` (N x 3) first meet the part's link; NaN for a miss."""
        results, batch = [], pybullet.MAX_RAY_INTERSECTION_BATCH_SIZE
        for i in range(0, len(start), batch):
            results += self._p.rayTestBatch(
                start[i : i + batch].tolist(),
                end[i : i + batch].tolist(),
                collisionFilterMask=self._groups[self._link(part)],
            )
        return np.array([r[3] if r[0] == self.desk else (np.nan,) * 3 for r in results])

    def front_depths(self, part: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A grid over the link's x-z extent: the x's, the z's and (z by x) the y where a ray
        along +y first meets the link (NaN where it misses)."""
        lo, hi = self.aabb(part)
        xs = np.arange(lo[0] + RAY_PITCH / 2, hi[0], RAY_PITCH)
        zs = np.arange(lo[2] + RAY_PITCH / 2, hi[2], RAY_PITCH)
        grid_x, grid_z = np.meshgrid(xs, zs)
        start = np.stack([grid_x.ravel(), np.full(grid_x.size, lo[1] - 0.1), grid_z.ravel()], axis=1)
        end = start + (0.0, hi[1] - lo[1] + 0.2, 0.0)
        return xs, zs, self.hits(part, start, end)[:, 1].reshape(grid_x.shape)

    def down_hit_z(self, part: str | None, x: float, y: float) -> float:
        lo, hi = self.aabb(part)
        return float(self.hits(part, np.array([[x, y, hi[2] + 0.1]]), np.array([[x, y, lo[2] - 0.1]]))[0, 2])

    def axis(self, part: str) -> np.ndarray:
        """The world direction in which the part's joint, moved up from 0, moves its link."""
        link = self.links[part]
        before = np.array(self._p.getLinkState(self.desk, link)[4])
        self._p.resetJointState(self.desk, link, JOINT_PROBE)
        after = np.array(self._p.getLinkState(self.desk, link)[4])
        self._p.resetJointState(self.desk, link, 0.0)
        return (after - before) / np.linalg.norm(after - before)


def _handle_and_panel(part: str, xs, zs, depth) -> tuple[PartBox, float, np.ndarray]:
    """The handle (what stands HANDLE_MIN_DEPTH in front of each row's panel), the panel's front y
    behind the handle, and the rows the rays met: their z's and the panel's front y in each (the
    row's upper quartile of depth, as a handle may cover half a row: CALVIN's drawer)."""
    hit_rows = ~np.all(np.isnan(depth), axis=1)
    zs, depth = zs[hit_rows], depth[hit_rows]
    panel = np.nanpercentile(depth, 75, axis=1)
    handle = depth < panel[:, None] - HANDLE_MIN_DEPTH
    if not handle.any():
        raise ValueError(f"no handle stands {HANDLE_MIN_DEPTH} m or more out of the {part}'s front")
    rows, cols = np.nonzero(handle)
    half = RAY_PITCH / 2
    panel_behind = float(np.min(panel[np.unique(rows)]))
    box = PartBox.between(
        (xs[cols].min() - half, float(np.nanmin(depth[handle])), zs[rows].min() - half),
        (xs[cols].max() + half, panel_behind, zs[rows].max() + half),
    )
    return box, panel_behind, (zs, panel)


def measure(client, desk: int, links: dict[str, int]) -> DeskGeometry:
    """Measure a desk at joint position 0 that was loaded alone into `client` (which this changes:
    collision filters). `links`: the link of each of SLIDE_DOOR, DRAWER, BUTTON, SWITCH and SHELF; the
    joint of a part is the joint whose child is its link."""
    probe = _LinkProbe(client, desk, links)
    desk_lo, desk_hi = probe.aabb(None)
    door_lo, door_hi = probe.aabb(SLIDE_DOOR)
    shelf_lo, shelf_hi = probe.aabb(SHELF)
    drawer_lo, drawer_hi = probe.aabb(DRAWER)
    button_lo, button_hi = probe.aabb(BUTTON)
    switch_lo, switch_hi = probe.aabb(SWITCH)

    door_handle, _, (_, door_fronts) = _handle_and_panel(SLIDE_DOOR, *probe.front_depths(SLIDE_DOOR))
    drawer_handle, panel_front, (drawer_zs, drawer_fronts) = _handle_and_panel(DRAWER, *probe.front_depths(DRAWER))
    drawer_x = float((drawer_lo[0] + drawer_hi[0]) / 2)
    panel_zs = drawer_zs[np.abs(drawer_fronts - panel_front) < HANDLE_MIN_DEPTH]
    panel = PartBox.between(
        (drawer_lo[0], panel_front, panel_zs.min() - RAY_PITCH / 2),
        (drawer_hi[0], desk_lo[1], panel_zs.max() + RAY_PITCH / 2),
    )
    # The drawer's floor, halfway between its front panel and its back, and the desk top in front of it.
    floor_z = probe.down_hit_z(DRAWER, drawer_x, float((panel_front + drawer_hi[1]) / 2))
    top_z = probe.down_hit_z(None, drawer_x, float(desk_lo[1] + 0.03))
    parts = (SLIDE_DOOR, DRAWER, BUTTON, SWITCH)
    return DeskGeometry(
        desk_half_x=float(desk_hi[0]),
        desk_front_y=float(desk_lo[1]),
        desk_top_z=top_z,
        door_x=(float(door_lo[0]), float(door_hi[0])),
        door_front_y=float(np.min(door_fronts)),
        door_handle=door_handle,
        shelf_x=(float(shelf_lo[0]), float(shelf_hi[0])),
        shelf_top_z=float(shelf_hi[2]),
        drawer_x=drawer_x,
        drawer_width=float(drawer_hi[0] - drawer_lo[0]),
        drawer_floor_top_z=floor_z,
        drawer_handle=drawer_handle,
        drawer_panel=panel,
        button_xy=(float((button_lo[0] + button_hi[0]) / 2), float((button_lo[1] + button_hi[1]) / 2)),
        button_top_z=float(button_hi[2]),
        button_footprint=float(max(button_hi[:2] - button_lo[:2])),
        switch_center=(switch_lo + switch_hi) / 2,
        axes={part: probe.axis(part) for part in parts},
        upper={part: float(client.getJointInfo(desk, links[part])[9]) for part in parts},
    )
