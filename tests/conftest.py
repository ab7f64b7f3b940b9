"""Shared fixtures: a real Zenoh router on an ephemeral loopback port, and client sessions.

The helpers behind them (Router, service processes, waiting) are in services_helpers.py;
REPO and Router are re-exported here for the tests that import them from conftest.
"""

from __future__ import annotations

import pytest

from tests.services_helpers import REPO, Router

__all__ = ["REPO", "Router"]


@pytest.fixture
def router():
    r = Router()
    yield r
    r.stop()


@pytest.fixture(scope="module")
def module_router():
    r = Router()
    yield r
    r.stop()
