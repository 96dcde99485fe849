"""Shared test helpers: the repository root, waiting on conditions (never bare sleeps), loopback
endpoints, unique rigs. Import them as ``from tests.conftest import REPO, wait_for, unique_rig``."""

from __future__ import annotations

import time
import uuid
from pathlib import Path
from typing import Callable, TypeVar

import pytest

T = TypeVar("T")

REPO = Path(__file__).resolve().parents[1]
"""The repository root (scenario files, docs, subprocess working directory)."""


def wait_for(cond: Callable[[], T], timeout_s: float, what: str, period_s: float = 0.02) -> T:
    """Poll ``cond`` until it returns something truthy (returned) or fail after ``timeout_s``.

    The timeout only bounds the wait; nothing is asserted about how long it took."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(period_s)


def unique_rig(prefix: str = "t") -> str:
    """A rig name no other test (or concurrent run on this machine) uses."""
    return f"{prefix}{uuid.uuid4().hex[:10]}"


def loopback_endpoint() -> str:
    """``tcp/127.0.0.1:<port free a moment ago>``."""
    from harness.transport.zenoh_backend import free_tcp_endpoint

    return free_tcp_endpoint()


def pytest_runtest_setup(item: pytest.Item) -> None:
    """The first unit test starts the SocketCAN programs (a qemu guest here) in the background."""
    if item.nodeid.startswith("tests/unit/"):
        from tests.socketcan.conftest import start_soon

        start_soon()


@pytest.fixture
def rig() -> str:
    return unique_rig()
