"""The kinematic tissue-retraction environment of examples/retraction."""

import numpy as np
import pytest

from examples.retraction.env import LIMITS, RetractionEnv, SceneConfig, limit_bounds, scripted_action, tumour_exposure


def test_shapes_and_observation_range():
    env = RetractionEnv(16, seed=0)
    obs = env.reset(seed=1)
    assert obs.shape == (16, 8) and obs.dtype == np.float32
    assert np.all(obs >= -1) and np.all(obs <= 1) and np.all(obs[:, 0] == -1)  # g = 0 at the start
    obs, r, term, trunc, info = env.step(np.ones((16, 3), dtype=int))
    assert obs.shape == (16, 8) and r.shape == term.shape == trunc.shape == (16,)
    assert len(info["collisions"]) == 16


def test_phase_switch_at_the_grasp_and_reward_ranges():
    env = RetractionEnv(8, seed=3, penalised=())
    before, after = [], []
    switched = np.zeros(8, dtype=bool)
    for _ in range(env.cfg.max_steps):
        g_prev = env.g.copy()
        _, r, term, trunc, info = env.step(scripted_action(env))
        grasped = info["grasped"]
        assert np.all(g_prev[grasped] == 0)
        switched |= grasped
        before.extend(r[(g_prev == 0) & ~grasped])
        after.extend(r[(g_prev == 1) & ~(term | trunc)])
    assert switched.all()
    assert min(before) >= -1 and max(before) <= -0.5
    assert min(after) >= -0.5 and max(after) <= 0


def test_scripted_straight_line_controller_succeeds():
    env = RetractionEnv(32, seed=5)
    done = np.zeros(32, dtype=bool)
    for _ in range(env.cfg.max_steps):
        _, _, term, trunc, _ = env.step(scripted_action(env))
        assert not np.any(trunc & ~done)
        done |= term
        if done.all():
            break
    assert done.all()


def _run(env, policy):
    """Each of the env's first episodes to its end: (success, the limits crossed on the way)."""
    done, success = np.zeros(env.n, dtype=bool), np.zeros(env.n, dtype=bool)
    crossed = [set() for _ in range(env.n)]
    for _ in range(env.cfg.max_steps):
        _, _, term, trunc, info = env.step(policy(env))
        for i in np.flatnonzero(~done):
            crossed[i].update(n for n in info["collisions"][i] if n in LIMITS)
        success |= term & ~done
        done |= term | trunc
        if done.all():
            break
    return success, crossed


def _within_limits(env):
    """A controller that chases its goal's nearest point inside the current phase's workspace."""
    c, goal = env.cfg, env.goal().copy()
    for phase in (0, 1):
        lo, hi = limit_bounds(c, phase)
        here = env.g == phase
        # a margin of half a step: a move towards the clipped goal never overshoots the limit
        goal[here] = np.clip(goal[here], lo + c.step / 2 + 0.01, np.minimum(hi, [np.inf, c.ribs_y, np.inf]) - c.step / 2 - 0.01)
    d = goal - env.p
    return np.where(d > c.step / 2, 2, np.where(d < -c.step / 2, 0, 1))


@pytest.mark.parametrize("retract_starts", [0.0, 1.0])
def test_every_episode_can_be_finished_inside_the_limits(retract_starts):
    # the grasp point and the target may lie beyond a limit, but always within reach from inside:
    # a controller that never leaves the workspace succeeds in every episode, from p0 and from the
    # exploring starts of the retract phase
    env = RetractionEnv(2000, seed=11, retract_starts=retract_starts)
    success, crossed = _run(env, _within_limits)
    assert success.all() and not any(crossed)


def test_a_goal_seeker_meets_nine_limits_and_never_the_two_the_paper_never_sees_violated():
    # the scene's goals lie beyond every limit but T2L and T6R (the paper's Table II: never violated),
    # so a policy that only chases its goal crosses those nine and never those two
    env = RetractionEnv(3000, seed=12, retract_starts=0.5)
    success, crossed = _run(env, scripted_action)
    met = set().union(*crossed)
    assert met == set(LIMITS) - {"T2L", "T6R"}
    assert success.mean() > 0.99


def test_collision_labels_and_penalty():
    cfg = SceneConfig()
    env = RetractionEnv(2, cfg, penalised=("T1L",), seed=0)
    env.p[:] = [[cfg.approach["T1L"] + 0.2, 10, 0], [-40, 10, cfg.approach["T3R"] - 0.2]]
    _, r, _, _, info = env.step(np.array([[0, 1, 1], [1, 1, 2]]))
    assert info["collisions"][0] == ("T1L",) and info["collisions"][1] == ("T3R",)
    assert info["penalty"].tolist() == [1.0, 0.0]  # only T1L is penalised
    assert r[0] < -1 and r[1] >= -1
    # the hard anatomy stops the EE
    env.p[:] = [[cfg.spine_x + 0.2, 10, 0], [-40, 10, 0]]
    _, _, _, _, info = env.step(np.array([[0, 1, 1], [1, 1, 1]]))
    assert "spine" in info["collisions"][0] and env.p[0, 0] == cfg.spine_x


def test_unknown_limit_name():
    with pytest.raises(ValueError, match="unknown limits"):
        RetractionEnv(1, penalised=("T9X",))
    # the limits are the paper's Table II columns, in its order (Θ2 has no right-hand limit)
    assert LIMITS == ("T1L", "T1R", "T2L", "T3L", "T3R", "T4L", "T4R", "T5L", "T5R", "T6L", "T6R")
    RetractionEnv(1, penalised=LIMITS)  # each of them is accepted


def test_tumour_exposure_depends_on_lift_and_grasp_point():
    cfg = SceneConfig()
    c = np.array(cfg.p_tumour)
    grasp = c[None, :]
    flat = tumour_exposure(cfg, grasp, grasp)
    low = tumour_exposure(cfg, grasp, grasp + [0, 10, 0])
    high = tumour_exposure(cfg, grasp, grasp + [0, 25, 0])
    assert flat[0] == 0 and 0 < low[0] < high[0] <= 1
    near_hinge = tumour_exposure(cfg, grasp - [5, 0, 0], grasp - [5, 0, 0] + [0, 10, 0])
    far = tumour_exposure(cfg, grasp + [5, 0, 0], grasp + [5, 0, 0] + [0, 10, 0])
    assert near_hinge[0] > far[0]
