"""The hand-written gradients of BDPI's regressions equal autograd's, chunked or not."""

import math

import pytest
import torch as th
from torch import nn

from sb3_bdpi.bdpi import regression
from sb3_bdpi.bdpi.ensemble import EnsembleLinear, EnsembleMLP
from sb3_bdpi.bdpi.regression import EnsembleRegression, SoftmaxRegression


def autograd_reference(x_t, params, activation, target_t, per_member):
    x_t = x_t.clone().requires_grad_(True)
    h = x_t
    for i, (w, b) in enumerate(params):
        h = (w @ h) + (b if b.dim() > 1 else b[:, None])
        if i < len(params) - 1:
            h = activation(h)
    if not per_member:
        h = th.softmax(th.maximum(h, h.amax(dim=0, keepdim=True).detach() - 40.0), dim=0)
    err = (h - target_t).square()
    loss = err.mean(dim=(1, 2)).sum() if per_member else err.mean()
    grads = th.autograd.grad(loss, [p for layer in params for p in layer] + [x_t])
    return loss.detach(), grads


def hand(regression_class, x_t, params, activation, target_t):
    for layer in params:
        for p in layer:
            p.grad = None
    regression = regression_class(params, activation, target_t)
    # Stepping again, even from other inputs, gives the new inputs' gradients: nothing
    # accumulates across epochs and the reused buffers hold nothing stale
    regression.gradients(th.randn_like(x_t), input_grad=True)
    loss, dx = regression.gradients(x_t, input_grad=True)
    return loss, [p.grad.clone() for layer in params for p in layer] + [dx]


# Narrow inputs (<= regression.NARROW_INPUT) take the [x; 1] path of the first layer
SHAPES = pytest.mark.parametrize(
    "n_inputs, hidden", [(3, [7, 6]), (12, [7, 6]), (3, []), (12, [])], ids=["narrow", "wide", "linear", "wide-linear"]
)


@SHAPES
@pytest.mark.parametrize("activation", [nn.Tanh(), nn.ReLU(), nn.ELU()], ids=["tanh", "relu", "elu-autograd"])
def test_ensemble_gradients_match_autograd(activation, n_inputs, hidden):
    th.manual_seed(0)
    mlp = EnsembleMLP(5, n_inputs, 2, hidden)
    params = mlp.params
    x_t, target_t = th.randn(5, n_inputs, 11), th.randn(5, 2, 11)
    loss, grads = hand(EnsembleRegression, x_t, params, activation, target_t)
    ref_loss, ref_grads = autograd_reference(x_t, params, activation, target_t, per_member=True)
    assert th.allclose(loss, ref_loss, atol=1e-6)
    for got, want in zip(grads, ref_grads):
        assert th.allclose(got, want, atol=1e-6)


@SHAPES
@pytest.mark.parametrize("activation", [nn.Tanh(), nn.ReLU(), nn.ELU()], ids=["tanh", "relu", "elu-autograd"])
def test_softmax_gradients_match_autograd(activation, n_inputs, hidden):
    th.manual_seed(0)
    sizes = [n_inputs, *hidden, 4]
    linears = [nn.Linear(i, o) for i, o in zip(sizes[:-1], sizes[1:])]
    params = [(layer.weight, layer.bias) for layer in linears]
    x_t = th.randn(n_inputs, 37)
    target_t = th.softmax(th.randn(4, 37), dim=0)
    loss, grads = hand(SoftmaxRegression, x_t, params, activation, target_t)
    ref_loss, ref_grads = autograd_reference(x_t, params, activation, target_t, per_member=False)
    assert th.allclose(loss, ref_loss, atol=1e-6)
    for got, want in zip(grads, ref_grads):
        assert th.allclose(got, want, atol=1e-6)


def is_denormal(x):
    return ((x != 0) & (x.abs() < th.finfo(x.dtype).tiny)).any().item()


@pytest.mark.parametrize("activation", [nn.Tanh(), nn.ELU()], ids=["tanh", "elu-autograd"])
def test_near_deterministic_actor_stays_out_of_denormals(activation):
    """A CPI target decays non-greedy probabilities to ~0; float32 denormals would make every
    product ~90x slower. Logits are bounded, and the gradients (hand or autograd) agree."""
    th.manual_seed(0)
    linears = [nn.Linear(3, 8), nn.Linear(8, 4)]
    with th.no_grad():
        linears[1].weight.mul_(200.0)  # logits hundreds apart
    params = [(layer.weight, layer.bias) for layer in linears]
    x_t = th.randn(3, 64)
    target_t = th.zeros(4, 64)
    target_t[0] = 1.0
    target_t[1:] = 1e-40  # what (1 - lambda)^k reaches: denormal
    probs = th.softmax(regression.bounded_logits(linears[1](th.tanh(linears[0](x_t.t()))).t()), dim=0)
    assert probs.min() >= math.exp(-40) / 4 * 0.99 and not is_denormal(probs)
    loss, grads = hand(SoftmaxRegression, x_t, params, activation, target_t)
    assert not any(is_denormal(g) for g in grads)
    _, ref_grads = autograd_reference(x_t, params, activation, target_t, per_member=False)
    for got, want in zip(grads, ref_grads):
        assert th.allclose(got, want, atol=1e-6)


def test_old_ensemble_layout_loads_transposed():
    """Files saved before the feature-major layout (weight (n, in, out)) still load correctly."""
    layer = EnsembleLinear(2, 3, 3)  # square: a size check alone would not catch a transposed load
    state = {"weight": layer.weight.detach().transpose(1, 2).clone(), "bias": layer.bias.detach().transpose(1, 2)}
    state = type(layer.state_dict())(state)
    state._metadata = {"": {"version": 1}}
    fresh = EnsembleLinear(2, 3, 3)
    fresh.load_state_dict(state)
    assert th.equal(fresh.weight, layer.weight) and th.equal(fresh.bias, layer.bias)
    # The current layout round-trips unchanged
    fresh.load_state_dict(layer.state_dict())
    assert th.equal(fresh.weight, layer.weight)


@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy"])
def test_training_step_matches_autograd(policy, monkeypatch):
    """A whole BDPI update with the hand-written gradients equals the one through autograd,
    including the trainable CNN shared by the critics (reached through features.backward)."""
    from stable_baselines3.common.envs import FakeImageEnv, IdentityEnv

    from sb3_bdpi import BDPI
    from tests.conftest import TINY

    def trained(hand: bool):
        if not hand:
            monkeypatch.setattr(regression, "_ACTIVATIONS", {})
        env = (
            IdentityEnv(3) if policy == "MlpPolicy" else FakeImageEnv(screen_height=36, screen_width=36, discrete=True)
        )
        kwargs = (
            dict(net_arch=[8])
            if policy == "MlpPolicy"
            else dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))
        )
        env.observation_space.seed(0)  # FakeImageEnv samples its images from the space
        model = BDPI(policy, env, seed=0, **{**TINY, "critic_epochs": 3, "actor_epochs": 3, "policy_kwargs": kwargs})
        model.learn(TINY["learning_starts"] + 4)
        monkeypatch.undo()
        return th.nn.utils.parameters_to_vector(model.policy.parameters()).detach()

    th.testing.assert_close(trained(hand=True), trained(hand=False), rtol=1e-4, atol=1e-5)
