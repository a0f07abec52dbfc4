"""The critic ensemble's fit against the machine's float32 ceiling (a roofline-style check).

    python benchmarks/bench_kernels.py                  # ECML LunarLander shape, 1 and 2 threads
    python benchmarks/bench_kernels.py --threads 2 --repeats 20
    PYTHONPATH=/tmp/before python benchmarks/bench_kernels.py   # another tree's sb3_bdpi (an A/B)

Prints, per thread count, in the same run:

- the ceiling: a large float32 matrix product (``torch.mm``, 2048 x 2048), GFLOP/s;
- one critic epoch of BDPI at the ECML LunarLander settings (16 members, minibatches of 256,
  8 -> 256 -> 4, tanh), fitted by the fused C++ kernel (``sb3_bdpi.bdpi.native``) and by the
  PyTorch reference (``backend="pytorch"``), in ms per epoch (best of ``--repeats`` fits of 20 epochs),
  and as matrix-product-equivalent GFLOP/s: 2 x the multiply-adds of the forward (8 + 4 per
  sample and hidden unit) and backward (4 + 4 + 8) passes, tanh and Adam not counted;
- what that epoch time means for BDPI: N_t x 20 = 80 critic epochs per env step.
"""

from __future__ import annotations

import argparse
import platform
import time

import torch as th
from torch import nn

from sb3_bdpi.bdpi import native
from sb3_bdpi.bdpi.ensemble import EnsembleMLP
from sb3_bdpi.bdpi.fits import critic_loss

MEMBERS, BATCH, N_IN, HIDDEN, N_OUT, EPOCHS = 16, 256, 8, 256, 4, 20
MULTIPLY_ADDS = (N_IN + N_OUT) + (N_OUT + N_OUT + N_IN)  # per sample and hidden unit, forward + backward
FLOP_PER_EPOCH = 2 * MULTIPLY_ADDS * MEMBERS * BATCH * HIDDEN


def best_seconds(fn, repeats: int) -> float:
    fn()  # warm-up (and the kernel's build on first use)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def matmul_gflops(repeats: int) -> float:
    a, b = th.randn(2048, 2048), th.randn(2048, 2048)
    return 2 * 2048**3 / best_seconds(lambda: a @ b, repeats) / 1e9


def critic_fits(repeats: int) -> dict[str, float]:
    """Seconds per critic epoch, fused kernel and the PyTorch reference (autograd, Adam's step)."""
    th.manual_seed(0)
    mlp = EnsembleMLP(MEMBERS, N_IN, N_OUT, [HIDDEN], nn.Tanh)
    optimizer = th.optim.Adam(mlp.parameters(), lr=1e-4, fused=True)
    for p in mlp.parameters():
        p.grad = th.zeros_like(p)
    optimizer.step()  # the fused kernel steps Adam on its existing state
    x, target = th.randn(MEMBERS, BATCH, N_IN), th.randn(MEMBERS, BATCH, N_OUT)

    def fused() -> None:
        assert native.fit_ensemble(mlp.params, mlp.activation, x, target, optimizer, EPOCHS) is not None

    def reference() -> None:
        for _ in range(EPOCHS):
            loss = critic_loss(mlp(x), target)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

    results = {"pytorch": best_seconds(reference, repeats) / EPOCHS}
    if native.library() is not None:
        results["fused"] = best_seconds(fused, repeats) / EPOCHS
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=12, help="timed repetitions (best is printed)")
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, torch {th.__version__}, kernel {native.SOURCE}")
    shape = f"{MEMBERS} members x {BATCH} samples, {N_IN}-{HIDDEN}-{N_OUT} tanh"
    print(f"critic epoch: {shape}, {FLOP_PER_EPOCH / 1e6:.1f} MFLOP")
    for threads in args.threads:
        th.set_num_threads(threads)
        ceiling = matmul_gflops(args.repeats)
        print(f"{threads} thread(s): torch.mm 2048x2048 {ceiling:7.1f} GFLOP/s (the ceiling)")
        for variant, seconds in critic_fits(args.repeats).items():
            gflops = FLOP_PER_EPOCH / seconds / 1e9
            print(
                f"{threads} thread(s): critic epoch, {variant:<10} {seconds * 1e3:6.3f} ms  {gflops:6.1f} GFLOP/s "
                f"({gflops / ceiling:5.1%} of the ceiling)  80 epochs = {80 * seconds * 1e3:5.1f} ms per env step"
            )


if __name__ == "__main__":
    main()
