"""The desk geometry the play agent plans with: measured on a loaded desk, it is the one the
procedural desk was built from, and a CALVIN-layout table is measured from its links."""

from __future__ import annotations

import numpy as np
import pytest
from calvin_checkout_standin import write_standin_checkout

from gym_calvin.env import CalvinEnv
from gym_calvin.sim import assets, desk_geometry
from gym_calvin.sim.calvin_checkout import CalvinCheckout, CheckoutError
from gym_calvin.sim.calvin_scene import measure_table
from gym_calvin.sim.scene import PhysicsClient, links_by_name
from gym_calvin.sim.state import BUTTON, DRAWER, SHELF, SLIDE_DOOR, SWITCH
from gym_calvin.sim.urdf import urdf_text, write_urdf

MEASURED = (SLIDE_DOOR, DRAWER, BUTTON, SWITCH, SHELF)
TOLERANCE = 0.003  # m: link bounding boxes carry PyBullet's collision margin, rays a grid's pitch


def measure_procedural(scene: str) -> desk_geometry.DeskGeometry:
    client = PhysicsClient()
    try:
        base, parts = assets.desk_parts(assets.get_layout(scene))
        desk = client.loadURDF(write_urdf(urdf_text("desk", base, parts)), useFixedBase=True)
        links = links_by_name(client, desk)
        return desk_geometry.measure(client, desk, {part: links[part] for part in MEASURED})
    finally:
        client.close()


@pytest.mark.parametrize("scene", assets.SCENES)
def test_the_measured_procedural_desk_is_the_one_it_was_built_from(scene):
    built = desk_geometry.DeskGeometry.from_layout(assets.get_layout(scene))
    measured = measure_procedural(scene)
    for field in built.__dataclass_fields__:
        want, got = getattr(built, field), getattr(measured, field)
        if isinstance(want, desk_geometry.PartBox):
            np.testing.assert_allclose(got.center, want.center, atol=TOLERANCE, err_msg=field)
            np.testing.assert_allclose(got.size, want.size, atol=TOLERANCE, err_msg=field)
        elif isinstance(want, dict):
            assert want.keys() == got.keys()
            for part in want:
                np.testing.assert_allclose(got[part], want[part], atol=1e-4, err_msg=f"{field} {part}")
        elif field == "button_footprint":
            # The pushes keep clear of the button's housing, which on our desk is wider than the button.
            assert got <= want
        else:
            np.testing.assert_allclose(got, want, atol=TOLERANCE, err_msg=field)


def test_a_checkouts_table_is_measured_from_its_links(tmp_path, closing):
    checkout = write_standin_checkout(tmp_path / "calvin_env")
    geometry = measure_table(CalvinCheckout(checkout).table("D"))
    # The stand-in's door and drawer are 5 cm boxes (scaled by 0.8) with a 2 x 3 x 1 cm handle 3 cm out.
    for handle in (geometry.door_handle, geometry.drawer_handle):
        np.testing.assert_allclose(handle.size, np.array([0.02, 0.03, 0.01]) * 0.8, atol=0.004)
    np.testing.assert_allclose(geometry.door_handle.center[[0, 2]], np.array([0.0, 0.7]) * 0.8, atol=0.003)
    np.testing.assert_allclose(geometry.upper[SLIDE_DOOR], 0.35 * 0.8)  # limits scale with the table
    np.testing.assert_allclose(geometry.axes[SLIDE_DOOR], (-1.0, 0.0, 0.0), atol=1e-9)
    env = closing(CalvinEnv(obs_type="state", calvin_env_path=str(checkout)))
    np.testing.assert_allclose(env.tabletop.geometry.door_handle.center, geometry.door_handle.center)


def test_a_table_without_a_handle_is_named(tmp_path, closing):
    checkout = write_standin_checkout(tmp_path / "calvin_env")
    urdf = checkout / "data" / "calvin_table_D" / "urdf" / "calvin_table_D.urdf"
    urdf.write_text(urdf.read_text().replace('xyz="0 -0.04 0"', 'xyz="0 0 0"'))  # handles inside the boxes
    with pytest.raises(CheckoutError, match=r"calvin_table_D.urdf: no handle stands .* out of the slide_door's front"):
        closing(CalvinEnv(obs_type="state", calvin_env_path=str(checkout)))
