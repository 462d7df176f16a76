"""The time budget of one search: when it started, how much is left, when a step should stop."""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Clock:
    """``timeout`` seconds (None: no limit) from ``start``, a ``time.perf_counter()`` value."""

    timeout: float | None
    start: float

    @classmethod
    def started(cls, timeout: float | None) -> Clock:
        """A clock that starts now."""
        return cls(timeout, time.perf_counter())

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def remaining(self) -> float | None:
        """Seconds left (negative once past the timeout); None with no timeout."""
        return None if self.timeout is None else self.timeout - self.elapsed()

    def expired(self) -> bool:
        return self.timeout is not None and self.elapsed() >= self.timeout

    def deadline(self, share: float, least: float = 0.01) -> float | None:
        """When a step should stop (a ``time.perf_counter()`` value): ``share`` of the timeout from now, at
        least ``least`` seconds (None: no timeout)."""
        if self.timeout is None:
            return None
        return time.perf_counter() + max(share * self.timeout, least)
