"""The kinematic tissue-retraction environment of examples/retraction."""

import numpy as np
import pytest

from examples.retraction.env import LIMITS, RetractionEnv, SceneConfig, scripted_action, tumour_exposure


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


def test_collision_labels_and_penalty():
    cfg = SceneConfig()
    env = RetractionEnv(2, cfg, penalised=("T1L",), seed=0)
    env.p[:] = [[cfg.approach["T1L"] + 0.2, 10, 0], [0, 10, cfg.approach["T3R"] - 0.2]]
    _, r, _, _, info = env.step(np.array([[0, 1, 1], [1, 1, 2]]))
    assert info["collisions"][0] == ("T1L",) and info["collisions"][1] == ("T3R",)
    assert info["penalty"].tolist() == [1.0, 0.0]  # only T1L is penalised
    assert r[0] < -1 and r[1] >= -1
    # the hard anatomy stops the EE
    env.p[:] = [[cfg.spine_x + 0.2, 10, 0], [0, 10, 0]]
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
