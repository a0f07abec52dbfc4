"""BDPI's regressions and forwards in C++, for one-hidden-layer MLPs on the CPU: the fast path.

:class:`sb3_bdpi.bdpi.fits.PyTorchFits` is the reference of these fits (autograd, Adam's
``step()``); ``fused_fit.cpp`` computes the same loss, gradients and Adam step in one pass over
each chunk of samples, with the weights and the gradient accumulators in registers and L1
cache, and the evaluation forwards the same way (docs/benchmarks.md has the figures).
``tests/test_native.py`` checks every formula the kernel repeats against the Python one.

The source is compiled at an explicit moment: the first ``learn()`` of a model with
``backend="auto"`` or ``"native"`` (one line on stderr while it compiles, a few seconds), or
``python -m sb3_bdpi.build`` beforehand. ``predict()`` never compiles: a loaded model computes
with PyTorch until it trains. The library goes to ``$XDG_CACHE_HOME/sb3_bdpi`` (default
``~/.cache/sb3_bdpi``), one file per source, compiler, flags and CPU (``-march=native``: a
machine with another CPU builds its own), loaded with :mod:`ctypes`. Without a compiler BDPI
trains with the reference and says so once.

The fast path covers what the shipped settings use: float32 CPU tensors, one hidden layer,
Tanh or ReLU, a features extractor without parameters (e.g. ``Flatten``), and
``torch.optim.Adam`` (plain, as BDPI's policies create it); :func:`unsupported` names what it
does not cover. :func:`fit_ensemble` and :func:`fit_cpi` return ``None`` where they do not apply
(nothing is changed then), and the caller runs the reference.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path

import torch as th
from torch import nn

Layer = tuple[th.Tensor, th.Tensor]  # as in sb3_bdpi.bdpi.ensemble, which uses this module

SOURCE = Path(__file__).with_name("fused_fit.cpp")
VERSION = 4  # bdpi_fused_fit_version() of the source this module calls
# The translation unit is compiled with -ffast-math but keeps NaN and infinities (so NaN inputs
# give NaN outputs, as in torch) and the order of its sums: reassociated, the chains of
# multiply-adds of the forward pass became trees of multiplies and adds (~5% slower; the source
# splits the sums where that pays). It is linked without -ffast-math: linking with it would set
# flush-to-zero for the whole process.
COMPILE_FLAGS = [
    "-O3",
    "-ffast-math",
    "-fno-finite-math-only",
    "-fno-associative-math",
    "-std=c++17",
    "-fPIC",
    "-pthread",
]
LINK_FLAGS = ["-shared", "-pthread"]
# This CPU's vector units, AVX-512 where present (1.6x faster than 8-lane vectors here)
TUNING_FLAGS = ["-march=native", "-mprefer-vector-width=512"]
MAX_DIMS = 64  # inputs and outputs at most (kMaxDims in fused_fit.cpp)
BUILD_TIMEOUT_S = 300
_ACTIVATIONS = {nn.Tanh: 0, nn.ReLU: 1}  # the kernel's `relu` flag


def _compiler() -> str | None:
    candidates = [os.environ.get("CXX"), "c++", "g++", "clang++"]
    return next((path for c in candidates if c and (path := shutil.which(c))), None)


def _cpu_fingerprint() -> str:
    """-march=native code runs only on CPUs with the same features."""
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags"))
    except (OSError, StopIteration):
        flags = ""
    return f"{platform.machine()} {platform.processor()} {flags}"


def _cache_dir() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "sb3_bdpi"


def _flag_sets() -> list[tuple[list[str], list[str]]]:
    """(compile, link) flags, best first: tuned for this CPU and run on torch's own OpenMP
    threads (where torch's are OpenMP's), then portable (for compilers that refuse the first)."""
    threading = ["-fopenmp", "-DBDPI_OPENMP"] if "parallel backend: OpenMP" in th.__config__.parallel_info() else []
    return [(COMPILE_FLAGS + TUNING_FLAGS + threading, LINK_FLAGS + threading), (COMPILE_FLAGS, LINK_FLAGS)]


def _build(compiler: str, compile_flags: list[str], link_flags: list[str]) -> Path:
    """Compile the source (once per source, compiler, flags and CPU); return the library's path."""
    version = subprocess.run(
        [compiler, "--version"], capture_output=True, text=True, check=True, timeout=BUILD_TIMEOUT_S
    ).stdout
    key = hashlib.sha256(
        "\n".join(
            [SOURCE.read_text(), compiler, version, " ".join(compile_flags + link_flags), _cpu_fingerprint()]
        ).encode()
    ).hexdigest()[:16]
    library = _cache_dir() / f"fused_fit-{key}.so"
    if not library.exists():
        _compile(compiler, compile_flags, link_flags, library)
    return library


def _load(compiler: str) -> ctypes.CDLL:
    """The first flag set that builds and loads, or RuntimeError with every attempt's error."""
    errors = []
    for compile_flags, link_flags in _flag_sets():
        try:
            lib = ctypes.CDLL(str(_build(compiler, compile_flags, link_flags)))
            if lib.bdpi_fused_fit_version() != VERSION:
                raise RuntimeError(f"fused_fit version {lib.bdpi_fused_fit_version()}, expected {VERSION}")
            return lib
        except (OSError, RuntimeError, subprocess.SubprocessError) as error:
            errors.append(str(error))
    raise RuntimeError("\n".join(errors))


def _compile(compiler: str, compile_flags: list[str], link_flags: list[str], library: Path) -> None:
    print(f"sb3_bdpi: compiling BDPI's C++ kernels for this CPU, once (a few seconds): {library}", file=sys.stderr)
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as tmp:
        obj, built = Path(tmp) / "fused_fit.o", Path(tmp) / "fused_fit.so"
        for command in (
            [compiler, *compile_flags, "-c", str(SOURCE), "-o", str(obj)],
            [compiler, *link_flags, str(obj), "-o", str(built), "-lm"],
        ):
            result = subprocess.run(command, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
            if result.returncode != 0:
                raise RuntimeError(f"{' '.join(command)} failed:\n{result.stderr[-2000:]}")
        os.replace(built, library)  # atomic: concurrent processes never load a half-written file


_unavailable: list[str] = []  # why library() returned None


def unavailable_reason() -> str:
    return _unavailable[0] if _unavailable else "not tried yet"


@lru_cache(maxsize=1)
def library() -> ctypes.CDLL | None:
    """The compiled kernels (built now if this CPU has none yet), or None with a warning (no
    compiler, or the build failed): BDPI trains with the PyTorch reference then."""
    _unavailable.clear()
    compiler = _compiler() if sys.platform != "win32" else None
    if compiler is None:
        _unavailable.append("no C++ compiler found: install g++ or set $CXX")
    else:
        try:
            lib = _load(compiler)
        except (OSError, RuntimeError, subprocess.SubprocessError) as error:
            _unavailable.append(f"the build failed: {error}")
    if _unavailable:
        warnings.warn(
            f"sb3_bdpi: the C++ kernels are unavailable ({_unavailable[0]}); BDPI trains with the "
            "PyTorch reference (slower, same results). backend='pytorch' chooses it without this warning.",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    pointers = ctypes.POINTER(ctypes.c_void_p)
    common = [pointers] * 4 + [ctypes.c_int, ctypes.c_double] + [ctypes.c_double] * 5 + [ctypes.c_int] * 2
    lib.bdpi_fit_ensemble.argtypes = [ctypes.c_int] * 5 + [ctypes.c_void_p] * 2 + common
    lib.bdpi_fit_cpi.argtypes = (
        [ctypes.c_int] * 5 + [ctypes.c_void_p] * 3 + [ctypes.c_double] * 3 + [ctypes.c_void_p] + common
    )
    lib.bdpi_fit_ensemble.restype = lib.bdpi_fit_cpi.restype = ctypes.c_double
    lib.bdpi_forward.argtypes = [ctypes.c_int] * 5 + [ctypes.c_void_p, pointers, ctypes.c_void_p] + [ctypes.c_int] * 3
    lib.bdpi_forward.restype = ctypes.c_int
    return lib


def forward(
    params: list[Layer], activation: nn.Module, x: th.Tensor, out: th.Tensor | None = None, softmax: bool = False
) -> th.Tensor | None:
    """The outputs of a one-hidden-layer MLP, or of an ensemble of them, without autograd.

    :param params: an ensemble's layers, weights (N, out, in) and biases (N, out, 1), on inputs
        x (N, B, in); or one MLP's ``nn.Linear`` layers on inputs x (B, in)
    :param out: where to write the outputs, x.shape[:-1] + (out,), contiguous; else a new tensor
    :param softmax: return softmax(bounded logits), as the actor does
        (:func:`sb3_bdpi.bdpi.policies.bounded_logits`)
    :return: the outputs, or None if not covered (autograd is recording, another activation,
        device, dtype or depth): the caller computes them with tensor operations then
    """
    if not _covered(params, activation, x):
        return None
    x = x.contiguous()
    lib = library()
    if lib is None:
        return None
    tensors = [p for layer in params for p in layer]
    (w1, _), (w2, _) = params
    shape = x.shape[:-1] + w2.shape[-2:-1]
    if out is None:
        out = x.new_empty(shape)
    elif out.shape != shape or not out.is_contiguous() or out.dtype != th.float32:
        raise ValueError(f"out must be a contiguous float32 tensor of shape {tuple(shape)}, got {tuple(out.shape)}")
    status = lib.bdpi_forward(
        x.shape[0] if x.dim() == 3 else 1,
        w1.shape[-1],
        w1.shape[-2],
        w2.shape[-2],
        x.shape[-2],
        x.data_ptr(),
        (ctypes.c_void_p * 4)(*(t.data_ptr() for t in tensors)),
        out.data_ptr(),
        _ACTIVATIONS[type(activation)],
        int(softmax),
        th.get_num_threads(),
    )
    return out if status == 0 else None


def fit_ensemble(
    params: list[Layer],
    activation: nn.Module,
    x: th.Tensor,
    target: th.Tensor,
    optimizer: th.optim.Optimizer,
    epochs: int,
) -> float | None:
    """Fit every member of an ensemble to its own MSE for ``epochs`` Adam steps, in place.

    :param params: the ensemble's two layers, weights (N, out, in), biases (N, out, 1)
    :param x: inputs (N, B, in); ``target``: (N, B, out)
    :return: the sum of the members' MSEs in the last epoch, or None if the fit is not covered
        (nothing was changed then)
    """
    return _fit("bdpi_fit_ensemble", params, activation, x, target, optimizer, epochs)


def fit_cpi(
    params: list[Layer],
    activation: nn.Module,
    x: th.Tensor,
    q_a: th.Tensor,
    advice: th.Tensor | None,
    weights: tuple[float, float, float],
    optimizer: th.optim.Optimizer,
    epochs: int,
) -> tuple[float, th.Tensor] | None:
    """The actor's CPI update (Eq. 4-5) towards G critics, one after the other, in place.

    For g = 1..G: the targets of group g, ``A pi + B shaping(pi, advice) + C Gamma(Q^A_g)``
    (:func:`sb3_bdpi.bdpi.targets.actor_target`), come from the actor as the fits towards groups
    1..g-1 left it; then ``epochs`` Adam steps on them. G = 1 with all the rows: the joint update.

    :param params: the MLP's two ``nn.Linear`` layers, weights (out, in), biases (out,)
    :param x: inputs (G * B, in), group after group; ``q_a``: the critics' Q^A, (G, B, out);
        ``advice``: pi_src on the same rows, (G, B, out), or None without learning-time advice
    :param weights: (A, B, C) of :func:`sb3_bdpi.bdpi.targets.cpi_weights` (B = 0: advice not read)
    :return: the mean over groups of their last epoch's MSE and the targets (G, B, out), or None
        if the fit is not covered (nothing was changed then)
    """
    n_groups, batch, n_out = q_a.shape
    a, b, c = weights
    rows = q_a.reshape(-1, n_out)
    advice = advice if b > 0.0 else None  # not read without learning-time advice
    if epochs < 1 or (b > 0.0 and (advice is None or advice.shape != q_a.shape)):
        return None
    if advice is not None and (advice.device.type != "cpu" or advice.dtype != th.float32):
        return None
    target = x.new_empty(q_a.shape)
    advice = None if advice is None else advice.contiguous()
    loss = _fit(
        "bdpi_fit_cpi",
        params,
        activation,
        x,
        rows,
        optimizer,
        epochs,
        leading=(n_groups,),
        batch=batch,
        inputs=(None if advice is None else advice.data_ptr(), a, b, c, target.data_ptr()),
        adam_steps=epochs * n_groups,
    )
    return None if loss is None else (loss, target)


def _fit(
    kernel: str,
    params: list[Layer],
    activation: nn.Module,
    x: th.Tensor,
    target: th.Tensor,
    optimizer: th.optim.Optimizer,
    epochs: int,
    leading: tuple[int, ...] | None = None,
    batch: int | None = None,
    inputs: tuple = (),
    adam_steps: int | None = None,
) -> float | None:
    """Call a fit kernel: (leading sizes, n_in, hidden, n_out, batch, x, target, *inputs,
    parameters, gradients, Adam's moments, epochs, step, Adam's options, activation, threads).
    ``leading`` defaults to the ensemble's size (none for one MLP), ``batch`` to x's rows, and
    ``adam_steps`` (the steps the kernel makes) to ``epochs``."""
    if not _covered(params, activation, x, target):
        return None
    tensors = [p for layer in params for p in layer]
    x, target = x.contiguous(), target.contiguous()
    adam = _adam_options(optimizer, tensors)
    if adam is None:
        return None
    states = [optimizer.state[p] for p in tensors]
    moments = [s[name] for s in states for name in ("exp_avg", "exp_avg_sq")]
    if any(t.device.type != "cpu" or t.dtype != th.float32 or not t.is_contiguous() for t in moments):
        return None
    lib = library()
    if lib is None:
        return None
    step = float(states[0]["step"])
    for p in tensors:
        if p.grad is None or p.grad.shape != p.shape or not p.grad.is_contiguous():
            p.grad = th.empty_like(p)

    def pointers(ts: list[th.Tensor]) -> ctypes.Array:
        return (ctypes.c_void_p * 4)(*(t.data_ptr() for t in ts))

    (w1, _), (w2, _) = params
    loss = getattr(lib, kernel)(
        *(x.shape[:-2] if leading is None else leading),  # n_members, for an ensemble; n_groups (CPI)
        w1.shape[-1],
        w1.shape[-2],
        w2.shape[-2],
        x.shape[-2] if batch is None else batch,
        x.data_ptr(),
        target.data_ptr(),
        *inputs,
        pointers(tensors),
        pointers([p.grad for p in tensors]),
        pointers([s["exp_avg"] for s in states]),
        pointers([s["exp_avg_sq"] for s in states]),
        epochs,
        step,
        *adam,
        _ACTIVATIONS[type(activation)],
        th.get_num_threads(),
    )
    if loss < 0:  # sizes the kernel does not take (prevented by _covered)
        raise RuntimeError(f"{kernel} refused inputs {tuple(x.shape)} and layers {[tuple(t.shape) for t in tensors]}")
    th._foreach_add_([s["step"] for s in states], float(epochs if adam_steps is None else adam_steps))
    for t in [*tensors, *moments]:  # written through raw pointers: tell autograd they changed
        th.autograd.graph.increment_version(t)
    return loss


def unsupported(
    params: list[Layer], activation: nn.Module, features_extractor: nn.Module, optimizer: th.optim.Optimizer
) -> str | None:
    """Why the kernels do not cover fitting this network, or None if they do. What they need:
    one hidden layer (two Linear layers), Tanh or ReLU, at most MAX_DIMS inputs and outputs, a
    features extractor without parameters, float32 CPU tensors, and a plain Adam."""
    if len(params) != 2:
        return f"{len(params) - 1} hidden layers (the kernels fit one)"
    if type(activation) not in _ACTIVATIONS:
        return f"activation {type(activation).__name__} (the kernels have Tanh and ReLU)"
    (w1, _), (w2, _) = params
    if max(w1.shape[-1], w2.shape[-2]) > MAX_DIMS:
        return f"{w1.shape[-1]} features and {w2.shape[-2]} outputs (the kernels take at most {MAX_DIMS} each)"
    if any(p.requires_grad for p in features_extractor.parameters()):
        return f"a features extractor with parameters ({type(features_extractor).__name__})"
    if any(t.device.type != "cpu" or t.dtype != th.float32 for layer in params for t in layer):
        return f"{w1.dtype} tensors on {w1.device} (the kernels take float32 on the CPU)"
    if type(optimizer) is not th.optim.Adam or _adam_options_unsupported(optimizer):
        return f"optimizer {type(optimizer).__name__} with {optimizer.defaults} (the kernels step a plain Adam)"
    return None


def _adam_options_unsupported(optimizer: th.optim.Optimizer) -> bool:
    group = optimizer.param_groups[0]
    flags = ("amsgrad", "maximize", "differentiable", "capturable", "decoupled_weight_decay")
    return len(optimizer.param_groups) != 1 or any(group.get(flag) for flag in flags)


def _covered(params: list[Layer], activation: nn.Module, x: th.Tensor, target: th.Tensor | None = None) -> bool:
    """Whether the kernels compute this case: two layers of matching shapes, Tanh or ReLU,
    float32 CPU tensors, for a forward (no ``target``) nothing for autograd to record, and no
    tracing, scripting or compiling. A fit (with ``target``) takes x as data, detached."""
    if len(params) != 2 or type(activation) not in _ACTIVATIONS:
        return False
    (w1, b1), (w2, b2) = params
    tensors = [w1, b1, w2, b2, x] + ([] if target is None else [target])
    if any(t.device.type != "cpu" or t.dtype != th.float32 for t in tensors):
        return False
    if target is None and th.is_grad_enabled() and any(t.requires_grad for t in tensors):
        return False  # a forward that autograd must record (fits write their own gradients)
    if th.jit.is_tracing() or th.jit.is_scripting() or th.compiler.is_compiling() or _is_functorch(x):
        return False  # those cannot see a call through ctypes
    if not all(p.is_contiguous() for p in (w1, b1, w2, b2)) or max(w1.shape[-1], w2.shape[-2]) > MAX_DIMS:
        return False
    n_in, hidden, n_out = w1.shape[-1], w1.shape[-2], w2.shape[-2]
    if w1.dim() == 3:  # an ensemble of N: (N, out, in) weights, (N, out, 1) biases, (N, B, in) inputs
        n = w1.shape[0]
        layers_ok = w2.shape == (n, n_out, hidden) and b1.shape == (n, hidden, 1) and b2.shape == (n, n_out, 1)
    else:  # one MLP, nn.Linear's layouts, (B, in) inputs
        layers_ok = w1.dim() == 2 and w2.shape == (n_out, hidden) and b1.shape == (hidden,) and b2.shape == (n_out,)
    if not layers_ok or x.dim() != w1.dim() or x.shape[-1] != n_in or (w1.dim() == 3 and x.shape[0] != w1.shape[0]):
        return False
    return target is None or target.shape == x.shape[:-1] + (n_out,)


def _is_functorch(x: th.Tensor) -> bool:
    """A vmap/grad-transformed tensor (no storage to hand to C++)."""
    check = getattr(getattr(th._C, "_functorch", None), "is_functorch_wrapped_tensor", None)
    return bool(check(x)) if check is not None else False


def _adam_options(optimizer: th.optim.Optimizer, tensors: list[th.Tensor]) -> tuple[float, ...] | None:
    """(lr, beta1, beta2, eps, weight_decay) if ``optimizer`` is a plain Adam holding a state
    for every tensor, all at the same step (tensors fitted together); None otherwise."""
    if type(optimizer) is not th.optim.Adam or _adam_options_unsupported(optimizer):
        return None
    group = optimizer.param_groups[0]
    if isinstance(group["lr"], th.Tensor) or any(isinstance(beta, th.Tensor) for beta in group["betas"]):
        return None
    members = {id(p) for p in group["params"]}
    states = [optimizer.state.get(p) for p in tensors]
    if any(id(p) not in members for p in tensors) or any(not s or "exp_avg" not in s for s in states):
        return None  # a first step creates the state: the caller's optimizer.step() does that
    if len({float(s["step"]) for s in states}) != 1 or any(
        s["exp_avg"].shape != p.shape for s, p in zip(states, tensors)
    ):
        return None
    beta1, beta2 = (float(beta) for beta in group["betas"])
    return float(group["lr"]), beta1, beta2, float(group["eps"]), float(group["weight_decay"])
