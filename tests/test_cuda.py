"""BDPI on a CUDA device: the batched tensor path (the C++ kernels are CPU-only). Skipped
without a GPU; the CPU tests cover the same behaviour there."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import FakeImageEnv, IdentityEnv, SimpleMultiObsEnv

from sb3_bdpi import BDPI
from sb3_bdpi.bdpi import native
from tests.conftest import TINY

pytestmark = pytest.mark.skipif(not th.cuda.is_available(), reason="no CUDA device")

CNN_KWARGS = {**TINY, "policy_kwargs": dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=32))}


@pytest.mark.parametrize(
    "policy, env, kwargs",
    [
        ("MlpPolicy", IdentityEnv(4), TINY),
        ("CnnPolicy", FakeImageEnv(screen_height=40, screen_width=40, n_channels=3), CNN_KWARGS),
        ("MultiInputPolicy", SimpleMultiObsEnv(random_start=False), TINY),
    ],
)
def test_trains_on_cuda(policy, env, kwargs):
    model = BDPI(policy, env, device="cuda", seed=0, **kwargs)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(60)
    assert model._n_updates > 0
    assert all(p.device.type == "cuda" for p in model.policy.parameters())
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    for state in [*model.policy.actor_optimizer.state.values(), *model.policy.critic_optimizer.state.values()]:
        assert state["exp_avg"].device.type == "cuda"


def test_fused_kernels_leave_cuda_tensors_alone():
    layers = [
        (th.randn(8, 4, device="cuda"), th.randn(8, device="cuda")),
        (th.randn(2, 8, device="cuda"), th.randn(2, device="cuda")),
    ]
    assert native.forward(layers, th.nn.Tanh(), th.randn(5, 4, device="cuda")) is None


def test_cuda_model_loads_on_cpu_with_the_same_policy(tmp_path):
    model = BDPI("MlpPolicy", IdentityEnv(4), device="cuda", seed=0, **TINY).learn(60)
    model.save(tmp_path / "model")
    loaded = BDPI.load(tmp_path / "model", device="cpu")
    obs = np.arange(4)
    with th.no_grad():
        expected = model.policy.action_probabilities(th.as_tensor(obs, device="cuda")).cpu()
        got = loaded.policy.action_probabilities(th.as_tensor(obs))
    th.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
    loaded.set_env(IdentityEnv(4))
    loaded.learn(20, reset_num_timesteps=False)  # continues on the CPU
