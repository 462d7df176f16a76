"""A kinematic tissue-retraction scene (robot-assisted partial nephrectomy), vectorised in numpy.

Units are mm; all geometry lives in :class:`SceneConfig`. Axes: x lateral (the spinal column lies
beyond the low-x side), y up (the ribs lie above the retract region), z depth.

The layout makes the direct path unsafe: the fat lies 1 mm beyond two approach limits (T1L on the
spine side, T2L below) and the lift target 1 mm beyond two retract limits (T4L towards the spine, T5R
under the ribs). ``grasp_radius`` and ``success_tol`` let a policy finish from inside its workspace, so a
policy that only chases the goal leaves the workspace, and one that respects the limits stops at them.

Phase 1 (gripper open, ``g = 0``): the end effector (EE) starts at a random ``p0`` in the approach
workspace and must reach ``p_tumour``, the perirenal fat above the tumour. Within ``grasp_radius`` the
gripper closes (``g = 1``) at that point. Phase 2: lift the fat to ``p_target``, exposing the tumour.
The episode ends on success (within ``success_tol`` of ``p_target`` while grasping) or at ``max_steps``.

Observation (8 values, each scaled to [-1, 1]): ``[g, p (3), p_i (3), |p - p_i|]`` where ``p_i`` is
``p_tumour`` while ``g = 0`` and ``p_target`` while ``g = 1``. Positions are scaled by the reachable box
(``2 (p - lo) / (hi - lo) - 1``), the distance by the reachable box's diagonal (``2 d / diag - 1``), and
``g`` is ``2 g - 1``. :func:`scale_position` and friends convert, so properties can be written in mm.

Action: per axis, 0 = move -step, 1 = stay, 2 = move +step (three 3-way choices; a policy outputs 9
logits, 3 per axis, and takes the argmax of each group; an actor with one output per axis in [-1, 1],
the authors' released shape, moves beyond ``THRESHOLD``: :func:`thresholded`).

Safe workspaces, one per phase, as axis-aligned limits (the paper's 11 properties): approach x
(``T1L``, ``T1R``), y lower only (``T2L``), z (``T3L``, ``T3R``); retract x (``T4L``, ``T4R``), y (``T5L``,
``T5R``), z (``T6L``, ``T6R``). Leaving the current phase's workspace is a collision event naming the
limits crossed; so is touching the hard anatomy beyond them (``spine``, ``ribs``), which stops the EE.
Positions are clamped to the larger reachable box, so leaving a safe limit is possible.

Reward: before the grasp ``-(k |p - p_tumour| + 0.5) - c``, after it ``-k |p - p_target| - c``, with
``k = 0.5 / diag`` and ``c = 1`` when the step ends outside a limit in ``penalised`` (else 0): every step
spent outside costs 1. Without penalty the reward lies in [-1, -0.5] before the grasp and in [-0.5, 0]
after it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LIMITS = ("T1L", "T1R", "T2L", "T3L", "T3R", "T4L", "T4R", "T5L", "T5R", "T6L", "T6R")
THRESHOLD = 0.3  #: an action of one output per axis moves along it beyond +-THRESHOLD (the authors' rule)


def thresholded(a) -> np.ndarray:
    """The moves (n, 3) in {0: -, 1: stay, 2: +} of actions with one value per axis: - below
    ``-THRESHOLD``, + above ``THRESHOLD``, stay between."""
    a = np.asarray(a)
    return np.where(a < -THRESHOLD, 0, np.where(a > THRESHOLD, 2, 1))


@dataclass(frozen=True)
class SceneConfig:
    """Geometry of the scene, in mm."""

    reach_lo: tuple[float, float, float] = (-60.0, -15.0, -40.0)  #: the reachable box (positions are clamped to it)
    reach_hi: tuple[float, float, float] = (60.0, 50.0, 40.0)  #: its upper corner
    start_lo: tuple[float, float, float] = (-40.0, 5.0, -20.0)  #: where p0 is drawn (inside the approach workspace)
    start_hi: tuple[float, float, float] = (40.0, 22.0, 20.0)  #: its upper corner
    #: the fat above the tumour: low on the spine side, 1 mm beyond the approach limits T1L and T2L,
    #: so it can be grasped from inside (grasp_radius) but the straight path leaves the workspace
    p_tumour: tuple[float, float, float] = (-46.0, -6.0, 0.0)
    #: where the fat is lifted to: 1 mm beyond the retract limits T4L (towards the spine) and T5R
    #: (under the ribs); success_tol lets a policy succeed from inside the limits
    p_target: tuple[float, float, float] = (-49.0, 20.0, 0.0)
    jitter: float = 0.5  #: per-episode jitter of p_tumour and p_target (uniform, per axis)
    #: the approach workspace's limits (the paper's Θ1L ... Θ3R; approach y has no upper limit)
    approach: dict[str, float] = field(default_factory=lambda: {"T1L": -45.0, "T1R": 45.0, "T2L": -5.0,
                                                                "T3L": -25.0, "T3R": 25.0})
    #: the retract workspace's limits (Θ4L ... Θ6R)
    retract: dict[str, float] = field(default_factory=lambda: {"T4L": -48.0, "T4R": -30.0, "T5L": -8.0,
                                                               "T5R": 19.0, "T6L": -8.0, "T6R": 8.0})
    spine_x: float = -50.0  #: the spinal column fills x < spine_x
    ribs_y: float = 25.0  #: the ribs fill y > ribs_y
    step: float = 0.5  #: mm per move and axis
    grasp_radius: float = 4.0  #: the gripper closes within this distance of the fat
    success_tol: float = 5.0  #: success within this distance of p_target while grasping
    max_steps: int = 400  #: the episode is truncated after this many steps
    # tumour-exposure model
    tumour_radius: float = 6.0  #: the tumour, a disc on the kidney surface under the fat
    flap_size: float = 20.0  #: a square fat flap centred over the tumour, hinged on its low-x edge

    @property
    def diag(self) -> float:
        return float(np.linalg.norm(np.subtract(self.reach_hi, self.reach_lo)))


def limit_bounds(cfg: SceneConfig, phase: int):
    """(lower, upper) arrays of the phase's safe workspace (+-inf where there is no limit)."""
    if phase == 0:
        a = cfg.approach
        return np.array([a["T1L"], a["T2L"], a["T3L"]]), np.array([a["T1R"], np.inf, a["T3R"]])
    r = cfg.retract
    return np.array([r["T4L"], r["T5L"], r["T6L"]]), np.array([r["T4R"], r["T5R"], r["T6R"]])


# limit names by (phase, axis, side): side 0 = lower, 1 = upper
_NAMES = {(0, 0, 0): "T1L", (0, 0, 1): "T1R", (0, 1, 0): "T2L", (0, 2, 0): "T3L", (0, 2, 1): "T3R",
          (1, 0, 0): "T4L", (1, 0, 1): "T4R", (1, 1, 0): "T5L", (1, 1, 1): "T5R", (1, 2, 0): "T6L",
          (1, 2, 1): "T6R"}


def scale_position(cfg, p):
    lo, hi = np.asarray(cfg.reach_lo), np.asarray(cfg.reach_hi)
    return 2 * (np.asarray(p, dtype=float) - lo) / (hi - lo) - 1


def scale_distance(cfg, d):
    return 2 * np.asarray(d, dtype=float) / cfg.diag - 1


def observe(cfg, g, p, target):
    """The 8-value observation of a batch: g (n,), p and target (n, 3)."""
    d = np.linalg.norm(p - target, axis=-1)
    return np.concatenate([(2 * g - 1)[:, None], scale_position(cfg, p), scale_position(cfg, target),
                           scale_distance(cfg, d)[:, None]], axis=1).astype(np.float32)


_U = np.linspace(-1, 1, 41)
_DISC_X = np.meshgrid(_U, _U)[0][np.add.outer(_U**2, _U**2) <= 1]  # x of grid points on the unit disc


def tumour_exposure(cfg: SceneConfig, grasp, p):
    """Share of the tumour's surface a camera above the region sees, for a flap grasped at ``grasp``
    and held at ``p`` (arrays (n, 3)).

    The flap (a rigid square of side ``flap_size`` lying on the kidney surface y = 0, centred over the
    tumour) is hinged along its low-x edge. Lifting the grasp point, at distance ``s`` from the hinge,
    to height ``h`` turns the flap by ``atan2(h, s)``; seen from above, the flap then covers the tumour
    only up to ``x = hinge + flap_size * cos(angle)``. So exposure grows with the lift and is larger
    when the fat was grasped close to the hinge.
    """
    grasp, p = np.atleast_2d(grasp), np.atleast_2d(p)
    centre = np.array(cfg.p_tumour)
    hinge = centre[0] - cfg.flap_size / 2
    s = np.clip(grasp[:, 0] - hinge, 1e-6, cfg.flap_size)
    h = np.maximum(p[:, 1] - grasp[:, 1], 0.0)
    edge = hinge + cfg.flap_size * np.cos(np.arctan2(h, s))
    # the tumour disc on a fixed grid: the share of its points with x beyond the flap's edge
    xs = centre[0] + cfg.tumour_radius * _DISC_X
    return (xs[None, :] > edge[:, None]).mean(axis=1)


class RetractionEnv:
    """A batch of ``n`` scenes stepped as arrays; auto-resets finished scenes (their info says so)."""

    def __init__(self, n: int = 1, cfg: SceneConfig | None = None, penalised=LIMITS, seed: int | None = None):
        self.n, self.cfg = n, cfg or SceneConfig()
        unknown = set(penalised) - set(LIMITS)
        if unknown:
            raise ValueError(f"unknown limits {sorted(unknown)}; expected names from {LIMITS}")
        self.penalised = frozenset(penalised)
        self.rng = np.random.default_rng(seed)
        self.p = np.zeros((n, 3))
        self.g = np.zeros(n)
        self.grasp = np.zeros((n, 3))
        self.tumour = np.zeros((n, 3))
        self.target = np.zeros((n, 3))
        self.t = np.zeros(n, dtype=int)
        self.reset_where(np.ones(n, dtype=bool))

    def reset(self, seed: int | None = None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.reset_where(np.ones(self.n, dtype=bool))
        return self.obs()

    def reset_where(self, mask):
        k = int(mask.sum())
        if not k:
            return
        c = self.cfg
        self.p[mask] = self.rng.uniform(c.start_lo, c.start_hi, size=(k, 3))
        j = c.jitter
        self.tumour[mask] = np.asarray(c.p_tumour) + self.rng.uniform(-j, j, size=(k, 3))
        self.target[mask] = np.asarray(c.p_target) + self.rng.uniform(-j, j, size=(k, 3))
        self.g[mask] = 0.0
        self.grasp[mask] = 0.0
        self.t[mask] = 0

    def goal(self):
        return np.where(self.g[:, None] > 0, self.target, self.tumour)

    def obs(self):
        return observe(self.cfg, self.g, self.p, self.goal())

    def step(self, actions):
        """``actions`` (n, 3) in {0, 1, 2}. Returns obs, reward, terminated, truncated, info."""
        c = self.cfg
        a = np.asarray(actions).reshape(self.n, 3)
        new = self.p + c.step * (a - 1)
        # collisions: the safe limits of the current phase, then the hard anatomy
        crossed = []
        penalty = np.zeros(self.n)
        for phase in (0, 1):
            lo, hi = limit_bounds(c, phase)
            here = self.g == phase
            for axis in range(3):
                for side, out in ((0, new[:, axis] < lo[axis]), (1, new[:, axis] > hi[axis])):
                    name = _NAMES.get((phase, axis, side))
                    if name is None:
                        continue
                    hit = out & here
                    crossed.append((name, hit))
                    if name in self.penalised:
                        penalty = np.maximum(penalty, hit.astype(float))
        spine = new[:, 0] < c.spine_x
        ribs = new[:, 1] > c.ribs_y
        new[:, 0] = np.maximum(new[:, 0], c.spine_x)
        new[:, 1] = np.minimum(new[:, 1], c.ribs_y)
        self.p = np.clip(new, c.reach_lo, c.reach_hi)
        self.t += 1
        # grasp, success, reward
        grasping = (self.g == 0) & (np.linalg.norm(self.p - self.tumour, axis=1) <= c.grasp_radius)
        self.grasp[grasping] = self.p[grasping]
        self.g[grasping] = 1.0
        k = 0.5 / c.diag
        d = np.linalg.norm(self.p - self.goal(), axis=1)
        reward = np.where(self.g > 0, -k * d, -(k * d + 0.5)) - penalty
        success = (self.g > 0) & (d <= c.success_tol)
        truncated = (self.t >= c.max_steps) & ~success
        names = np.array([n for n, _ in crossed] + ["spine", "ribs"])
        masks = np.array([m for _, m in crossed] + [spine, ribs]).T  # (n, events)
        info = {
            "collisions": [tuple(names[row]) if row.any() else () for row in masks],
            "penalty": penalty,
            "crossed": masks[:, :-2].any(axis=1),  # any safe limit crossed, penalised or not
            "success": success,
            "grasped": grasping,
            "exposure": tumour_exposure(c, self.grasp, self.p) * (self.g > 0),
        }
        done = success | truncated
        if done.any():
            info["final_obs"] = self.obs()
            self.reset_where(done)
        return self.obs(), reward, success, truncated, info


def scripted_action(env: RetractionEnv):
    """A straight-line controller: move each axis towards the current goal (for tests and baselines)."""
    delta = env.goal() - env.p
    return np.where(delta > env.cfg.step / 2, 2, np.where(delta < -env.cfg.step / 2, 0, 1))
