"""Batched networks: many independent MLPs evaluated as one tensor computation.

BDPI's cost is its critic ensemble (16 critics x 2 Q-functions in the paper). Looping over
small networks in Python is what makes the reference code slow; here the members of an
ensemble share one weight tensor of shape (n_members, in, out) and are evaluated with a
single batched matrix product (``torch.baddbmm``), on CPU and CUDA alike.
"""

from __future__ import annotations

import math

import torch as th
from torch import nn


class EnsembleLinear(nn.Module):
    """``n_members`` independent ``nn.Linear`` layers: (n, batch, in) -> (n, batch, out)."""

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n_members = n_members
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(th.empty(n_members, in_features, out_features))
        self.bias = nn.Parameter(th.empty(n_members, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # Same distribution as nn.Linear's default initialisation, member by member
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, x, self.weight)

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

    def forward(self, x: th.Tensor) -> th.Tensor:
        return ensemble_forward(x, [(layer.weight, layer.bias) for layer in self.layers], self.activation)


def ensemble_forward(x: th.Tensor, params: list[tuple[th.Tensor, th.Tensor]], activation: nn.Module) -> th.Tensor:
    """Evaluate a stack of MLPs given as (weight, bias) pairs of shape (n, in, out), (n, 1, out)."""
    for i, (weight, bias) in enumerate(params):
        x = th.baddbmm(bias, x, weight)
        if i < len(params) - 1:
            x = activation(x)
    return x


def stacked_forward(x: th.Tensor, mlps: list[EnsembleMLP]) -> th.Tensor:
    """Evaluate several ensembles of the same shape on the same input in one pass.

    :param x: input of shape (n, batch, in), shared by every ensemble
    :param mlps: k ensembles of n members each
    :return: outputs of shape (k, n, batch, out)
    """
    k, n = len(mlps), x.shape[0]
    params = [
        (th.cat([mlp.layers[i].weight for mlp in mlps]), th.cat([mlp.layers[i].bias for mlp in mlps]))
        for i in range(len(mlps[0].layers))
    ]
    out = ensemble_forward(x.repeat(k, 1, 1), params, mlps[0].activation)
    return out.view(k, n, *out.shape[1:])
