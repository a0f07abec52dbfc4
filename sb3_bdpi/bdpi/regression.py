"""Gradients of BDPI's two regressions, derived by hand.

Every env step, BDPI fits Q^A of all critics (an MSE per critic, Eq. 2) and the actor (an MSE
to its CPI target, Eq. 4-5) for ``critic_epochs`` and ``actor_epochs`` full-batch steps: 40
gradient steps per env step at the seed paper's settings. For these small MLPs autograd's
bookkeeping costs about as much as the arithmetic (a critic epoch: ~1.2 ms with autograd,
~0.65 ms written out, on the 2-core machine of docs/benchmarks.md). So the forward and
backward passes are written out here, layer by layer, in place where possible. A regression is
set up once per target, then stepped ``epochs`` times.

Gradients are written into the parameters' ``.grad``; the optimizer steps as usual. The
gradient with respect to the input is returned, so a trainable features extractor (a CNN)
still learns, through ``features.backward(dx)``. Activations without a derivative here fall
back to autograd.

Layout: feature-major, as in :mod:`sb3_bdpi.bdpi.ensemble`: (..., features, batch).
"""

from __future__ import annotations

from collections.abc import Callable

import torch as th
from torch import nn

from sb3_bdpi.bdpi.ensemble import IN_PLACE_ACTIVATIONS, Layer, mlp_t

Activation = tuple[Callable[[th.Tensor], th.Tensor], Callable[[th.Tensor, th.Tensor], th.Tensor]]

# Activations with a hand-written backward: (in-place forward, in-place derivative from the
# output h: grad <- grad * f'(h))
_ACTIVATIONS: dict[type[nn.Module], Activation] = {
    nn.Tanh: (
        IN_PLACE_ACTIVATIONS[nn.Tanh],
        lambda grad, h: th.ops.aten.tanh_backward.grad_input(grad, h, grad_input=grad),  # (1 - h^2)
    ),
    nn.ReLU: (
        IN_PLACE_ACTIVATIONS[nn.ReLU],
        lambda grad, h: th.ops.aten.threshold_backward.grad_input(grad, h, 0.0, grad_input=grad),  # (h > 0)
    ),
}


# The actor's logits stay within this range of their maximum: probabilities >= e^-40 / |A|
LOGIT_RANGE = 40.0
# A first layer with at most this many inputs (classic-control observations) has its
# gradients computed transposed, [x; 1] g^T: 1.5-4x faster than g x^T on CPU (measured in
# docs/benchmarks.md), while with more inputs g x^T is the faster one
NARROW_INPUT = 8
# Entries of the actor's output gradient below this are zeroed: their products would reach
# float32's denormal range, and they move no weight (times a learning rate of ~1e-4)
GRADIENT_FLUSH = 1e-20


def bounded_logits(logits_t: th.Tensor) -> th.Tensor:
    """Logits (|A|, n) raised to at least ``max - LOGIT_RANGE``; the bound is a constant.

    BDPI's CPI target shrinks the probability of a non-greedy action geometrically, as
    (1 - lambda)^k: after ~1,700 updates it falls below float32's smallest normal number
    (1.2e-38), and arithmetic on such denormal numbers is ~90x slower on x86 CPUs (a training
    run slowed from 15 to 2 env steps/s). Probabilities stay at least 4e-18 / |A|, which no
    sampling can tell from zero; the fit flushes the tiny products of such probabilities.
    """
    return th.maximum(logits_t, (logits_t.amax(dim=0, keepdim=True) - LOGIT_RANGE).detach())


def has_hand_derivative(activation: nn.Module) -> bool:
    return type(activation) in _ACTIVATIONS


class _Regression:
    """Shared machinery: the forward pass, the backward pass, the autograd fallback."""

    def __init__(self, params: list[Layer], activation: nn.Module, target_t: th.Tensor) -> None:
        self.full_params, self.activation, self.target_t = params, activation, target_t
        self.hand = has_hand_derivative(activation)
        if not self.hand:
            return
        self.activation_, self.derivative = _ACTIVATIONS[type(activation)]
        for weight, bias in params:
            for p in (weight, bias):
                if p.grad is None:
                    p.grad = th.empty_like(p)
        # nn.Linear biases (out,) as columns (out, 1), to broadcast over the batch
        self.grads = [(w.grad, b.grad if b.dim() > 1 else b.grad.unsqueeze(-1)) for w, b in params]
        self.params = [(w, b if b.dim() > 1 else b.unsqueeze(-1)) for w, b in params]
        self.weights_t = [weight.transpose(-1, -2) for weight, _ in params]
        # Every epoch reuses the same activation and gradient buffers: allocating them anew
        # costs page faults (~25% of an epoch for a 16 x 100 x 256 hidden layer)
        self.hidden_buffers: list[tuple[th.Tensor, th.Tensor]] = []  # (h_i, d loss / d h_i)
        self.output_buffer: th.Tensor | None = None
        self.input_ones: th.Tensor | None = None  # [x; 1], for a narrow first layer
        self.input_grad_t: th.Tensor | None = None  # its [dW db]^T, (..., in + 1, out)

    @th.no_grad()
    def gradients(
        self, x_t: th.Tensor, input_grad: bool = False, with_loss: bool = True
    ) -> tuple[th.Tensor | None, th.Tensor | None]:
        """Write the gradients of the loss into the parameters' ``.grad``.

        :param x_t: inputs, (n, in, batch) for an ensemble, (in, batch) for one network
        :param input_grad: also return d loss / d x_t
        :param with_loss: compute the loss value (skipped otherwise, it costs a few ops)
        :return: the loss (a 0-d tensor, or None) and d loss / d x_t (or None)
        """
        if not self.hand:
            return self._autograd(x_t, input_grad)
        out, inputs = self._forward(x_t)
        loss, grad = self._output_gradient(out, with_loss)
        return loss, self._backward(grad, inputs, input_grad)

    def _forward(self, x_t: th.Tensor) -> tuple[th.Tensor, list[th.Tensor]]:
        """Output pre-activation and the input of every layer (kept for the backward pass)."""
        if self.output_buffer is None or self.output_buffer.shape[-1] != x_t.shape[-1]:
            self._allocate(x_t)
        inputs = [x_t]
        for i, ((weight, bias), (h, _)) in enumerate(zip(self.params[:-1], self.hidden_buffers)):
            if i == 0 and self.input_ones is not None:
                _linear_narrow(weight, bias, x_t, self.input_ones, out=h)
            else:
                _linear(weight, bias, inputs[-1], out=h)
            inputs.append(self.activation_(h))
        return _linear(*self.params[-1], inputs[-1], out=self.output_buffer), inputs

    def _allocate(self, x_t: th.Tensor) -> None:
        shapes = [weight.shape[:-1] + x_t.shape[-1:] for weight, _ in self.params]  # (..., out, batch)
        self.hidden_buffers = [(x_t.new_empty(shape), x_t.new_empty(shape)) for shape in shapes[:-1]]
        self.output_buffer = x_t.new_empty(shapes[-1])
        # A narrow first hidden layer computes W x + b as [W b] [x; 1] (one product, no broadcast
        # of b) and its gradients as [x; 1] g^T = [dW db]^T (one product in the fast orientation)
        self.input_ones = self.input_grad_t = None
        if len(self.params) > 1 and x_t.shape[-2] <= NARROW_INPUT:
            self.input_ones = x_t.new_ones(x_t.shape[:-2] + (x_t.shape[-2] + 1, x_t.shape[-1]))
            self.input_grad_t = x_t.new_empty(x_t.shape[:-2] + (x_t.shape[-2] + 1, shapes[0][-2]))

    def _backward(self, grad: th.Tensor, inputs: list[th.Tensor], input_grad: bool) -> th.Tensor | None:
        """Back-propagate d loss / d output through the layers, writing the gradients."""
        for i in reversed(range(len(self.params))):
            grad_w, grad_b = self.grads[i]
            if i == 0 and self.input_grad_t is not None:
                both_t = th.matmul(self.input_ones, grad.transpose(-1, -2), out=self.input_grad_t)
                grad_w.copy_(both_t[..., :-1, :].transpose(-1, -2))
                grad_b.copy_(both_t[..., -1:, :].transpose(-1, -2))
            else:
                th.matmul(grad, inputs[i].transpose(-1, -2), out=grad_w)
                th.sum(grad, dim=-1, keepdim=True, out=grad_b)
            if i > 0:  # d loss / d h_i, then through the activation that made h_i
                grad = self.derivative(th.matmul(self.weights_t[i], grad, out=self.hidden_buffers[i - 1][1]), inputs[i])
        return self.weights_t[0] @ grad if input_grad else None

    def _autograd(self, x_t: th.Tensor, input_grad: bool) -> tuple[th.Tensor, th.Tensor | None]:
        """The same loss and gradients through autograd, for any activation."""
        with th.enable_grad():
            x_t = x_t.detach().requires_grad_(input_grad)
            loss = self._loss(mlp_t(x_t, self.full_params, self.activation))
            for weight, bias in self.full_params:
                weight.grad = bias.grad = None
            loss.backward()
        return loss.detach(), x_t.grad if input_grad else None

    def _loss(self, out: th.Tensor) -> th.Tensor:
        """The loss from the network's output, for autograd."""
        raise NotImplementedError

    def _output_gradient(self, out: th.Tensor, with_loss: bool) -> tuple[th.Tensor | None, th.Tensor]:
        """The loss (if asked) and d loss / d output; ``out`` may be overwritten."""
        raise NotImplementedError


class EnsembleRegression(_Regression):
    """Sum over the members of an ensemble of each member's mean squared error.

    :param params: the ensemble's layers, weights (n, out, in), biases (n, out, 1)
    :param activation: activation between layers
    :param target_t: regression targets, (n, out, batch)
    """

    def __init__(self, params: list[Layer], activation: nn.Module, target_t: th.Tensor) -> None:
        super().__init__(params, activation, target_t)
        self.scale = 2.0 / (target_t.shape[1] * target_t.shape[2])  # d/dq of mean((q - t)^2) over (out, batch)

    def _loss(self, out: th.Tensor) -> th.Tensor:
        return (out - self.target_t).square().mean(dim=(1, 2)).sum()

    def _output_gradient(self, out: th.Tensor, with_loss: bool) -> tuple[th.Tensor | None, th.Tensor]:
        err = out.sub_(self.target_t)
        loss = err.square().sum() * (self.scale / 2) if with_loss else None
        return loss, err.mul_(self.scale)


class SoftmaxRegression(_Regression):
    """Mean squared error between softmax(MLP(x)) and a target distribution (the actor's fit).

    :param params: the MLP's layers as ``nn.Linear`` holds them, weights (out, in), biases (out,)
    :param activation: activation between layers
    :param target_t: target probabilities, (n_actions, batch)
    """

    def __init__(self, params: list[Layer], activation: nn.Module, target_t: th.Tensor) -> None:
        super().__init__(params, activation, target_t)
        self.scale = 2.0 / target_t.numel()  # d/dp of mean((p - t)^2)

    def _loss(self, out: th.Tensor) -> th.Tensor:
        return (th.softmax(bounded_logits(out), dim=0) - self.target_t).square().mean()

    def _output_gradient(self, logits: th.Tensor, with_loss: bool) -> tuple[th.Tensor | None, th.Tensor]:
        bounded = bounded_logits(logits)
        probs = th.softmax(bounded, dim=0)
        grad_p = probs - self.target_t
        loss = grad_p.square().sum() * (self.scale / 2) if with_loss else None
        grad_p.mul_(self.scale)
        # Softmax backward: d/dz = p * (g - sum_a p_a g_a); none where the bound holds, and none
        # so small that the backward pass would compute with denormal numbers
        grad_z = probs.mul_(grad_p - (grad_p * probs).sum(dim=0, keepdim=True))
        return loss, grad_z.masked_fill_((bounded != logits) | (grad_z.abs() < GRADIENT_FLUSH), 0.0)


def _linear_narrow(weight: th.Tensor, bias: th.Tensor, x_t: th.Tensor, x_ones: th.Tensor, out: th.Tensor) -> None:
    """W x + b as [W b] [x; 1] into ``out``; ``x_ones`` holds [x; 1] (its last row is ones)."""
    x_ones[..., :-1, :].copy_(x_t)
    th.matmul(th.cat([weight, bias], dim=-1), x_ones, out=out)


def _linear(weight: th.Tensor, bias: th.Tensor, x_t: th.Tensor, out: th.Tensor) -> th.Tensor:
    return th.baddbmm(bias, weight, x_t, out=out) if weight.dim() == 3 else th.addmm(bias, weight, x_t, out=out)
