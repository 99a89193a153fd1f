"""Shared synthetic two-view data for the geometry tests: random 3-D points seen from two robot poses."""

import pytest

from frontend.camera import PinholeCamera


@pytest.fixture
def camera():
    return PinholeCamera()
