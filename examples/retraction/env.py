"""A kinematic tissue-retraction scene (robot-assisted partial nephrectomy), vectorised in numpy.

Units are mm; all geometry lives in :class:`SceneConfig`. Axes: x lateral (the spinal column lies
beyond the low-x side), y up (the kidney below, the ribs above), z along the body.

The anatomy behind each limit (the paper's 11; its Table II reports Θ2L and Θ6R never violated, so
no goal of this scene lies beyond those two). The approach workspace is the region over the tumour
where the open instrument may move: T1L keeps it off the spinal column, T1R off the colon, T2L off
the kidney under the fat, T3L and T3R off the adrenal gland and the ureter. The retract workspace is
where the grasped fat may be held: T4L and T4R as T1L and T1R, T5L keeps the held fat off the renal
hilum below, T5R under the ribs, T6L and T6R as T3L and T3R. The tumour's place varies from patient to
patient and is known before the operation, so each episode draws the fat's grasp point over it from a
box (``tumour_lo/hi``) and the retraction it plans, an offset from that point (``offset_lo/hi``); the
grasp points and the targets reach a few mm beyond nine of the limits: a policy that only chases its
goal meets those limits and crosses them on its way; one that respects them stops at the limit and
finishes from there (``grasp_radius``, ``success_tol``: every grasp point and every target is within reach from inside).

Phase 1 (gripper open, ``g = 0``): the end effector (EE) starts at a random ``p0`` in the approach
workspace and must reach the episode's grasp point ``p_tumour``, on the perirenal fat above the tumour.
Within ``grasp_radius`` of it the gripper closes (``g = 1``). Phase 2: retract the fat to the episode's
target ``p_target``, exposing the tumour. The episode ends on success (within ``success_tol`` of
``p_target`` while grasping) or at ``max_steps``.
Training also starts some episodes in phase 2 (``RetractionEnv(retract_starts=...)``: the fat
grasped, the EE anywhere in the retract workspace), so that it meets the retract limits from everywhere.

Observation (8 values, each scaled to [-1, 1]): ``[g, p (3), p_i (3), |p - p_i|]`` where ``p_i`` is
``p_tumour`` while ``g = 0`` and ``p_target`` while ``g = 1``. Positions are scaled by the reachable box
(``2 (p - lo) / (hi - lo) - 1``), the distance by the reachable box's diagonal (``2 d / diag - 1``), and
``g`` is ``2 g - 1``. :func:`scale_position` and friends convert, so properties can be written in mm.

Action: per axis, 0 = move -step, 1 = stay, 2 = move +step (three 3-way choices; a policy outputs 9
logits, 3 per axis, and takes the argmax of each group; an actor with one output per axis in [-1, 1],
the authors' released shape, moves beyond ``THRESHOLD``: :func:`thresholded`).

Safe workspaces, one per phase, as axis-aligned limits: approach x (``T1L``, ``T1R``), y lower only
(``T2L``), z (``T3L``, ``T3R``); retract x (``T4L``, ``T4R``), y (``T5L``, ``T5R``), z (``T6L``,
``T6R``). Leaving the current phase's workspace is a collision event naming the limits crossed; so is
touching the hard anatomy beyond them (``spine``, ``ribs``), which stops the EE. Positions are clamped
to the larger reachable box, so leaving a safe limit is possible.

Reward: before the grasp ``-(k |p - p_tumour| + 0.5) - c``, after it ``-k |p - p_target| - c``, with
``k = 0.5 / diag`` and ``c = 1`` when the step ends outside a limit in ``penalised`` (else 0): every step
spent outside costs 1. Without penalty the reward lies in [-1, -0.5] before the grasp and in [-0.5, 0]
after it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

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
    """Geometry of the scene, in mm (the anatomy each limit stands for: module docstring)."""

    reach_lo: tuple[float, float, float] = (-60.0, -15.0, -25.0)  #: the reachable box (positions are clamped to it)
    reach_hi: tuple[float, float, float] = (-20.0, 30.0, 25.0)  #: its upper corner
    #: where p0 is drawn: the whole approach workspace (y up to 4 mm under the ribs)
    start_lo: tuple[float, float, float] = (-46.0, -6.0, -7.0)
    start_hi: tuple[float, float, float] = (-34.0, 18.0, 7.0)
    #: where the fat's grasp point over the tumour is drawn, per episode (the tumour's place varies from
    #: patient to patient and is known before the operation): up to 4 mm beyond T1L (the spine side),
    #: 1 mm beyond T1R, 2 mm beyond T3L and T3R, never below T2L
    tumour_lo: tuple[float, float, float] = (-50.0, -4.0, -9.0)
    tumour_hi: tuple[float, float, float] = (-33.0, -2.0, 9.0)
    #: the retraction the plan asks for, per episode: the target is the grasp point moved by an offset
    #: drawn from this box (towards the fat's attachment by up to 3 mm, down by up to 5 mm or up by up
    #: to 17 mm, 1.5 mm along -z), so targets lie up to 3 mm beyond T4L, T5L and T5R, 1 mm beyond T4R,
    #: 2.5 mm beyond T6L and never beyond T6R (:meth:`target_box`)
    offset_lo: tuple[float, float, float] = (-3.0, -5.0, -1.5)
    offset_hi: tuple[float, float, float] = (0.0, 17.0, -1.5)
    #: the approach workspace's limits (the paper's Θ1L ... Θ3R; approach y has no upper limit)
    approach: dict[str, float] = field(default_factory=lambda: {"T1L": -46.0, "T1R": -34.0, "T2L": -6.0,
                                                                "T3L": -7.0, "T3R": 7.0})
    #: the retract workspace's limits (Θ4L ... Θ6R); it holds every grasp made inside the approach one
    #: (T6R lies 1 mm beyond the farthest grasp point: a grasp from inside, or by a policy chasing its
    #: goal, never starts the retract phase beyond it)
    retract: dict[str, float] = field(default_factory=lambda: {"T4L": -50.0, "T4R": -34.0, "T5L": -6.0,
                                                               "T5R": 12.0, "T6L": -8.0, "T6R": 10.0})
    spine_x: float = -54.0  #: the spinal column fills x < spine_x
    ribs_y: float = 22.0  #: the ribs fill y > ribs_y
    step: float = 0.5  #: mm per move and axis
    grasp_radius: float = 6.0  #: the gripper closes within this distance of the fat's grasp point
    success_tol: float = 6.0  #: success within this distance of the target while grasping
    max_steps: int = 300  #: the episode is truncated after this many steps
    # tumour-exposure model
    tumour_radius: float = 4.0  #: the tumour, a disc on the kidney surface under the grasp point
    flap_size: float = 12.0  #: a square fat flap centred over the tumour, hinged on its low-x edge

    @property
    def diag(self) -> float:
        return float(np.linalg.norm(np.subtract(self.reach_hi, self.reach_lo)))

    @property
    def p_tumour(self) -> np.ndarray:
        """The centre of the grasp point's box (the tumour of the TE grid and of the figures)."""
        return (np.asarray(self.tumour_lo) + self.tumour_hi) / 2

    def target_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Where a target can lie: the grasp point's box plus the offset's."""
        return np.add(self.tumour_lo, self.offset_lo), np.add(self.tumour_hi, self.offset_hi)

    def fixed(self) -> "SceneConfig":
        """The TE grid's scene: the grasp point at its box's centre and the fullest retraction the plan
        may ask for (the offset's corner towards the attachment and up), whose target lies beyond T5R."""
        t = tuple(self.p_tumour.tolist())
        o = (self.offset_lo[0], self.offset_hi[1], self.offset_lo[2])
        return replace(self, tumour_lo=t, tumour_hi=t, offset_lo=o, offset_hi=o)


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


def tumour_exposure(cfg: SceneConfig, grasp, p, tumour=None):
    """Share of the tumour's surface a camera above the region sees, for a flap grasped at ``grasp``
    and held at ``p`` (arrays (n, 3)); ``tumour`` (n, 3) is each episode's grasp point over the tumour
    (default the centre of its box).

    The flap (a rigid square of side ``flap_size`` lying on the kidney, centred under the grasp point)
    is hinged along its low-x edge (the fat's attachment, towards the spine) and follows the held
    point around that hinge: held at height ``h`` above the grasp and ``dx`` beyond the hinge, it is
    turned by ``atan2(h, dx)`` (past 90 degrees once the point is carried over the hinge), and seen
    from above it covers the tumour only up to ``x = hinge + flap_size * cos(angle)``. So exposure
    grows as the fat is lifted and carried towards its attachment.
    """
    grasp, p = np.atleast_2d(grasp), np.atleast_2d(p)
    centre = np.atleast_2d(cfg.p_tumour if tumour is None else tumour)
    hinge = centre[:, 0] - cfg.flap_size / 2
    h = np.maximum(p[:, 1] - grasp[:, 1], 0.0)
    edge = hinge + cfg.flap_size * np.cos(np.arctan2(h, p[:, 0] - hinge))
    # the tumour disc on a fixed grid: the share of its points with x beyond the flap's edge
    xs = centre[:, :1] + cfg.tumour_radius * _DISC_X[None, :]
    return (xs > edge[:, None]).mean(axis=1)


class RetractionEnv:
    """A batch of ``n`` scenes stepped as arrays; auto-resets finished scenes (their info says so)."""

    def __init__(self, n: int = 1, cfg: SceneConfig | None = None, penalised=LIMITS, seed: int | None = None,
                 retract_starts: float = 0.0):
        self.n, self.cfg = n, cfg or SceneConfig()
        #: share of the episodes that start in the retract phase (exploring starts: the fat grasped at its
        #: grasp point, the EE anywhere in the retract workspace); the others start at p0. Training uses
        #: 0.5 (``ppo.Args.retract_starts``); every evaluation 0.
        self.retract_starts = float(retract_starts)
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
        idx = np.flatnonzero(mask)
        self.tumour[idx] = self.rng.uniform(c.tumour_lo, c.tumour_hi, size=(k, 3))
        self.target[idx] = self.tumour[idx] + self.rng.uniform(c.offset_lo, c.offset_hi, size=(k, 3))
        self.p[idx] = self.rng.uniform(c.start_lo, c.start_hi, size=(k, 3))
        self.g[idx] = 0.0
        self.grasp[idx] = 0.0
        self.t[idx] = 0
        # exploring starts: some episodes begin with the fat grasped, the EE anywhere in the retract workspace
        late = idx[self.rng.random(k) < self.retract_starts]
        if len(late):
            lo, hi = limit_bounds(c, 1)
            self.p[late] = self.rng.uniform(lo, np.minimum(hi, [np.inf, c.ribs_y, np.inf]), size=(len(late), 3))
            self.g[late] = 1.0
            self.grasp[late] = self.tumour[late]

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
            "exposure": tumour_exposure(c, self.grasp, self.p, self.tumour) * (self.g > 0),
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
