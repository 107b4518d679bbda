"""Fixtures of the service tests."""

from __future__ import annotations

import signal
from collections.abc import Iterator

import pytest

DAEMON_TEST_TIMEOUT = 90  # seconds, per test (SIGALRM): a hung daemon fails the test, not CI


@pytest.fixture
def daemon_deadline() -> Iterator[None]:
    """Per-test timeout without pytest-timeout: SIGALRM raises in the test's main thread."""

    def expired(signum: int, frame: object) -> None:
        raise TimeoutError(f"test exceeded {DAEMON_TEST_TIMEOUT} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(DAEMON_TEST_TIMEOUT)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)
