"""Waiting on real processes in tests: poll a condition on the wall clock with a generous timeout."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(cond: Callable[[], object], timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``cond()`` every ``poll_s`` until it holds or ``timeout_s`` (wall) passes; its last value, as a bool."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(poll_s)
    return bool(cond())
