"""``python -m sb3_bdpi.record_video``: rl-zoo3's ``record_video`` with BDPI registered.

Every flag of ``python -m rl_zoo3.record_video`` works, and ``--gym-packages`` as in ``enjoy``.
The zoo's script has no function to call (its code sits under ``if __name__ == "__main__"``),
so it is run with :mod:`runpy`.
"""

from __future__ import annotations

import argparse
import importlib
import runpy
import sys

from sb3_bdpi import zoo


def main(argv: list[str] | None = None) -> None:
    zoo.register_for_playback()
    args = sys.argv[1:] if argv is None else argv
    # The zoo's record_video has no --gym-packages: take it here, as its enjoy does
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--gym-packages", nargs="+", default=[])
    known, rest = parser.parse_known_args(zoo.with_env_packages(args))
    for package in known.gym_packages:
        importlib.import_module(package)
    sys.argv = [sys.argv[0], *rest]  # the zoo parses sys.argv itself
    runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
