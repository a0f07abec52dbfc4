"""``python -m sb3_bdpi.build``: compile BDPI's C++ kernels now, for this CPU.

The first ``learn()`` does it otherwise (a few seconds). Useful before a timed run, on each
kind of machine of a cluster, or to see the compiler's error where the build fails.
"""

from __future__ import annotations

import sys
import warnings

from sb3_bdpi.bdpi import native


def main() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        library = native.library()
    if library is None:
        sys.exit(f"sb3_bdpi.build: the C++ kernels are unavailable: {native.unavailable_reason()}")
    print(f"sb3_bdpi.build: the C++ kernels are ready: {library._name}")


if __name__ == "__main__":
    main()
