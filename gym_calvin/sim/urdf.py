"""URDF text of a body made of `assets` boxes, written to a content-addressed file (PyBullet
loads bodies from files only)."""

from __future__ import annotations

import hashlib
import os
import tempfile

from gym_calvin.sim.assets import Box, Part


def urdf_text(name: str, base: tuple[Box, ...], parts: tuple[Part, ...] = (), base_mass: float = 0.0) -> str:
    """URDF of a body whose base and child links are made of boxes; link frames sit at the origin."""
    lines = [f'<?xml version="1.0"?>\n<robot name="{name}">', _link_xml("base", base, base_mass)]
    for part in parts:
        lines.append(_link_xml(part.name, part.boxes, part.mass))
        if part.axis is None:
            lines.append(
                f'<joint name="{part.name}_joint" type="fixed"><parent link="base"/>'
                f'<child link="{part.name}"/><origin xyz="0 0 0"/></joint>'
            )
        else:
            lines.append(
                f'<joint name="{part.name}_joint" type="prismatic"><parent link="base"/>'
                f'<child link="{part.name}"/><origin xyz="0 0 0"/><axis xyz="{_fmt(part.axis)}"/>'
                f'<limit lower="0" upper="{part.upper}" effort="1000" velocity="10"/></joint>'
            )
    lines.append("</robot>")
    return "\n".join(lines)


def _link_xml(name: str, boxes: tuple[Box, ...], mass: float) -> str:
    xml = [f'<link name="{name}">']
    if boxes:
        lo = [min(b.center[i] - b.size[i] / 2 for b in boxes) for i in range(3)]
        hi = [max(b.center[i] + b.size[i] / 2 for b in boxes) for i in range(3)]
        com = [(a + b) / 2 for a, b in zip(lo, hi, strict=True)]
        dx, dy, dz = (b - a for a, b in zip(lo, hi, strict=True))
    else:
        com, dx, dy, dz = [0.0, 0.0, 0.0], 0.0, 0.0, 0.0
    # Inertia of a solid box filling the part's bounding box.
    ixx, iyy, izz = (mass / 12 * (dy**2 + dz**2), mass / 12 * (dx**2 + dz**2), mass / 12 * (dx**2 + dy**2))
    xml.append(
        f'<inertial><origin xyz="{_fmt(com)}"/><mass value="{mass}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>'
    )
    for box in boxes:
        origin = f'<origin xyz="{_fmt(box.center)}" rpy="{_fmt(box.rpy)}"/>'
        geometry = f'<geometry><box size="{_fmt(box.size)}"/></geometry>'
        rgba = _fmt(box.rgba)
        # PyBullet shares materials by name within a file, so each colour gets its own name.
        material = f'<material name="rgba {rgba}"><color rgba="{rgba}"/></material>'
        if box.visible:
            xml.append(f"<visual>{origin}{geometry}{material}</visual>")
        xml.append(f"<collision>{origin}{geometry}</collision>")
    xml.append("</link>")
    return "".join(xml)


def _fmt(values) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def write_urdf(text: str) -> str:
    """Write URDF text to a content-addressed file in the temp dir (PyBullet loads only files)."""
    folder = os.path.join(tempfile.gettempdir(), "gym_calvin_urdf")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, hashlib.sha256(text.encode()).hexdigest()[:16] + ".urdf")
    if not os.path.exists(path):
        # Write then rename, so that parallel env workers never read a half-written file.
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path
