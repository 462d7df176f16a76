"""Results: frozen values with a status, the violation rate and a counterexample."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np


class Status(str, Enum):
    VERIFIED = "verified"  # the condition holds on the whole domain: upper violation rate is 0
    VIOLATED = "violated"  # a confirmed counterexample exists
    UNKNOWN = "unknown"  # neither, within the budget


class StopReason(str, Enum):
    """Why a search stopped. A ``str`` enum: it compares equal to, and serialises as, its value."""

    DECIDED = "decided"  # every box decided (or, with decide=True, the status is known)
    PRECISION = "precision"  # upper - lower <= precision
    TIMEOUT = "timeout"  # the time budget ran out
    MAX_BOXES = "max_boxes"  # the box budget ran out
    MAX_DEPTH = "max_depth"  # every box left is at max_depth: no further split
    MEMORY = "memory"  # every box left is at max_depth or was set aside from a full frontier (SPILL_BYTES)
    INTERRUPTED = "interrupted"  # Ctrl-C or SIGTERM


@dataclass(frozen=True)
class ViolationRate:
    """The share of the input domain (by volume) where the property fails.

    ``lower`` and ``upper`` are sound: the volume proved violated, and one minus the volume proved
    safe, over the domain volume. ``estimate`` and ``ci95`` are statistical: uniform samples drawn in
    the part that is neither proved safe nor proved violated.
    """

    lower: float
    upper: float
    estimate: float
    ci95: tuple

    def __post_init__(self):
        for name in ("lower", "upper", "estimate"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "ci95", (float(self.ci95[0]), float(self.ci95[1])))

    @property
    def gap(self) -> float:
        return self.upper - self.lower


@dataclass(frozen=True, eq=False)
class Counterexample:
    """An input whose output violates the property, and that output (plain float64 forward pass)."""

    input: np.ndarray
    output: np.ndarray


@dataclass(frozen=True, eq=False)
class Result:
    property: object
    status: Status
    violation_rate: ViolationRate
    counterexample: Counterexample | None
    boxes: int
    seconds: float
    stop_reason: StopReason
    volumes: dict  # domain, safe, violated, unknown
    method: str = "crown"
    split: str = ""
    regions: dict | None = None  # with keep_boxes: {"safe"|"violated"|"unknown": (lower, upper)}
    folded: str = ""  # the output activation restated into the property (nnverify.search.fold), or ""
    #: measuring a rate whose bracket stayed open: the order p of the gap's fall over the search's last half,
    #: gap ~ boxes^-p (nnverify.search.ledger.gap_order); halving the gap takes about 2^(1/p) times
    #: the boxes. A description of this search, not a bound; None where not measured
    gap_order: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "status", Status(self.status))
        object.__setattr__(self, "stop_reason", StopReason(self.stop_reason))

    @property
    def name(self) -> str:
        return self.property.name

    def to_json(self) -> dict:
        r = self.violation_rate
        cex = self.counterexample
        return {
            "name": self.property.name,
            "status": self.status.value,
            "violation_rate": {
                "lower": r.lower,
                "upper": r.upper,
                "estimate": r.estimate,
                "ci95": list(r.ci95),
                "estimate_kind": "statistical",
            },
            "counterexample": None if cex is None else {
                "input": [float(v) for v in cex.input],
                "output": [float(v) for v in cex.output],
            },
            "boxes": self.boxes,
            "seconds": round(self.seconds, 4),
            "stop_reason": self.stop_reason.value,
            "gap_order": self.gap_order,
            "volumes": self.volumes,
            "folded_output": self.folded or None,
            "property": self.property.to_json(),
        }
