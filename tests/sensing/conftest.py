"""Fixtures for the sensing tests: real paced MJPEG sources on 127.0.0.1 (helper processes)."""

from __future__ import annotations

import pytest

from edgeflow.core.optional import is_available
from edgeflow.sensing.source import PacedSource

BACKENDS = ["legacy", "gstreamer"]

needs_gi = pytest.mark.skipif(
    not is_available("gi"), reason="PyGObject not installed (pip install 'edgeflow[sensing]')"
)


def backend_params():
    return [pytest.param("legacy"), pytest.param("gstreamer", marks=needs_gi)]


@pytest.fixture(scope="module")
def shared_source():
    """One live source for the read-only tests of a module (short cycle: starts in well under a second)."""
    with PacedSource(640, 480, 10, cycle=30) as src:
        yield src


@pytest.fixture
def own_source():
    """A source a test may pause, kill and restart (on the same port)."""
    src = PacedSource(640, 480, 10, cycle=30)
    src.start()
    yield src
    src.stop()
