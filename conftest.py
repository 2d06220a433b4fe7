"""Project-wide pytest fixtures and hooks."""

from __future__ import annotations

import pytest

from canhil.codec import Network

REALTIME_RERUNS = 2
"""Wall-clock tests on a shared machine may meet a burst of load: they get this many reruns."""


@pytest.fixture(scope="session")
def network() -> Network:
    """The project DBC."""
    return Network()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if item.get_closest_marker("realtime") and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(reruns=REALTIME_RERUNS, reruns_delay=1))
