"""A one-line progress bar for a run of properties: in a terminal (the CLI draws it on stderr) and in
a Jupyter notebook cell.

    bar = nnverify.ProgressBar()
    report = nnverify.check_file(net, "props.yaml", progress=bar.for_property)
    bar.clear()

It draws nothing for a property that ends within a second, and at most five times a second. Each
redraw starts with a carriage return; ``clear()`` overwrites the longest line drawn with spaces.
Nothing checks ``isatty()`` here (the CLI does, to draw only on a terminal).

What is checked about notebooks (tests/test_notebook.py): in a cell that nbclient runs in an
ipykernel kernel, the bar arrives as ``stderr`` stream outputs and nothing of it on stdout; read as a
terminal reads a carriage return (the text after it overwrites the line from its start), that text
shows only the latest redraw, and after ``clear()`` only blanks; nbclient's stream coalescing (as an
executed notebook is saved: the text before a carriage return is dropped) keeps only the blanks. A
stream output cannot be removed, so a cleared bar leaves one blank stderr line in the cell. How the
JupyterLab, Notebook 7 and VS Code front ends draw it live was not checked.
"""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """``for_property(name)`` gives the ``progress(done, boxes, seconds)`` callback of
    :func:`~nnverify.verify` for one property; ``clear()`` erases the bar. ``stream`` defaults to
    ``sys.stderr`` at drawing time (in a notebook, the kernel's stream of the cell running);
    ``enabled=False`` draws nothing."""

    def __init__(self, enabled: bool = True, stream=None, width: int = 30):
        self.enabled, self.stream, self.width = enabled, stream, width
        self.drawn = False
        self.last = 0.0
        self.shown = 0  # the longest line drawn since the last clear(), which blanks that many columns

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
            line = f"{name[:30]:<30} [{bar}] {100 * done:6.2f}% resolved  {boxes:>10} boxes  {seconds:6.1f}s"
            self._write("\r" + line.ljust(self.shown))  # ljust: a shorter line covers a longer one's tail
            self.shown = max(self.shown, len(line))
            self.drawn = True

        return update

    def clear(self):
        if self.drawn:
            self._write("\r" + " " * self.shown + "\r")
            self.drawn = False
            self.shown = 0
