"""Batched networks: many independent MLPs evaluated as one tensor computation.

BDPI's cost is its critic ensemble (16 critics x 2 Q-functions in the paper). Looping over
small networks in Python is what makes the reference code slow; here the members of an
ensemble share one weight tensor of shape (n_members, out, in) and are evaluated with a
single batched matrix product (``torch.baddbmm``), on CPU and CUDA alike.

Activations are computed feature-major, (n_members, features, batch): the batch is the long,
contiguous dimension of every product. With a handful of actions as outputs, this layout is
several times faster on CPU than (n_members, batch, features) for the last layer and its
gradients (see docs/benchmarks.md).
"""

from __future__ import annotations

import math

import torch as th
from torch import nn

from sb3_bdpi.bdpi import native

# (weight, bias) of a layer in feature-major form: (..., out, in) and (..., out, 1)
Layer = tuple[th.Tensor, th.Tensor]


class EnsembleLinear(nn.Module):
    """``n_members`` independent ``nn.Linear`` layers: (n, in, batch) -> (n, out, batch).

    ``weight[i]`` is member i's ``nn.Linear`` weight (out, in); ``bias[i]`` its bias as a column.
    """

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n_members = n_members
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(th.empty(n_members, out_features, in_features))
        self.bias = nn.Parameter(th.empty(n_members, out_features, 1))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # Same distribution as nn.Linear's default initialisation, member by member
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x_t: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, self.weight, x_t)

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, in_features={self.in_features}, out_features={self.out_features}"


class EnsembleMLP(nn.Module):
    """``n_members`` independent MLPs with the same architecture, evaluated together.

    :param n_members: number of independent networks
    :param in_features: input size
    :param out_features: output size
    :param net_arch: hidden layer sizes
    :param activation_fn: activation between layers
    """

    def __init__(
        self,
        n_members: int,
        in_features: int,
        out_features: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        sizes = [in_features, *net_arch, out_features]
        self.layers = nn.ModuleList(EnsembleLinear(n_members, i, o) for i, o in zip(sizes[:-1], sizes[1:]))
        self.activation = activation_fn()
        self.native = False  # forwards through the C++ kernels where they apply (set by BDPI's backend)

    @property
    def params(self) -> list[Layer]:
        return [(layer.weight, layer.bias) for layer in self.layers]

    def forward(self, x: th.Tensor) -> th.Tensor:
        """(n, batch, in) -> (n, batch, out)."""
        out = native.forward(self.params, self.activation, x) if self.native else None  # one C++ pass
        if out is not None:
            return out
        # The output is small (a few actions): a contiguous copy keeps later reductions over
        # actions (argmax, gather) fast
        return mlp_t(x.transpose(1, 2), self.params, self.activation).transpose(1, 2).contiguous()


def linear_t(weight: th.Tensor, bias: th.Tensor, x_t: th.Tensor) -> th.Tensor:
    """W x + b on feature-major inputs: (..., in, batch) -> (..., out, batch).

    ``bias`` is a column (..., out, 1), or an ``nn.Linear`` bias (out,).
    """
    if weight.dim() == 3:
        return th.baddbmm(bias, weight, x_t)
    return th.addmm(bias.unsqueeze(-1) if bias.dim() == 1 else bias, weight, x_t)


# Activations applied in place when no gradient is recorded: a layer's output is fresh, and
# a second hidden-sized tensor per layer costs page faults more than arithmetic
IN_PLACE_ACTIVATIONS = {nn.Tanh: th.Tensor.tanh_, nn.ReLU: th.Tensor.relu_}


def mlp_t(x_t: th.Tensor, params: list[Layer], activation: nn.Module) -> th.Tensor:
    """Evaluate an MLP (or a stack of them) given as feature-major (weight, bias) pairs."""
    activate = activation if th.is_grad_enabled() else IN_PLACE_ACTIVATIONS.get(type(activation), activation)
    for i, (weight, bias) in enumerate(params):
        x_t = linear_t(weight, bias, x_t)
        if i < len(params) - 1:
            x_t = activate(x_t)
    return x_t


def stacked_forward(x: th.Tensor, mlps: list[EnsembleMLP]) -> th.Tensor:
    """Evaluate several ensembles of the same shape on the same input in one pass.

    :param x: input of shape (n, batch, in), shared by every ensemble
    :param mlps: k ensembles of n members each
    :return: outputs of shape (k, n, batch, out)
    """
    k, n = len(mlps), x.shape[0]
    out = x.new_empty((k, *x.shape[:-1], mlps[0].layers[-1].out_features))
    if all(mlp.native for mlp in mlps) and all(
        native.forward(mlp.params, mlp.activation, x, out=out[i]) is not None for i, mlp in enumerate(mlps)
    ):
        return out
    params = [
        (th.cat([mlp.layers[i].weight for mlp in mlps]), th.cat([mlp.layers[i].bias for mlp in mlps]))
        for i in range(len(mlps[0].layers))
    ]
    out = mlp_t(x.transpose(1, 2).repeat(k, 1, 1), params, mlps[0].activation).transpose(1, 2).contiguous()
    return out.view(k, n, *out.shape[1:])
