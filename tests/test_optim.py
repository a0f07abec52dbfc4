"""The lean optimizer step does exactly what ``optimizer.step()`` does."""

import pytest
import torch as th

from sb3_bdpi.bdpi.optim import step_function


def _parameters() -> list[th.nn.Parameter]:
    th.manual_seed(0)
    return [th.nn.Parameter(th.randn(*shape)) for shape in [(4, 5, 3), (4, 5, 1), (2, 5), (3, 3)]]


@pytest.mark.parametrize("kwargs", [dict(fused=True), dict(fused=True, weight_decay=0.01), dict(foreach=True)])
def test_step_function_equals_optimizer_step(kwargs):
    reference, lean = _parameters(), _parameters()
    reference_optimizer = th.optim.Adam(reference, lr=1e-2, **kwargs)
    lean_optimizer = th.optim.Adam(lean, lr=1e-2, **kwargs)
    step = step_function(lean_optimizer)
    for iteration in range(12):
        generator = th.Generator().manual_seed(iteration)
        for a, b in zip(reference, lean):
            a.grad = th.randn(a.shape, generator=generator)
            b.grad = a.grad.clone()
        if iteration < 5:  # the last parameter gets no gradient at first, then its first step
            reference[-1].grad = lean[-1].grad = None
        reference_optimizer.step()
        step()
    for a, b in zip(reference, lean):
        assert th.equal(a, b)
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert th.equal(reference_optimizer.state[a][key], lean_optimizer.state[b][key])
    assert float(lean_optimizer.state[lean[-1]]["step"]) == 7


def test_step_function_falls_back_for_other_optimizers():
    params = _parameters()
    sgd = th.optim.SGD(params, lr=0.1)
    assert step_function(sgd) == sgd.step
    amsgrad = th.optim.Adam(params, lr=0.1, fused=True, amsgrad=True)
    assert step_function(amsgrad) == amsgrad.step
