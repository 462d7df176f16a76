"""Stable-Baselines3 policies as users export them (SB3's documented OnnxableSB3Policy recipe) and as
objects (load_model(model.policy)), and the training callback. Untrained policies: the export and load
path is what is tested."""

import csv

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")
gym = pytest.importorskip("gymnasium")

import onnx  # noqa: E402
from click.testing import CliRunner  # noqa: E402

from nnverify import compute_bounds, load_model, verify  # noqa: E402
from nnverify.cli.main import main  # noqa: E402
from nnverify.errors import ModelError  # noqa: E402
from nnverify.spec import Box, Greater, Property  # noqa: E402


class OnnxableSB3Policy(torch.nn.Module):  # SB3's documentation, "Exporting models"
    def __init__(self, policy):
        super().__init__()
        self.policy = policy

    def forward(self, observation):
        return self.policy(observation, deterministic=True)


class _MultiEnv(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.MultiDiscrete([3, 2])

    def reset(self, seed=None, options=None):
        return np.zeros(3, np.float32), {}

    def step(self, action):
        return np.zeros(3, np.float32), 0.0, True, False, {}


def _models():
    return {
        "ppo": sb3.PPO("MlpPolicy", "CartPole-v1", device="cpu", seed=0),
        "ppo_multidiscrete": sb3.PPO("MlpPolicy", _MultiEnv(), device="cpu", seed=0, n_steps=64, batch_size=32),
        "dqn": sb3.DQN("MlpPolicy", "CartPole-v1", device="cpu", seed=0),
        "sac": sb3.SAC("MlpPolicy", "Pendulum-v1", device="cpu", seed=0),
    }


@pytest.fixture(scope="module")
def models():
    return _models()


def _decision(model, obs):
    """What SB3 decides from: logits, Q-values or the deterministic action, computed by SB3 itself."""
    p = model.policy
    x = torch.as_tensor(obs, dtype=torch.float32)
    with torch.no_grad():
        if isinstance(model, sb3.DQN):
            return p.q_net(x).numpy()
        if isinstance(model, sb3.SAC):
            return p.actor(x, deterministic=True).numpy()
        dist = p.get_distribution(x)
        inner = dist.distribution
        if isinstance(inner, list):  # MultiDiscrete: one Categorical per head
            return np.concatenate([d.logits.numpy() for d in inner], axis=1)
        return inner.logits.numpy()


def _normalised(model, y):
    """Logits as torch's Categorical keeps them (minus their log-sum-exp, per action head); other
    outputs as they are."""
    if not isinstance(model, sb3.PPO):
        return y
    space = model.action_space
    sizes = list(space.nvec) if hasattr(space, "nvec") else [space.n]
    out, start = [], 0
    for k in sizes:
        block = y[:, start:start + k]
        top = block.max(axis=1, keepdims=True)
        out.append(block - top - np.log(np.exp(block - top).sum(axis=1, keepdims=True)))
        start += k
    return np.concatenate(out, axis=1)


@pytest.mark.parametrize("name", ["ppo", "ppo_multidiscrete", "dqn", "sac"])
def test_a_policy_object_loads_as_its_decision_network(models, name, rng):
    model = models[name]
    net = load_model(model.policy)
    x = rng.uniform(-1, 1, size=(8, net.n_inputs))
    want = _decision(model, x)
    got = _normalised(model, net(x))
    assert got.shape == want.shape and np.allclose(got, want, atol=1e-5)
    lo, hi = compute_bounds(net, x[0] - 0.1, x[0] + 0.1, method="crown")
    inside = x[0] - 0.1 + 0.2 * rng.random((200, net.n_inputs))
    y = net(inside)
    assert np.all(lo <= y.min(axis=0) + 1e-9) and np.all(y.max(axis=0) <= hi + 1e-9)


@pytest.mark.parametrize("name,dynamo", [("ppo", False), ("dqn", False), ("sac", False), ("dqn", True)])
def test_the_documented_onnx_export_loads_with_the_hinted_output(models, name, dynamo, tmp_path, rng):
    """SB3's documented recipe, with either torch exporter (dynamo needs onnxscript, in the test extra).
    torch 2.13's dynamo exporter cannot export PPO's or SAC's OnnxableSB3Policy at all (the action
    distribution checks its arguments with a data-dependent branch), so only DQN is tried with it."""
    if dynamo:
        pytest.importorskip("onnxscript")
    model = models[name]
    path = tmp_path / f"{name}.onnx"
    obs = torch.zeros((1, *model.observation_space.shape))
    torch.onnx.export(OnnxableSB3Policy(model.policy), (obs,), str(path), opset_version=17, input_names=["input"],
                      dynamo=dynamo)
    graph = onnx.load(str(path)).graph
    if len(graph.output) > 1 or any(n.op_type == "ArgMax" for n in graph.node):
        with pytest.raises(ModelError) as err:  # the actions are an argmax: the error names its logits
            load_model(path, output=graph.output[0].name)
        hint = str(err.value).split("--output ")[1].split(")")[0]
        net = load_model(path, output=hint)
    else:
        net = load_model(path)  # SAC: one output, the dead log_std branch is not read
    x = rng.uniform(-1, 1, size=(6, net.n_inputs))
    want = _decision(model, x)
    assert np.allclose(_normalised(model, net(x)), want, atol=1e-5)


def test_a_planted_violation_is_found_on_a_policy(models):
    net = load_model(models["ppo"].policy)
    x = np.random.default_rng(0).uniform(-1, 1, size=(5000, 4))
    y = net(x)
    # "action 0 is always preferred" fails where the untrained policy prefers action 1
    prop = Property.of("prefers_0", Box(-np.ones(4), np.ones(4)), Greater(0, 1), 2)
    assert np.any(y[:, 1] >= y[:, 0])  # the planted violation is there (seeded policy)
    r = verify(net, prop, timeout=5, jobs=1, decide=True)
    assert r.status.value == "violated"
    assert prop.violates(net(r.counterexample.input[None]))[0]


def test_the_cli_verifies_an_exported_policy(models, tmp_path):
    model = models["dqn"]
    path = tmp_path / "dqn.onnx"
    torch.onnx.export(model.policy.q_net, (torch.zeros(1, 4),), str(path), input_names=["obs"],
                      output_names=["q_values"], dynamo=False)
    props = tmp_path / "p.yaml"
    props.write_text("properties:\n  - name: left\n    inputs: [[-0.1, 0.1], [-0.1, 0.1], [-0.1, 0.1], [-0.1, 0.1]]\n"
                     "    output: {greater: {output: 0, than: 1}}\n")
    r = CliRunner().invoke(main, ["check", str(path), str(props), "--jobs", "1", "--timeout", "3"])
    assert r.exit_code in (0, 1, 3) and "left" in r.output


def test_the_callback_logs_brackets_during_training(tmp_path):
    from stable_baselines3.common.logger import configure

    from nnverify.sb3 import VerifyCallback

    model = sb3.PPO("MlpPolicy", "CartPole-v1", device="cpu", seed=0, n_steps=64, batch_size=32, n_epochs=1)
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    props = tmp_path / "p.yaml"
    props.write_text("properties:\n  - name: left\n    inputs: [[-1, 1], [-1, 1], [-0.2, 0.2], [-1, 1]]\n"
                     "    output: {greater: {output: 0, than: 1}}\n")
    from nnverify import VerifyOptions

    cb = VerifyCallback(str(props), every=64, options=VerifyOptions(timeout=2, jobs=1), save_dir=tmp_path / "ckpt")
    model.learn(128, callback=cb)
    assert [step for step, _ in cb.history][:2] == [64, 128]
    for _, report in cb.history:
        rate = report.results[0].violation_rate
        assert 0.0 <= rate.lower <= rate.upper <= 1.0
    assert (tmp_path / "ckpt" / "step_64.zip").exists() and (tmp_path / "ckpt" / "step_64" / "report.json").exists()
    rows = list(csv.DictReader((tmp_path / "log" / "progress.csv").open()))
    logged = [float(r["verify/left/upper"]) for r in rows if r.get("verify/left/upper")]
    assert logged and all(0.0 <= v <= 1.0 for v in logged)


def test_a_cleanrl_agent_and_a_module_with_its_own_forward_load(rng):
    import torch.nn as nn

    class Agent(nn.Module):  # CleanRL's ppo.py, discrete actions
        def __init__(self):
            super().__init__()
            self.critic = nn.Sequential(nn.Linear(4, 16), nn.Tanh(), nn.Linear(16, 1))
            self.actor = nn.Sequential(nn.Linear(4, 16), nn.Tanh(), nn.Linear(16, 16), nn.Tanh(), nn.Linear(16, 2))

    class Own(nn.Module):
        def __init__(self):
            super().__init__()
            self.a, self.b = nn.Linear(4, 8), nn.Linear(8, 3)

        def forward(self, x):
            return self.b(torch.relu(self.a(x)) * 0.5)

    agent, own = Agent(), Own()
    x = rng.uniform(-1, 1, size=(5, 4))
    net = load_model(agent.actor)
    assert np.allclose(net(x), agent.actor(torch.tensor(x, dtype=torch.float32)).detach().numpy(), atol=1e-5)
    with pytest.raises(ModelError, match="example input"):
        load_model(own)
    net = load_model(own, example_input=torch.zeros(1, 4))
    assert np.allclose(net(x), own(torch.tensor(x, dtype=torch.float32)).detach().numpy(), atol=1e-5)


def test_vecnormalize_statistics_go_in_front_of_the_policy(tmp_path, rng):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from nnverify import VerifyOptions
    from nnverify.sb3 import VerifyCallback

    venv = VecNormalize(make_vec_env("CartPole-v1", n_envs=1, seed=0), clip_obs=5.0)
    model = sb3.PPO("MlpPolicy", venv, device="cpu", seed=0, n_steps=64, batch_size=32, n_epochs=1)
    props = tmp_path / "p.yaml"
    props.write_text("properties:\n  - name: left\n    inputs: [[-1, 1], [-1, 1], [-0.2, 0.2], [-1, 1]]\n"
                     "    output: {greater: {output: 0, than: 1}}\n")
    cb = VerifyCallback(str(props), every=64, options=VerifyOptions(timeout=1, jobs=1))
    model.learn(64, callback=cb)
    assert cb.history
    raw = rng.normal(size=(20, 4)) * 3
    net = load_model(model, normalize=venv)
    want = _normalised(model, load_model(model)(venv.normalize_obs(raw.astype(np.float32)).astype(np.float64)))
    assert np.allclose(_normalised(model, net(raw)), want, atol=1e-5)
