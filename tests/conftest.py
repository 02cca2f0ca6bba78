"""Shared fixtures."""

from __future__ import annotations

import pytest

from core.params import Manipulator, testbed


@pytest.fixture(scope="session")
def manip() -> Manipulator:
    return testbed()
