"""The C++ fast path (sb3_bdpi.bdpi.native) computes what the PyTorch reference
(sb3_bdpi.bdpi.fits.PyTorchFits: autograd and Adam's step) computes, formula by formula."""

import copy
import os
import warnings

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from sb3_bdpi import BDPI
from sb3_bdpi.bdpi import native
from sb3_bdpi.bdpi.ensemble import EnsembleMLP, mlp_t, stacked_forward
from sb3_bdpi.bdpi.fits import actor_loss, critic_loss
from sb3_bdpi.bdpi.policies import Actor, bounded_logits
from sb3_bdpi.bdpi.targets import actor_target, cpi_weights

pytestmark = pytest.mark.skipif(native.library() is None, reason="no C++ compiler: BDPI uses the PyTorch reference")

# float32 sums in another order, after 20 Adam steps
TOLERANCE = dict(rtol=1e-4, atol=2e-6)
# (inputs, hidden units, outputs): CartPole, LunarLander (compiled for their shapes), and an
# odd shape (sizes read at run time, hidden units not a multiple of the vector width)
SHAPES = pytest.mark.parametrize("n_in, hidden, n_out", [(4, 100, 2), (8, 256, 4), (3, 21, 5)])
ACTIVATIONS = pytest.mark.parametrize("activation", [nn.Tanh, nn.ReLU])


def adam_with_state(module: nn.Module, weight_decay: float = 0.0) -> th.optim.Adam:
    """An Adam that has made one step (native fits need its state), as BDPI's policies make it."""
    optimizer = th.optim.Adam(module.parameters(), lr=1e-3, weight_decay=weight_decay, fused=True)
    for p in module.parameters():
        p.grad = th.randn_like(p) * 0.1
    optimizer.step()
    return optimizer


def twin(module: nn.Module, optimizer: th.optim.Optimizer) -> tuple[nn.Module, th.optim.Optimizer]:
    other = copy.deepcopy(module)
    other_optimizer = type(optimizer)(other.parameters(), **optimizer.defaults)
    other_optimizer.load_state_dict(copy.deepcopy(optimizer.state_dict()))  # no shared state tensors
    return other, other_optimizer


def assert_same_state(a: nn.Module, a_optimizer, b: nn.Module, b_optimizer) -> None:
    for p, q in zip(a.parameters(), b.parameters()):
        th.testing.assert_close(p, q, **TOLERANCE)
        th.testing.assert_close(p.grad, q.grad, **TOLERANCE)  # the last epoch's gradients
        sp, sq = a_optimizer.state[p], b_optimizer.state[q]
        assert float(sp["step"]) == float(sq["step"])
        th.testing.assert_close(sp["exp_avg"], sq["exp_avg"], **TOLERANCE)
        th.testing.assert_close(sp["exp_avg_sq"], sq["exp_avg_sq"], rtol=1e-4, atol=1e-9)


def reference_fit(loss_fn, optimizer: th.optim.Optimizer, epochs: int) -> float:
    """The reference's epoch loop (as PyTorchFits runs it): autograd, then Adam's step."""
    for _ in range(epochs):
        loss = loss_fn()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return loss.item()


def make_actor(n_in: int, hidden: int, n_out: int, activation: type[nn.Module] = nn.Tanh) -> Actor:
    return Actor(FlattenExtractor(spaces.Box(-1, 1, (n_in,))), n_out, [hidden], activation)


@SHAPES
@ACTIVATIONS
@pytest.mark.parametrize("weight_decay", [0.0, 0.01])
def test_fit_ensemble_matches_the_reference(n_in, hidden, n_out, activation, weight_decay):
    """The critics' fit: each member its own MSE (fits.critic_loss), Adam, epoch after epoch."""
    th.manual_seed(0)
    n_members, batch, epochs = 5, 37, 20
    mlp = EnsembleMLP(n_members, n_in, n_out, [hidden], activation)
    optimizer = adam_with_state(mlp, weight_decay)
    fused, fused_optimizer = twin(mlp, optimizer)
    x, target = th.randn(n_members, batch, n_in), th.randn(n_members, batch, n_out)

    loss = reference_fit(lambda: critic_loss(mlp(x), target), optimizer, epochs)
    fused_loss = native.fit_ensemble(fused.params, fused.activation, x, target, fused_optimizer, epochs)
    assert fused_loss == pytest.approx(loss, rel=1e-5)
    assert_same_state(mlp, optimizer, fused, fused_optimizer)


@pytest.mark.parametrize("n_groups", [1, 3])
@pytest.mark.parametrize("learning_advice", [0.0, 0.5])
@pytest.mark.parametrize("n_threads", [1, 3])
@pytest.mark.parametrize(
    "n_in, hidden, n_out, activation", [(8, 256, 4, nn.Tanh), (3, 21, 5, nn.ReLU), (4, 100, 2, nn.Tanh)]
)
def test_fit_cpi_matches_the_reference(n_groups, learning_advice, n_threads, n_in, hidden, n_out, activation):
    """The actor's CPI update: group after group, each group's targets (Eq. 4-5,
    targets.actor_target with cpi_weights) made from the actor as the previous groups' fits
    left it, then fitted to fits.actor_loss through policies.Actor (bounded logits, softmax,
    tiny gradients flushed). One group is the joint update."""
    th.manual_seed(2)
    batch, epochs, actor_lambda = 200, 6, 0.3  # 200 rows: up to 4 threads split a group
    actor = make_actor(n_in, hidden, n_out, activation)
    with th.no_grad():  # some logits far apart: the bound of policies.bounded_logits holds there
        actor.logits[-1].weight.mul_(30.0)
    optimizer = adam_with_state(actor)
    fused, fused_optimizer = twin(actor, optimizer)
    x = th.randn(n_groups * batch, n_in)
    q_a = th.randn(n_groups, batch, n_out)
    q_a[0, 0] = 1.0  # a tie: the first maximum is greedy, as torch.argmax picks
    advice = th.softmax(3.0 * th.randn(n_groups, batch, n_out), dim=-1)
    advice[0, 1] = th.nn.functional.one_hot(th.tensor(0), n_out)  # a deterministic advisor on some rows
    advice[-1, 2] = 0.0  # no information: the shaping keeps pi
    q_a[-1, 3, 1] = float("nan")  # greedy: torch.argmax's NaN

    losses, targets = [], []
    for group in range(n_groups):
        rows = x[group * batch : (group + 1) * batch]
        with th.no_grad():
            target = actor_target(actor(rows), q_a[group], actor_lambda, advice[group], learning_advice)
        targets.append(target)
        losses.append(
            reference_fit(lambda rows=rows, target=target: actor_loss(actor(rows), target), optimizer, epochs)
        )

    weights = cpi_weights(actor_lambda, learning_advice)
    threads = th.get_num_threads()
    th.set_num_threads(n_threads)  # the rows of a group split between threads, or not
    try:
        result = native.fit_cpi(fused.params, fused.activation, x, q_a, advice, weights, fused_optimizer, epochs)
    finally:
        th.set_num_threads(threads)
    assert result is not None
    fused_loss, fused_targets = result
    th.testing.assert_close(fused_targets[0, 0], targets[0][0], **TOLERANCE)  # the tie
    th.testing.assert_close(fused_targets, th.stack(targets), **TOLERANCE)
    assert fused_loss == pytest.approx(np.mean(losses), rel=1e-4)
    assert_same_state(actor, optimizer, fused, fused_optimizer)


@SHAPES
@ACTIVATIONS
def test_forward_matches_pytorch(n_in, hidden, n_out, activation):
    th.manual_seed(4)
    q_a, q_b = EnsembleMLP(5, n_in, n_out, [hidden], activation), EnsembleMLP(5, n_in, n_out, [hidden], activation)
    q_a.native = q_b.native = True
    x = th.randn(5, 300, n_in)  # more than one chunk of samples per member
    net = nn.Sequential(nn.Linear(n_in, hidden), activation(), nn.Linear(hidden, n_out))
    net_params = [(net[0].weight, net[0].bias), (net[2].weight, net[2].bias)]
    with th.no_grad():
        net[2].weight.mul_(30.0)  # some logits more than 40 apart
        expected = [mlp_t(x.transpose(1, 2), mlp.params, mlp.activation).transpose(1, 2) for mlp in (q_a, q_b)]
        expected_probs = th.softmax(bounded_logits(mlp_t(x[0].t(), net_params, net[1])), dim=0).t()
        th.testing.assert_close(q_a(x), expected[0], **TOLERANCE)
        th.testing.assert_close(stacked_forward(x, [q_a, q_b]), th.stack(expected), **TOLERANCE)
        probs = native.forward(net_params, net[1], x[0], softmax=True)
        th.testing.assert_close(probs, expected_probs, rtol=1e-4, atol=1e-5)
        with pytest.raises(ValueError, match="out must be a contiguous float32 tensor of shape"):
            native.forward(q_a.params, q_a.activation, x, out=th.empty(5, 300, n_out + 1))
    assert native.forward(q_a.params, q_a.activation, x) is None, "autograd is recording: not covered"


def assert_tanh_accurate() -> None:
    """The kernel's own tanh (one unit, weights 1) within 5 ulps with FMA, 7 without, on
    pre-activations from 1e-30 to 20 of either sign, densely where the error peaks (3.5 to 8.5)."""
    q = EnsembleMLP(1, 1, 1, [1], nn.Tanh)
    magnitudes = th.cat(
        [th.logspace(-30, np.log10(20.0), 20_000, dtype=th.float64), th.linspace(3.5, 8.5, 200_000, dtype=th.float64)]
    )
    x = th.cat([magnitudes, -magnitudes, th.zeros(1, dtype=th.float64)]).float()
    with th.no_grad():
        for w, b in q.params:
            w.fill_(1.0)
            b.zero_()
        out = native.forward(q.params, q.activation, x.view(1, -1, 1))
    assert out is not None
    expected = th.tanh(x.double())
    ulp = (th.nextafter(expected.abs().float(), th.tensor(np.inf)) - expected.abs().float()).double()
    error_in_ulps = ((out.view(-1).double() - expected).abs() / ulp.clamp_min(1e-45)).max().item()
    assert error_in_ulps <= (5.0 if native.library().bdpi_fused_fit_fma() else 7.0)


def test_tanh_within_a_few_ulps():
    assert_tanh_accurate()


def test_infinite_input_gives_what_torch_gives():
    """Padding units (21 hidden units fill 2 vectors) must not turn 0 * inf into NaN outputs."""
    th.manual_seed(7)
    q = EnsembleMLP(2, 3, 2, [21], nn.Tanh)
    q.native = True
    x = th.randn(2, 5, 3)
    x[0, 1, 2] = float("inf")
    x[1, 3, 0] = -float("inf")
    with th.no_grad():
        expected = mlp_t(x.transpose(1, 2), q.params, q.activation).transpose(1, 2)
        out = q(x)
    assert not out.isnan().any()
    th.testing.assert_close(out, expected, **TOLERANCE)


def test_forward_leaves_to_pytorch_what_it_cannot_do():
    th.manual_seed(5)
    q = EnsembleMLP(3, 4, 2, [8], nn.Tanh)
    q.native = True
    actor_net = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 2))
    actor_params = [(actor_net[0].weight, actor_net[0].bias), (actor_net[2].weight, actor_net[2].bias)]
    with th.no_grad():
        assert native.forward(q.params, q.activation, th.randn(2, 6, 4)) is None, "2 inputs for 3 members"
        assert native.forward(q.params, q.activation, th.randn(3, 6, 5)) is None, "5 features for 4 inputs"
        assert native.forward(actor_params, nn.Tanh(), th.randn(3, 6, 4)) is None, "3-d inputs for one MLP"
        assert native.forward(q.params, q.activation, th.randn(3, 6, 4).double()) is None
        # a trace records tensor operations only: it must not capture an opaque C++ call
        traced = th.jit.trace(q, th.randn(3, 6, 4), check_trace=False)
        x = th.randn(3, 6, 4)
        th.testing.assert_close(traced(x), q(x), **TOLERANCE)
    for p in q.parameters():
        p.requires_grad_(False)
    x = th.randn(3, 6, 4, requires_grad=True)  # frozen network, gradient wanted for the input
    q(x).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_nan_stays_nan():
    th.manual_seed(6)
    x = th.randn(3, 6, 4)
    x[1, 2, 0] = float("nan")
    for activation in (nn.Tanh, nn.ReLU):
        q = EnsembleMLP(3, 4, 2, [8], activation)
        q.native = True
        with th.no_grad():
            out = q(x)
        assert out[1, 2].isnan().all() and not out[0].isnan().any() and not out[1, 3].isnan().any()


def test_fused_critic_fits_are_independent():
    """A member's fit sees only its own targets: changing one member's changes no other member."""
    th.manual_seed(4)
    mlp = EnsembleMLP(3, 4, 2, [32], nn.Tanh)
    optimizer = adam_with_state(mlp)
    other, other_optimizer = twin(mlp, optimizer)
    x, target = th.randn(3, 20, 4), th.randn(3, 20, 2)
    changed = target.clone()
    changed[1] += 100.0
    native.fit_ensemble(mlp.params, mlp.activation, x, target, optimizer, 5)
    native.fit_ensemble(other.params, other.activation, x, changed, other_optimizer, 5)
    for (w, b), (w_other, b_other) in zip(mlp.params, other.params):
        for member in (0, 2):
            th.testing.assert_close(w[member], w_other[member], rtol=0, atol=0)
            th.testing.assert_close(b[member], b_other[member], rtol=0, atol=0)
        assert not th.allclose(w[1], w_other[1])


def test_fit_marks_parameters_modified():
    mlp = EnsembleMLP(3, 4, 2, [8], nn.Tanh)
    optimizer = adam_with_state(mlp)
    versions = [p._version for p in mlp.parameters()]
    assert native.fit_ensemble(mlp.params, mlp.activation, th.randn(3, 8, 4), th.randn(3, 8, 2), optimizer, 2)
    assert all(p._version > v for p, v in zip(mlp.parameters(), versions))


def test_fits_not_covered_change_nothing():
    th.manual_seed(2)
    x, target = th.randn(3, 8, 4), th.randn(3, 8, 2)
    cases = {
        "two hidden layers": (EnsembleMLP(3, 4, 2, [8, 8], nn.Tanh), adam_with_state),
        "ELU": (EnsembleMLP(3, 4, 2, [8], nn.ELU), adam_with_state),
        "SGD": (EnsembleMLP(3, 4, 2, [8], nn.Tanh), lambda m: th.optim.SGD(m.parameters(), lr=0.1)),
        "no Adam state yet": (EnsembleMLP(3, 4, 2, [8], nn.Tanh), lambda m: th.optim.Adam(m.parameters())),
        "float64": (EnsembleMLP(3, 4, 2, [8], nn.Tanh).double(), adam_with_state),
        "targets for 2 members": (EnsembleMLP(3, 4, 2, [8], nn.Tanh), adam_with_state),
    }
    for name, (mlp, make_optimizer) in cases.items():
        optimizer = make_optimizer(mlp)
        before = [p.detach().clone() for p in mlp.parameters()]
        inputs = {"float64": (x.double(), target.double()), "targets for 2 members": (x, target[:2])}.get(
            name, (x, target)
        )
        assert native.fit_ensemble(mlp.params, mlp.activation, *inputs, optimizer, 3) is None, name
        assert all(th.equal(p, q) for p, q in zip(mlp.parameters(), before)), name


def test_build_failure_warns_and_falls_back(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # nothing cached: it must build
    monkeypatch.setenv("CXX", "false")  # a "compiler" that always fails
    native.library.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="C\\+\\+ kernels are unavailable"):
            assert native.library() is None
        assert not list(tmp_path.rglob("*.so")), "a failed build must leave no library behind"
    finally:
        monkeypatch.undo()
        native.library.cache_clear()


def test_portable_build_when_tuning_is_refused(monkeypatch, tmp_path):
    """A compiler that refuses the CPU-tuned flags gets the portable build (its own threads)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(native, "TUNING_FLAGS", ["-fno-such-flag-sb3-bdpi"])
    native.library.cache_clear()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert native.library() is not None
        assert len(list(tmp_path.rglob("*.so"))) == 1
        test_fit_ensemble_matches_the_reference(8, 256, 4, nn.Tanh, 0.0)
        test_fit_cpi_matches_the_reference(1, 0.0, 2, 4, 100, 2, nn.Tanh)
        assert_tanh_accurate()
    finally:
        monkeypatch.undo()
        native.library.cache_clear()


def test_build_is_cached(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    compiler, flags = native._compiler(), native._flag_sets()[0]
    first = native._build(compiler, *flags)
    mtime = os.stat(first).st_mtime_ns
    assert native._build(compiler, *flags) == first and os.stat(first).st_mtime_ns == mtime


@pytest.mark.parametrize("actor_update", ["sequential", "joint"])
@pytest.mark.parametrize("critic_sampling", ["independent", "bootstrap"])
def test_bdpi_trains_the_same_with_either_backend(monkeypatch, actor_update, critic_sampling):
    """One BDPI training step from the same state, with the C++ kernels or with the PyTorch
    reference, ends in the same networks and optimizer states."""
    from sb3_bdpi.bdpi.fits import make_fits

    kwargs = dict(n_critics=3, batch_size=16, buffer_size=500, learning_starts=64, critic_epochs=5, actor_epochs=5)
    model = BDPI(
        "MlpPolicy",
        "CartPole-v1",
        seed=0,
        policy_kwargs=dict(net_arch=[16]),
        actor_update=actor_update,
        critic_sampling=critic_sampling,
        **kwargs,
    )
    model.learn(80)  # fills the buffer and creates the optimizers' states
    fused_fits = []
    fit = native._fit
    monkeypatch.setattr(native, "_fit", lambda *args, **kw: fused_fits.append(fit(*args, **kw)) or fused_fits[-1])
    states = {}
    for backend in ("native", "pytorch"):
        twin_model = copy.deepcopy(model)
        twin_model.fits = make_fits(backend, twin_model.policy)
        th.manual_seed(3)
        np.random.seed(3)  # the replay buffer samples with NumPy
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no fallback warning either
            twin_model.train(gradient_steps=1, batch_size=16)
        states[backend] = (twin_model.policy.state_dict(), twin_model.policy.critic_optimizer.state_dict())
    n_fits = 2  # the critics' fit and the actor's whole CPI update, in C++; none with the reference
    assert len(fused_fits) == n_fits and all(loss is not None for loss in fused_fits)
    for name, value in states["native"][0].items():
        th.testing.assert_close(value, states["pytorch"][0][name], **TOLERANCE, msg=name)
    for key, state in states["native"][1]["state"].items():
        th.testing.assert_close(state["exp_avg"], states["pytorch"][1]["state"][key]["exp_avg"], **TOLERANCE)


def test_backend_native_names_what_the_kernels_do_not_cover():
    with pytest.raises(ValueError, match="2 hidden layers"):
        BDPI("MlpPolicy", "CartPole-v1", backend="native", policy_kwargs=dict(net_arch=[8, 8])).learn(1)
    with pytest.raises(ValueError, match="activation ELU"):
        BDPI("MlpPolicy", "CartPole-v1", backend="native", policy_kwargs=dict(activation_fn=nn.ELU)).learn(1)


def test_backend_auto_says_once_where_it_falls_back():
    model = BDPI(
        "MlpPolicy",
        "CartPole-v1",
        n_critics=2,
        batch_size=8,
        learning_starts=8,
        critic_epochs=1,
        actor_epochs=1,
        policy_kwargs=dict(net_arch=[8, 8]),
    )
    with pytest.warns(RuntimeWarning, match="PyTorch reference where the C\\+\\+ kernels do not cover") as record:
        model.learn(20)
        model.learn(20, reset_num_timesteps=False)
    assert len([w for w in record if "kernels do not cover" in str(w.message)]) == 1
    assert type(model.fits).__name__ == "NativeFits" and model.fits.critic_gap and model.fits.actor_gap


def test_predict_never_builds_the_kernels(tmp_path, monkeypatch):
    """A loaded model predicts with PyTorch: compiling happens at learn() (or sb3_bdpi.build), never in predict()."""
    model = BDPI(
        "MlpPolicy", "CartPole-v1", n_critics=2, batch_size=8, learning_starts=8, critic_epochs=1, actor_epochs=1
    )
    model.save(tmp_path / "model.zip")
    built = []
    monkeypatch.setattr(native, "library", lambda: built.append(1))
    loaded = BDPI.load(tmp_path / "model.zip")
    loaded.predict(np.zeros(4, dtype=np.float32))
    assert not built


def test_build_command_builds_and_names_the_library():
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "sb3_bdpi.build"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "the C++ kernels are ready" in result.stdout and ".so" in result.stdout


def test_backend_auto_takes_the_reference_for_a_cnn_without_compiling_or_warning(monkeypatch):
    """The kernels never cover a trainable encoder: a CnnPolicy user gets the reference, no
    compile and no warning (with backend='native' it is an error, tested above)."""
    from stable_baselines3.common.envs import FakeImageEnv

    built = []
    monkeypatch.setattr(native, "library", lambda: built.append(1))
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1)
    model = BDPI("CnnPolicy", env, n_critics=2, batch_size=8, learning_starts=8, critic_epochs=1, actor_epochs=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        model.learn(16)
    assert type(model.fits).__name__ == "PyTorchFits" and not built
