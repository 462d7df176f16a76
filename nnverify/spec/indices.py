"""Input and output indices, checked in one place.

The output conditions (:mod:`nnverify.spec.property`), the YAML reader, violation maps and the CLI's
``--x``/``--y``/``--fix`` all take an index of a model's inputs or outputs; each checks it with
:func:`check_index`, so that every such error names the index and the valid range in the same words::

    output index 7 is out of range: the model has 3 outputs (0..2)
"""

from __future__ import annotations

import numpy as np

from nnverify.errors import PropertyError


def check_index(i, size: int, what: str = "output", label: str | None = None) -> int:
    """``i`` as an ``int`` when it is a whole number in ``0 .. size - 1``, else a PropertyError that
    names it and the valid range.

    ``what`` is ``"input"`` or ``"output"``; ``label`` replaces the ``"<what> index"`` that starts the
    message (``"--x"``, ``"fixed input"``)."""
    head = label or f"{what} index"
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
        raise PropertyError(f"{head} {_show(i)} must be a whole number: {valid_range(size, what)}")
    if not 0 <= i < size:
        raise PropertyError(f"{head} {_show(i)} is out of range: {valid_range(size, what)}")
    return int(i)


def valid_range(size: int, what: str = "output") -> str:
    """``the model has 3 outputs (0..2)``: the indices a model of ``size`` inputs or outputs takes."""
    return f"the model has {size} {what}s ({f'0..{size - 1}' if size > 0 else 'none'})"


def _show(i) -> str:
    """The index as written, cut short (a file may give a number with hundreds of digits)."""
    try:
        text = str(int(i)) if isinstance(i, (int, np.integer)) and not isinstance(i, bool) else repr(i)
    except ValueError:  # an int longer than Python converts to text
        text = f"<an integer of {int(i).bit_length()} bits>"
    return text if len(text) <= 40 else text[:40] + "..."
