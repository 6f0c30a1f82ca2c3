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
