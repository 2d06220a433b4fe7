"""Shared fixtures."""

from __future__ import annotations

import pytest

from canhil.codec import Network


@pytest.fixture(scope="session")
def network() -> Network:
    """The project DBC."""
    return Network()
