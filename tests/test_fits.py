"""The PyTorch reference fits (sb3_bdpi.bdpi.fits) and the actor they fit."""

import math

import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from sb3_bdpi import BDPI
from sb3_bdpi.bdpi.fits import actor_loss, critic_loss
from sb3_bdpi.bdpi.policies import Actor
from tests.conftest import TINY


def is_denormal(x):
    return ((x != 0) & (x.abs() < th.finfo(x.dtype).tiny)).any().item()


@pytest.mark.parametrize("activation", [nn.Tanh, nn.ELU])
def test_near_deterministic_actor_stays_out_of_denormals(activation):
    """A CPI target decays non-greedy probabilities to ~0; float32 denormals would make every
    product ~90x slower. Logits are bounded, and the tiny gradients they would give are flushed."""
    th.manual_seed(0)
    actor = Actor(FlattenExtractor(spaces.Box(-1, 1, (3,))), 4, [8], activation)
    with th.no_grad():
        actor.logits[-1].weight.mul_(200.0)  # logits hundreds apart
    x = th.randn(64, 3)
    target = th.zeros(64, 4)
    target[:, 0] = 1.0
    target[:, 1:] = 1e-40  # what (1 - lambda)^k reaches: denormal
    probs = actor(x)
    assert probs.min() >= math.exp(-40) / 4 * 0.99 and not is_denormal(probs)
    actor_loss(probs, target).backward()
    assert all(p.grad is not None and not is_denormal(p.grad) for p in actor.parameters())


def test_losses_are_each_critics_mean_squared_error_and_the_actors():
    q, target = th.tensor([[[1.0, 2.0]], [[0.0, 0.0]]]), th.tensor([[[0.0, 0.0]], [[3.0, 1.0]]])
    assert critic_loss(q, target).item() == pytest.approx((1 + 4) / 2 + (9 + 1) / 2)
    assert actor_loss(th.tensor([[0.5, 0.5]]), th.tensor([[1.0, 0.0]])).item() == pytest.approx(0.25)


@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy"])
def test_reference_trains_every_network_through_autograd(policy):
    """backend='pytorch' trains any network: a deeper MLP, or a CNN shared by the critics."""
    from stable_baselines3.common.envs import FakeImageEnv, IdentityEnv

    env = IdentityEnv(3) if policy == "MlpPolicy" else FakeImageEnv(screen_height=36, screen_width=36, discrete=True)
    kwargs = (
        dict(net_arch=[8, 8])
        if policy == "MlpPolicy"
        else dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))
    )
    model = BDPI(policy, env, seed=0, backend="pytorch", **{**TINY, "policy_kwargs": kwargs})
    before = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    model.learn(TINY["learning_starts"] + 4)
    assert type(model.fits).__name__ == "PyTorchFits"
    changed = {name for name, p in model.policy.named_parameters() if not th.equal(p, before[name])}
    assert any(name.startswith("actor.") for name in changed)
    assert any(name.startswith("critic.slots") for name in changed)
    if policy == "CnnPolicy":
        assert any(name.startswith("critic.features_extractor") for name in changed)
        assert any(name.startswith("actor.features_extractor") for name in changed)


def test_unknown_backend_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="backend must be one of \\('auto', 'native', 'pytorch'\\), got 'gpu'"):
        BDPI("MlpPolicy", "CartPole-v1", backend="gpu")


@pytest.mark.parametrize("actor_update", ["joint", "sequential"])
def test_bootstrap_sampling_encodes_each_distinct_frame_once(actor_update):
    """critic_sampling='bootstrap': one minibatch of batch_size transitions, each critic a
    resample of it; the critics' and the actor's extractors see batch_size frames, not N_c x."""
    from stable_baselines3.common.envs import FakeImageEnv

    from sb3_bdpi.common.torch_layers import RobotCameraCNN

    env = FakeImageEnv(screen_height=48, screen_width=64, discrete=True)
    kwargs = dict(
        net_arch=[8], features_extractor_class=RobotCameraCNN, features_extractor_kwargs=dict(features_dim=16)
    )
    model = BDPI(
        "CnnPolicy",
        env,
        seed=0,
        critic_sampling="bootstrap",
        actor_update=actor_update,
        **{**TINY, "policy_kwargs": kwargs},
    )
    sizes = []
    for extractor in (model.policy.critic.features_extractor, model.policy.actor.features_extractor):
        extractor.register_forward_hook(lambda module, inputs, output: sizes.append(inputs[0].shape[0]))
    before = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    model.learn(TINY["learning_starts"] + 3)
    assert sizes and max(sizes) == TINY["batch_size"]  # never N_c x batch_size frames
    changed = {name for name, p in model.policy.named_parameters() if not th.equal(p, before[name])}
    assert any(name.startswith("critic.features_extractor") for name in changed)
    assert any(name.startswith("actor.logits") for name in changed)


def test_bootstrap_minibatches_are_resamples_of_one_batch():
    model = BDPI("MlpPolicy", "CartPole-v1", seed=0, critic_sampling="bootstrap", **TINY)
    model.learn(TINY["learning_starts"] + 2)
    batch, rows = model._sample_minibatches(model.batch_size)
    assert batch.observations.shape[0] == model.batch_size
    assert rows.shape == (model.n_critics, model.batch_size) and 0 <= rows.min() and rows.max() < model.batch_size
    assert not all(th.equal(rows[0], other) for other in rows[1:])  # each critic its own resample
    independent = BDPI("MlpPolicy", "CartPole-v1", seed=0, **TINY).learn(TINY["learning_starts"] + 2)
    batch, rows = independent._sample_minibatches(model.batch_size)
    assert rows is None and batch.observations.shape[0] == model.n_critics * model.batch_size
    with pytest.raises(ValueError, match="critic_sampling must be one of"):
        BDPI("MlpPolicy", "CartPole-v1", critic_sampling="shared")
