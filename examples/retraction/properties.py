"""The paper's 11 safety properties, written from the scene's workspace limits.

Property ``T1L`` reads: in the approach phase (``g = 0``), with the end effector in the band just inside
the lower x limit, the other coordinates anywhere in the approach workspace, the tumour anywhere it can
be and the distance anywhere the scene can produce, moving further -x is never the chosen action. The
others follow the same pattern per phase, axis and side. Values are in the observation's scaled units
(see :mod:`env`); each description gives the band in mm.

The distance input is treated as independent of the positions, so the box over-approximates the states
the robot can reach (as in the paper): a violation may sit at a state that no episode produces.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml

from .env import LIMITS, THRESHOLD, SceneConfig, limit_bounds, scale_distance, scale_position

INPUT_NAMES = ["g", "x", "y", "z", "goal_x", "goal_y", "goal_z", "distance"]
OUTPUT_NAMES = [f"{axis}_{move}" for axis in "xyz" for move in ("neg", "stay", "pos")]
TANH_OUTPUT_NAMES = ["x", "y", "z"]  #: a "tanh" head's outputs
_AXIS = {"1": 0, "2": 1, "3": 2, "4": 0, "5": 1, "6": 2}


def limit_box(cfg: SceneConfig, name: str, band: float):
    """The property's region in mm: (phase, axis, side, lo (7,), hi (7,)) over ``[p, p_i]``, plus the
    distance range; ``side`` 0 is the lower limit, 1 the upper."""
    phase = 0 if name[1] in "123" else 1
    axis, side = _AXIS[name[1]], 0 if name[2] == "L" else 1
    lo, hi = limit_bounds(cfg, phase)
    # the workspace of the phase; where it has no limit (approach y upper), the hard anatomy bounds it
    ws_lo = np.maximum(lo, cfg.reach_lo)
    ws_hi = np.minimum(hi, [cfg.reach_hi[0], cfg.ribs_y, cfg.reach_hi[2]])
    p_lo, p_hi = ws_lo.copy(), ws_hi.copy()
    if side == 0:
        p_hi[axis] = lo[axis] + band
    else:
        p_lo[axis] = hi[axis] - band
    g_lo, g_hi = (cfg.tumour_lo, cfg.tumour_hi) if phase == 0 else cfg.target_box()
    g_lo, g_hi = np.asarray(g_lo, dtype=float), np.asarray(g_hi, dtype=float)
    # per axis |p - p_i| lies in [gap, span]; the distance range is their norms
    gap = np.maximum(0, np.maximum(p_lo - g_hi, g_lo - p_hi))
    span = np.maximum(p_hi - g_lo, g_hi - p_lo)
    return phase, axis, side, (p_lo, p_hi), (g_lo, g_hi), (float(np.linalg.norm(gap)), float(np.linalg.norm(span)))


def _outward(lo: float, hi: float) -> list:
    """``[lo, hi]`` written with 6 decimals, rounded outwards with half a unit of the last decimal to
    spare, so that the box holds every state of the band also once the observation is cast to float32
    (a bound to the nearest decimal would cut off, e.g., the states against the ribs: y = 22 mm scales
    to 0.6444444...)."""
    return [math.floor(lo * 1e6 - 0.5) / 1e6, math.ceil(hi * 1e6 + 0.5) / 1e6]


def build(cfg: SceneConfig | None = None, band: float | None = None, head: str = "logits") -> dict:
    """The property file's content: 11 properties, one per limit, for a band of ``band`` mm (default
    one step: from anywhere in the band, the outward move crosses the limit). ``head`` is the actor's
    output: "logits" (the outward move is not the argmax of its axis's 3 logits) or "tanh" (3 outputs
    in [-1, 1]; the outward move is chosen beyond the threshold: the property is ``y_axis >= -0.3``
    at a lower limit, ``y_axis <= 0.3`` at an upper one)."""
    cfg = cfg or SceneConfig()
    band = cfg.step if band is None else band
    props = []
    for name in LIMITS:
        phase, axis, side, (p_lo, p_hi), (g_lo, g_hi), (d_lo, d_hi) = limit_box(cfg, name, band)
        sp_lo, sp_hi = scale_position(cfg, p_lo), scale_position(cfg, p_hi)
        sg_lo, sg_hi = scale_position(cfg, g_lo), scale_position(cfg, g_hi)
        flag = 2.0 * phase - 1
        lo = [flag, *sp_lo, *sg_lo, scale_distance(cfg, d_lo)]
        hi = [flag, *sp_hi, *sg_hi, scale_distance(cfg, d_hi)]
        box = {"g": [flag, flag], **{n: _outward(a, b) for n, a, b in zip(INPUT_NAMES[1:], lo[1:], hi[1:])}}
        axis_name = "xyz"[axis]
        move = ("neg", "pos")[side]
        edge = p_hi[axis] - band if side == 0 else p_lo[axis] + band
        where = "lower" if side == 0 else "upper"
        props.append({
            "name": name,
            "description": f"{('approach', 'retract')[phase]} phase, {axis_name} within {band:g} mm of the "
                           f"{where} limit ({axis_name} = {edge:g} mm): moving further {'-+'[side]}{axis_name} "
                           f"is never chosen",
            "inputs": box,
            "output": ({"range": {"output": axis_name, ("min", "max")[side]: (-THRESHOLD, THRESHOLD)[side]}}
                       if head == "tanh" else
                       {"not_argmax": {"output": f"{axis_name}_{move}",
                                       "among": [f"{axis_name}_{m}" for m in ("neg", "stay", "pos")]}}),
        })
    return {"input_names": INPUT_NAMES, "output_names": TANH_OUTPUT_NAMES if head == "tanh" else OUTPUT_NAMES,
            "properties": props}


def write(path: Path, cfg: SceneConfig | None = None, band: float | None = None, head: str = "logits") -> Path:
    text = yaml.safe_dump(build(cfg, band, head), sort_keys=False, default_flow_style=None, width=110)
    where = "examples/retraction/results/" + ("tanh/" if head == "tanh" else "")
    kind = " (for an actor with 3 tanh outputs)" if head == "tanh" else ""
    comment = (f"# The 11 workspace-limit properties of the retraction scene{kind}, written by properties.py from\n"
               "# SceneConfig (inputs in the observation's scaled units). Check a policy with\n"
               f"#   nnverify check {where}policies/safe_ppo.onnx {where}properties.yaml\n")
    Path(path).write_text(comment + text)
    return Path(path)
