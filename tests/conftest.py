"""Shared fixtures."""

from __future__ import annotations

import pytest

from hal.description import RobotDescription, load_description


@pytest.fixture(scope="session")
def anymal() -> RobotDescription:
    return load_description("anymal_b")


@pytest.fixture(scope="session")
def anymal_kinova() -> RobotDescription:
    return load_description("anymal_b_kinova")
