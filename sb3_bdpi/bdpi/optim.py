"""One optimizer step, without ``torch.optim``'s per-call bookkeeping.

BDPI steps its optimizers 40 times per env step at the seed paper's settings (20 critic and
20 actor epochs). ``torch.optim.Adam(fused=True).step()`` spends ~30 us of Python per call
regrouping tensors and checking options, about as long as the fused kernel itself on these
small networks. Within a fit the options do not change, so :func:`step_function` reads them
once; each step collects the parameters that have a gradient and their states (a few list
lookups) and calls the same fused kernel directly.
"""

from __future__ import annotations

from collections.abc import Callable

import torch as th


def step_function(optimizer: th.optim.Optimizer) -> Callable[[], None]:
    """A function equivalent to ``optimizer.step()``, for repeated steps within one fit.

    For a plain ``torch.optim.Adam(fused=True)`` (one parameter group, one device and dtype,
    no AMSGrad), it calls the fused kernel directly on the parameters that have a gradient;
    a parameter without state yet (its first step) or any other optimizer goes through
    ``optimizer.step()`` as usual. Options are read once: make a new function after changing
    the learning rate.
    """
    if not _is_plain_fused_adam(optimizer):
        return optimizer.step  # type: ignore[return-value]
    group, state = optimizer.param_groups[0], optimizer.state
    beta1, beta2 = (float(beta) for beta in group["betas"])
    options = dict(lr=group["lr"], beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"])

    def step() -> None:
        params = [p for p in group["params"] if p.grad is not None]
        if not all(p in state for p in params):
            optimizer.step()  # creates the missing state
            return
        states = [state[p] for p in params]
        steps = [s["step"] for s in states]
        th._foreach_add_(steps, 1)  # as Adam's own fused implementation does, then its kernel
        th._fused_adam_(
            params,
            [p.grad for p in params],
            [s["exp_avg"] for s in states],
            [s["exp_avg_sq"] for s in states],
            [],
            steps,
            amsgrad=False,
            maximize=False,
            **options,
        )

    return step


def _is_plain_fused_adam(optimizer: th.optim.Optimizer) -> bool:
    if not hasattr(th, "_fused_adam_"):  # a private kernel: a torch without it steps as usual
        return False
    if type(optimizer) is not th.optim.Adam or len(optimizer.param_groups) != 1:
        return False
    group = optimizer.param_groups[0]
    return (
        group.get("fused") is True
        and not group.get("amsgrad")
        and not group.get("maximize")
        and not group.get("differentiable")
        and not group.get("capturable")
        and not group.get("decoupled_weight_decay", False)
        and not isinstance(group["lr"], th.Tensor)
        and len({(p.device, p.dtype) for p in group["params"]}) == 1  # one fused call covers them
    )
