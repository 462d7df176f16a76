"""The PPO trainer and the Gymnasium wrapper of examples/retraction."""

from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest

from examples.retraction.env import LIMITS, RetractionEnv, SceneConfig

torch = pytest.importorskip("torch")
from examples.retraction.ppo import Agent, Args, compute_gae, rollout, train  # noqa: E402


def test_gae_matches_a_hand_computed_case():
    # one environment, three steps, the episode ends after step 1 (so step 2 starts a new one)
    r = np.array([[1.0], [2.0], [3.0]])
    v = np.array([[0.5], [1.0], [2.0]])
    d = np.array([[0.0], [1.0], [0.0]])
    nv = np.array([4.0])
    g, lam = 0.9, 0.8
    d2 = 3 + g * 4 - 2  # 4.6
    d1 = 2 - 1  # terminal: no bootstrap
    d0 = 1 + g * 1.0 - 0.5  # 1.4
    a2, a1 = d2, d1
    a0 = d0 + g * lam * a1
    adv, ret = compute_gae(r, v, d, nv, g, lam)
    assert np.allclose(adv[:, 0], [a0, a1, a2])
    assert np.allclose(ret, adv + v)


def test_rollout_shapes_and_episode_records():
    env = RetractionEnv(4, seed=0)
    agent = Agent((16, 16))
    obs = env.reset(seed=0)
    batch, nxt, episodes, running = rollout(env, agent, obs, 10)
    assert batch["obs"].shape == (10, 4, 8) and batch["actions"].shape == (10, 4, 3)
    assert batch["logprobs"].shape == batch["rewards"].shape == (10, 4)
    assert nxt.shape == (4, 8) and episodes == []  # no episode ends within 10 steps
    assert running[1].tolist() == [10, 10, 10, 10]
    assert np.allclose(running[0], batch["rewards"].sum(0))  # unscaled (reward_scale=1) returns so far


def test_agent_outputs_nine_logits_and_one_action_per_axis():
    agent = Agent()
    obs = torch.zeros(5, 8)
    assert agent.actor(obs).shape == (5, 9)
    a, logp, ent, v = agent.act(obs)
    assert a.shape == (5, 3) and set(a.unique().tolist()) <= {0, 1, 2}
    assert logp.shape == ent.shape == v.shape == (5,)
    assert torch.allclose(ent, torch.full((5,), 3 * np.log(3), dtype=ent.dtype), atol=0.05)  # near-uniform


def test_the_tanh_head_is_the_released_shape_and_thresholds_its_actions():
    agent = Agent((128, 128), head="tanh")
    sizes = [m.out_features for m in agent.actor if isinstance(m, torch.nn.Linear)]
    assert sizes == [128, 128, 3] and isinstance(agent.actor[-1], torch.nn.Tanh)
    obs = torch.zeros(5, 8)
    a, logp, ent, v = agent.act(obs)
    assert a.shape == (5, 3) and a.dtype == torch.float32
    assert logp.shape == ent.shape == v.shape == (5,)
    moves = agent.moves(torch.tensor([[-0.31, -0.3, 0.0], [0.3, 0.31, 2.0]]))
    assert moves.tolist() == [[0, 1, 1], [1, 2, 2]]  # - below -0.3, + above 0.3, else stay
    with pytest.raises(ValueError, match="head"):
        Agent(head="softmax")


def test_a_tanh_actor_exports_and_its_properties_fold_the_tanh(tmp_path):
    import nnverify
    from examples.retraction import properties as props_file
    from examples.retraction.train import export_actor

    agent = Agent((16, 16), head="tanh")
    with torch.no_grad():  # x always at -0.5 (moves -x), y at 0 (stays), z at 0.5 (moves +z)
        agent.actor[-2].weight.zero_()
        agent.actor[-2].bias.copy_(torch.atanh(torch.tensor([-0.5, 0.0, 0.5])))
    export_actor(agent.actor, tmp_path / "a.onnx")
    net = nnverify.load_model(tmp_path / "a.onnx")
    assert np.allclose(net(np.zeros((1, 8))), [[-0.5, 0.0, 0.5]], atol=1e-6)
    report = nnverify.check_file(net, props_file.write(tmp_path / "p.yaml", head="tanh"),
                                 nnverify.VerifyOptions(timeout=5, jobs=1))
    rates = {r.name: (r.status.value, r.violation_rate.upper, r.folded) for r in report.results}
    # lower x limits (T1L, T4L): -x is chosen everywhere; lower y: never; upper z (T3R, T6R): +z everywhere
    assert rates["T1L"][:2] == rates["T4L"][:2] == ("violated", 1.0)
    assert rates["T3R"][:2] == rates["T6R"][:2] == ("violated", 1.0)
    assert rates["T2L"][:2] == rates["T1R"][:2] == ("verified", 0.0)
    assert all(f == "Tanh" for _, _, f in rates.values())  # decided on the pre-activations, exactly


def test_a_short_training_run_improves_the_return():
    # an easy scene: start a few mm from the fat, lift it 8 mm, short episodes, no limits in the way
    scene = replace(SceneConfig(), start_lo=(-36.0, 2.0, -3.0), start_hi=(-32.0, 5.0, 3.0), tumour_lo=(-30.0, 0.0, 0.0),
                    tumour_hi=(-30.0, 0.0, 0.0), offset_lo=(0.0, 8.0, 0.0), offset_hi=(0.0, 8.0, 0.0), max_steps=80,
                    grasp_radius=4.0, success_tol=5.0)
    args = replace(Args(), epochs=25, num_envs=8, steps_per_env=100, scene=scene, seed=1, penalised=(), retract_starts=0.0)
    _, checkpoint, curve = train(args)
    returns = [row["charts/return"] for row in curve]
    first = np.nanmean(returns[:4])
    last = np.nanmean(returns[-4:])
    print(first, last, [round(r["charts/success"], 2) for r in curve])
    assert last > first + 5, (first, last)
    assert checkpoint is not None and set(checkpoint) == set(Agent(args.hidden).actor.state_dict())


def test_gymnasium_wrapper_passes_the_env_checker():
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    from examples.retraction.gym_env import RetractionGym

    env = RetractionGym()
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    assert np.array_equal(obs, again) and env.observation_space.contains(obs)
    obs, reward, _, _, info = env.step(env.action_space.sample())
    assert isinstance(reward, float) and -2 <= reward <= 0 and "collisions" in info
    assert type(env.action_space) is gymnasium.spaces.MultiDiscrete
    assert env.action_space.nvec.tolist() == [3, 3, 3]


def test_the_command_line_is_generated_from_args():
    pytest.importorskip("tyro")
    from examples.retraction.train import parse_args

    args, out = parse_args(["--seed", "3", "--epochs", "2", "--penalised", "T1L", "--out", "X"])
    assert args == replace(Args(), seed=3, epochs=2, penalised=("T1L",)) and out == Path("X")
    args, _ = parse_args(["--out", "X", "--penalised", "T1L,Θ2L", "--hidden", "32", "32", "--scene.max-steps", "80"])
    assert args == replace(Args(), penalised=("T1L", "T2L"), hidden=(32, 32), scene=replace(SceneConfig(), max_steps=80))
    assert parse_args(["--out", "X"])[0] == Args() and Args().penalised == LIMITS
    assert parse_args(["--out", "X", "--penalised", "none"])[0].penalised == ()
    with pytest.raises(SystemExit, match="unknown limit"):
        parse_args(["--out", "X", "--penalised", "T9X"])


def test_help_lists_every_field_of_args(capsys):
    pytest.importorskip("tyro")
    from examples.retraction.train import parse_args

    with pytest.raises(SystemExit):
        parse_args(["--help"])
    text = capsys.readouterr().out
    for f in fields(Args):
        assert "--" + f.name.replace("_", "-") in text, f.name
    assert "--out" in text and "discount factor" in text and "--scene.max-steps" in text
