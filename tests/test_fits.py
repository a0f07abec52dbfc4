"""The PyTorch reference fits (sb3_bdpi.bdpi.fits) and the actor they fit."""

import copy
import math

import numpy as np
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


@pytest.mark.parametrize("critic_sampling", ["bootstrap", "independent"])
def test_a_training_step_encodes_each_batch_once_per_use(critic_sampling):
    """The fits' first epochs use the forwards their targets were made from, and the logs the
    actor's: a step at 1 + 1 epochs runs the critics' encoder on s twice (the target and fit,
    then the actor's target) and on s' once, and the actor's encoder once (its fit and the logs)."""
    from stable_baselines3.common.envs import FakeImageEnv

    env = FakeImageEnv(screen_height=36, screen_width=36, discrete=True)
    kwargs = {**TINY, "critic_epochs": 1, "actor_epochs": 1, "critic_sampling": critic_sampling}
    model = BDPI("CnnPolicy", env, seed=0, **{**kwargs, "policy_kwargs": dict(net_arch=[8])})
    model.learn(TINY["learning_starts"] + 1)
    calls = {"critic": 0, "actor": 0}
    for part in calls:
        extractor = getattr(model.policy, part).features_extractor
        extractor.register_forward_hook(lambda *_, part=part: calls.__setitem__(part, calls[part] + 1))
    model.train(gradient_steps=1, batch_size=TINY["batch_size"])
    assert calls == {"critic": 3, "actor": 1}


@pytest.mark.parametrize("actor_update", ["joint", "sequential"])
def test_reusing_the_first_forward_gives_the_same_update(actor_update):
    """fit_critics(q_a=...) and fit_actor(pi=...) reuse the caller's forward: the networks end
    where recomputing it would have left them."""
    from stable_baselines3.common.envs import FakeImageEnv

    from sb3_bdpi.bdpi.fits import PyTorchFits

    env = FakeImageEnv(screen_height=36, screen_width=36, discrete=True)
    kwargs = {**TINY, "actor_update": actor_update, "policy_kwargs": dict(net_arch=[8])}
    model = BDPI("CnnPolicy", env, seed=0, **kwargs)
    model.learn(TINY["learning_starts"] + 1)
    policy, n_critics, n_actions = model.policy, model.n_critics, int(model.action_space.n)
    obs = policy.preprocess(model.replay_buffer.sample(n_critics * 8).observations)  # the critics' batches in turn
    th.manual_seed(1)
    target, q_target = th.rand(n_critics, 8, n_actions), th.rand(n_critics, 8, n_actions)
    advice = th.full((n_critics, 8, n_actions), 1 / n_actions)
    optimizers = (policy.critic_optimizer, policy.actor_optimizer)
    state = copy.deepcopy((policy.state_dict(), [o.state_dict() for o in optimizers]))
    ends = []
    for reuse in (False, True):
        policy.load_state_dict(state[0])
        for optimizer, optimizer_state in zip(optimizers, copy.deepcopy(state[1])):
            optimizer.load_state_dict(optimizer_state)
        fits = PyTorchFits(policy)
        q_a = policy.critic(policy.critic_features(obs, True)) if reuse else None
        fits.fit_critics(obs, target, 2, q_a=q_a)
        pi = policy.action_probabilities(obs, True) if reuse else None
        groups = n_critics if actor_update == "sequential" else 1
        fits.fit_actor(obs, q_target, advice, 0.05, 0.0, 2, groups, pi=pi)
        ends.append({k: v.clone() for k, v in policy.state_dict().items()})
    assert all(th.equal(ends[0][k], ends[1][k]) for k in ends[0])


def test_masks_keep_each_critic_on_its_own_half_of_the_buffer(tmp_path):
    from sb3_bdpi.bdpi.masks import critic_masks

    model = BDPI("MlpPolicy", "CartPole-v1", seed=0, critic_sampling="masks", **TINY)
    model.learn(TINY["learning_starts"] + 2)
    np.random.seed(1)
    batch, rows = model._sample_minibatches(model.batch_size)
    np.random.seed(1)  # the same draw: the positions behind the batch's rows
    _, positions = model.replay_buffer.sample_with_positions(model.batch_size)
    th.testing.assert_close(batch.observations, model.replay_buffer._get_samples(positions).observations)
    masks = critic_masks(positions, model.n_critics, model.mask_key)
    assert rows.shape == (model.n_critics, model.batch_size)
    for critic in range(model.n_critics):  # every row a critic learns from is one its mask admits
        assert masks[critic, rows[critic].numpy()].all()
    assert not all(np.array_equal(masks[0], other) for other in masks[1:])  # each critic its own half
    many = critic_masks(np.arange(100_000), model.n_critics, model.mask_key)
    assert 0.49 < many.mean() < 0.51 and abs(np.corrcoef(many[0], many[1])[0, 1]) < 0.02
    # a transition's mask is fixed while it is stored, and a saved model keeps its masks
    np.testing.assert_array_equal(critic_masks(positions, model.n_critics, model.mask_key), masks)
    model.save(tmp_path / "masks.zip")
    loaded = BDPI.load(tmp_path / "masks.zip")
    assert loaded.mask_key == model.mask_key and loaded.critic_sampling == "masks"
    other = BDPI("MlpPolicy", "CartPole-v1", seed=1, critic_sampling="masks", **TINY)
    assert not np.array_equal(critic_masks(positions, other.n_critics, other.mask_key), masks)
