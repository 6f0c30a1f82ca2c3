"""Shared fixtures."""

import pytest


@pytest.fixture
def closing():
    """`closing(env)` returns env and closes it when the test ends, pass or fail."""
    opened = []

    def register(resource):
        opened.append(resource)
        return resource

    yield register
    for resource in reversed(opened):
        resource.close()


@pytest.fixture
def dataset_stub(tmp_path):
    """A directory that passes for a LeRobot dataset where only its path matters (meta/info.json)."""
    root = tmp_path / "play"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{}")
    return root
