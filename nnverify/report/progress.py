"""A one-line progress bar for a run of properties: in a terminal (the CLI draws it on stderr) and in
a Jupyter notebook, whose output cells honour the carriage return the bar redraws itself with.

    bar = nnverify.ProgressBar()
    report = nnverify.check_file(net, "props.yaml", progress=bar.for_property)
    bar.clear()

It draws nothing for a property that ends within a second, and at most five times a second.
"""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """``for_property(name)`` gives the ``progress(done, boxes, seconds)`` callback of
    :func:`~nnverify.verify` for one property; ``clear()`` erases the bar. ``stream`` defaults to
    ``sys.stderr`` at drawing time; ``enabled=False`` draws nothing."""

    def __init__(self, enabled: bool = True, stream=None, width: int = 30):
        self.enabled, self.stream, self.width = enabled, stream, width
        self.drawn = False
        self.last = 0.0

    def _write(self, text: str):
        stream = self.stream or sys.stderr
        stream.write(text)
        stream.flush()

    def for_property(self, name):
        if not self.enabled:
            return None

        def update(done, boxes, seconds):
            now = time.monotonic()
            if seconds < 1.0 or now - self.last < 0.2:
                return
            self.last = now
            filled = int(self.width * min(max(done, 0.0), 1.0))
            bar = "#" * filled + "-" * (self.width - filled)
            self._write(f"\r{name[:30]:<30} [{bar}] {100 * done:6.2f}% resolved  {boxes:>10} boxes  {seconds:6.1f}s")
            self.drawn = True

        return update

    def clear(self):
        if self.drawn:
            self._write("\r" + " " * (self.width + 70) + "\r")
            self.drawn = False
